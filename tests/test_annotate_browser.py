"""`catfree3d annotate` in a real browser: headless Chromium (Debian's package) driven by Selenium.

On the shipped example: drag the depth slider (the drawn box and the saved depth change), draw a new 2D box,
accept two objects, reload (the work is still there), export and `catfree3d data check` the export.
Skipped, with the reason, only on a developer machine without chromium / chromedriver; under CI (``CI`` set,
as `.ci/run` runs) a missing browser fails instead.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

if importlib.util.find_spec("fastapi") is None or importlib.util.find_spec("uvicorn") is None:
    if os.environ.get("CI"):  # CI installs the test extra, which holds the annotate extra: never skip there
        raise ImportError("the annotate extra (fastapi, uvicorn) is not installed")
    pytest.skip("the annotate extra (pip install -e '.[annotate]') is not installed", allow_module_level=True)

from catfree3d.annotate.browser import find_chromium  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _need_browser() -> None:
    missing = []
    try:
        import selenium  # noqa: F401
    except ImportError:
        missing.append("the selenium package (pip install -e '.[test]')")
    if find_chromium() is None:
        missing.append("chromium and chromedriver (apt-get install chromium chromium-driver)")
    if missing:
        message = "browser test needs " + " and ".join(missing)
        if os.environ.get("CI"):
            pytest.fail(message + ": .ci/run installs them")
        pytest.skip(message)


@pytest.fixture
def app(tmp_path: Path):  # noqa: ANN201
    """The app on a copy of the shipped example, and a Chromium window on it."""
    _need_browser()
    from catfree3d.annotate.browser import Browser, wait_idle
    from catfree3d.annotate.load import Inputs
    from catfree3d.annotate.serve import AppServer, open_session

    folder = tmp_path / "images"
    folder.mkdir()
    for name in ("scene.jpg", "boxes.json", "K.json"):
        shutil.copy(EXAMPLES / name, folder / name)
    out = tmp_path / "labels.json"
    opened = open_session(Inputs(images=[str(folder / "scene.jpg")], boxes=folder / "boxes.json",
                                 K_file=folder / "K.json"), out)
    server = AppServer(opened)
    url = server.start()
    browser = Browser(size=(1280, 900))
    browser.driver.get(url)
    wait_idle(browser.driver)
    yield browser.driver, out, opened, url
    browser.close()
    server.stop()
    opened.lock.close()


def _saved(out: Path) -> dict[int, dict]:
    return {a["id"]: a for a in json.loads(out.read_text())["annotations"]}


def _page(driver, expr: str):  # noqa: ANN001, ANN202
    return driver.execute_script(f"return {expr};")


def test_annotation_session_in_chromium(app) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    from catfree3d.annotate.browser import wait_idle

    driver, out, opened, url = app
    items = _page(driver, "window.cf3d.items")
    assert [o["label"] for o in items] == ["bed", "oven", "door", "box", "lamp", "plant_pot"]
    first = items[0]["id"]
    assert _page(driver, "window.cf3d.selected") == first

    # 1. drag the depth slider: the drawn cuboid moves and the new depth is saved
    drawn_before = _page(driver, f"window.cf3d.drawn[{first}]")
    slider = driver.find_element(By.ID, "depth-slider")
    width = slider.size["width"]
    thumb = (int(slider.get_attribute("value")) / int(slider.get_attribute("max")) - 0.5) * (width - 16)
    chain = ActionChains(driver).move_to_element_with_offset(slider, int(thumb), 0).click_and_hold()
    for _ in range(5):
        chain = chain.move_by_offset(12, 0)
    chain.release().perform()
    wait_idle(driver)
    drawn_after = _page(driver, f"window.cf3d.drawn[{first}]")
    assert drawn_after != drawn_before
    saved = _saved(out)[first]
    page_depth = _page(driver, f"window.cf3d.items.find(o => o.id === {first}).depth")
    assert saved["annotator"]["depth"] == page_depth > 3.71 * 1.05  # dragged right: farther
    assert saved["center_cam"][2] == pytest.approx(page_depth, abs=1e-5)
    assert saved["annotator_edits"][-1]["op"] == "depth"

    # 2. draw a new 2D box on an empty part of the image (the wall, top right)
    canvas = driver.find_element(By.ID, "image-canvas")
    scale = _page(driver, "window.cf3d.scale")
    x1, y1, x2, y2 = 420, 40, 490, 110

    def at(x: float, y: float) -> tuple[int, int]:  # image pixel -> offset from the canvas centre
        return int((x + 0.5) * scale - canvas.size["width"] / 2), int((y + 0.5) * scale - canvas.size["height"] / 2)

    (ActionChains(driver).move_to_element_with_offset(canvas, *at(x1, y1)).click_and_hold()
     .move_to_element_with_offset(canvas, *at((x1 + x2) / 2, (y1 + y2) / 2))
     .move_to_element_with_offset(canvas, *at(x2, y2)).release().perform())
    wait_idle(driver)
    saved = _saved(out)
    assert len(saved) == 7
    new = saved[max(saved)]
    assert new["bbox2D_tight"] == pytest.approx([x1, y1, x2, y2], abs=2.0 / scale + 1.0)
    assert new["annotator_edits"][0]["op"] == "add" and len(new["bbox3D_cam"]) == 8

    # 3. accept two objects with the keyboard: select the oven in the list, accept, next, accept
    driver.find_element(By.CSS_SELECTOR, f'#objects tr[data-id="{items[1]["id"]}"]').click()
    body = driver.find_element(By.TAG_NAME, "body")
    for key in ("a", "n", "a"):
        ActionChains(driver).send_keys_to_element(body, key).perform()
        wait_idle(driver)
    accepted = sorted(i for i, a in _saved(out).items() if a["status"] == "accepted")
    assert accepted == [items[1]["id"], items[2]["id"]]

    # 4. reload: the work is still there, in the page and its list
    driver.refresh()
    wait_idle(driver)
    reloaded = {o["id"]: o for o in _page(driver, "window.cf3d.items")}
    assert len(reloaded) == 7 and reloaded[first]["depth"] == page_depth
    assert sorted(i for i, o in reloaded.items() if o["status"] == "accepted") == accepted
    assert driver.find_element(By.ID, "objects").text.count("accepted") == 2

    # 5. export, and the export passes `catfree3d data check`
    driver.find_element(By.ID, "export").click()
    wait_idle(driver)
    assert "exported 2 objects" in driver.find_element(By.ID, "status-line").text
    exe = Path(sys.executable).with_name("catfree3d")
    check = subprocess.run([str(exe), "data", "check", str(opened.export)], capture_output=True, text=True,
                           timeout=120)
    assert check.returncode == 0, check.stderr
    summary = json.loads(check.stdout)
    assert summary["objects"] == 2 and summary["categories"] == {"door": 1, "oven": 1}


def test_keyboard_depth_steps_and_undo(app) -> None:
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    from catfree3d.annotate.browser import wait_idle
    from catfree3d.annotate.edits import DEPTH_STEP

    driver, out, _, _ = app
    first = _page(driver, "window.cf3d.selected")
    z0 = _page(driver, "window.cf3d.items[0].depth")
    body = driver.find_element(By.TAG_NAME, "body")
    for key in (Keys.ARROW_UP, Keys.ARROW_UP, "t"):
        ActionChains(driver).send_keys_to_element(body, key).perform()
        wait_idle(driver)
    saved = _saved(out)[first]
    assert saved["annotator"]["depth"] == pytest.approx(z0 * DEPTH_STEP**2, rel=1e-5)
    assert saved["annotator"]["turns"] == 1
    ActionChains(driver).key_down(Keys.CONTROL).send_keys("z").key_up(Keys.CONTROL).perform()
    wait_idle(driver)
    assert _saved(out)[first]["annotator"]["turns"] == 0
    assert _page(driver, "window.cf3d.items[0].adjustment.turns") == 0
