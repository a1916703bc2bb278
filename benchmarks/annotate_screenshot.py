"""The README's screenshot of `catfree3d annotate` on the shipped example: docs/figures/annotate_example.png.

Starts the app on examples/scene.jpg (boxes.json, K.json), accepts the oven and the lamp, rejects nothing,
selects the bed, and saves the page as headless Chromium (a 1280 x 1100 window) shows it.
Usage: ``python benchmarks/annotate_screenshot.py [--out docs/figures/annotate_example.png]``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "annotate_example.png")
    args = parser.parse_args()

    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    from catfree3d.annotate.browser import Browser, screenshot, wait_idle
    from catfree3d.annotate.load import Inputs
    from catfree3d.annotate.serve import AppServer, open_session

    ex = ROOT / "examples"
    with tempfile.TemporaryDirectory() as tmp, Browser(size=(1280, 1100)) as browser:
        opened = open_session(Inputs(images=[str(ex / "scene.jpg")], boxes=ex / "boxes.json", K_file=ex / "K.json"),
                              Path(tmp) / "labels.json")
        server = AppServer(opened)
        try:
            driver = browser.driver
            driver.get(server.start())
            wait_idle(driver)
            items = driver.execute_script("return window.cf3d.items")
            body = driver.find_element(By.TAG_NAME, "body")
            for label in ("oven", "lamp"):
                oid = next(o["id"] for o in items if o["label"] == label)
                driver.find_element(By.CSS_SELECTOR, f'#objects tr[data-id="{oid}"]').click()
                ActionChains(driver).send_keys_to_element(body, "a").perform()
                wait_idle(driver)
            bed = next(o["id"] for o in items if o["label"] == "bed")
            driver.find_element(By.CSS_SELECTOR, f'#objects tr[data-id="{bed}"]').click()
            wait_idle(driver)
            screenshot(driver, args.out)
        finally:
            server.stop()
            opened.lock.close()
    print(args.out)


if __name__ == "__main__":
    main()
