"""Headless Chromium for the live page (the browser test, the README's screenshot): Debian's ``chromium`` and
``chromium-driver`` driven by Selenium (a test dependency)."""

from __future__ import annotations

import shutil
from pathlib import Path

CHROMIUM = ("chromium", "chromium-browser", "google-chrome")
DRIVER = ("chromedriver",)


def missing() -> str | None:
    """Why a browser cannot be driven here (None when it can)."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install -e '.[test]')"
    if not any(shutil.which(b) for b in CHROMIUM):
        return "no Chromium on this machine (apt-get install chromium chromium-driver)"
    if not any(shutil.which(d) for d in DRIVER):
        return "no chromedriver on this machine (apt-get install chromium-driver)"
    return None


def chromium(download_dir=None, size=(1280, 800)):
    """A headless Chromium WebDriver (software WebGL), downloads going to ``download_dir``."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = next(shutil.which(b) for b in CHROMIUM if shutil.which(b))
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--disable-gpu",
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader", f"--window-size={size[0]},{size[1]}"):
        options.add_argument(arg)
    if download_dir is not None:
        options.add_experimental_option("prefs", {"download.default_directory": str(Path(download_dir).resolve()),
                                                  "download.prompt_for_download": False,
                                                  "profile.default_content_setting_values.automatic_downloads": 1})
    service = Service(executable_path=next(shutil.which(d) for d in DRIVER if shutil.which(d)))
    return webdriver.Chrome(options=options, service=service)


def page_state(driver) -> dict:
    """The page's ``window.moglow`` (mode, root, frames, footprints, stats, recording, errors)."""
    return driver.execute_script(
        "const m = window.moglow; return m ? JSON.parse(JSON.stringify({mode: m.mode, connected: m.connected, "
        "ready: m.ready, frames: m.frames, root: m.root, footprints: m.footprints, stats: m.stats, "
        "fpsReceived: m.fpsReceived, recording: m.recording, errors: m.errors, view: m.view, following: m.following})) "
        ": null;")
