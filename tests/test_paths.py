"""The one rule for paths in shipped or committed files: relative inside the working folder, else the name only."""

from __future__ import annotations

from catfree3d.paths import display_path


def test_inside_the_working_folder_relative_outside_the_name(tmp_path, monkeypatch):
    work = tmp_path / "work"
    (work / "data").mkdir(parents=True)
    monkeypatch.chdir(work)
    assert display_path(work / "data" / "train.json") == "data/train.json"
    assert display_path("data/train.json") == "data/train.json"
    assert display_path(tmp_path / "elsewhere" / "last.pt") == "last.pt"
    assert display_path("../elsewhere/val.json") == "val.json"
