"""The commands' progress display: drawn on a terminal's stderr, silent otherwise, never on stdout."""

from __future__ import annotations

import io
import sys

from catfree3d.commands.progress import progress_bar


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_terminal_gets_the_bar_and_its_updates(monkeypatch, capsys):
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    with progress_bar("export") as bar:
        bar.update("exporting backbone.onnx", done=1, total=3)
    assert "exporting backbone.onnx" in terminal.getvalue() and "1/3" in terminal.getvalue()
    assert capsys.readouterr().out == ""


def test_no_terminal_no_output(monkeypatch):
    pipe = io.StringIO()
    monkeypatch.setattr(sys, "stderr", pipe)
    with progress_bar("bench") as bar:
        bar.update("1 thread(s)", done=2, total=5)
    assert pipe.getvalue() == ""
