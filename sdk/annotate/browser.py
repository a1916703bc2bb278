"""A headless Chromium driven by Selenium, for the page's browser tests, its screenshot and the session benchmark.

Uses the system's Chromium and its matching chromedriver (Debian: ``apt-get install chromium chromium-driver``);
nothing is downloaded. The flags keep it off the network (no background updates, sync or QUIC) and make it run
as root in a container (``--no-sandbox``), with a fresh profile each time.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Any

#: Where the browser and its driver are looked for, in order.
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
CHROMEDRIVER_NAMES = ("chromedriver",)
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--force-device-scale-factor=1")


def find_chromium() -> tuple[str, str] | None:
    """Paths of (chromium, chromedriver), or None when either is missing."""
    browser = next((p for p in map(shutil.which, CHROMIUM_NAMES) if p), None)
    driver = next((p for p in map(shutil.which, CHROMEDRIVER_NAMES) if p), None)
    return (browser, driver) if browser and driver else None


class Browser:
    """A headless Chromium window of ``size`` (W, H) pixels; ``.driver`` is the Selenium WebDriver. Close it."""

    def __init__(self, size: tuple[int, int] = (1280, 800)) -> None:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service

        found = find_chromium()
        if found is None:
            raise RuntimeError("chromium and chromedriver are needed (apt-get install chromium chromium-driver)")
        self._profile = tempfile.mkdtemp(prefix="cf3d-chromium-")
        options = webdriver.ChromeOptions()
        options.binary_location = found[0]
        for flag in FLAGS:
            options.add_argument(flag)
        options.add_argument(f"--window-size={size[0]},{size[1]}")
        options.add_argument(f"--user-data-dir={self._profile}")
        self.driver: Any = webdriver.Chrome(service=Service(executable_path=found[1]), options=options)
        self.driver.set_page_load_timeout(30)
        self.driver.set_script_timeout(30)

    def close(self) -> None:
        try:
            self.driver.quit()
        finally:
            shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> "Browser":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def wait_idle(driver: Any, timeout_s: float = 20.0) -> None:
    """Wait until the page has loaded its image and has no request in flight (bounded by ``timeout_s``)."""
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(driver, timeout_s, poll_frequency=0.02).until(
        lambda d: d.execute_script("return !!(window.cf3d && window.cf3d.image && window.cf3d.busy === 0)"))


def screenshot(driver: Any, path: Path) -> None:
    """Save the window as a PNG."""
    path.parent.mkdir(parents=True, exist_ok=True)
    driver.save_screenshot(str(path))
