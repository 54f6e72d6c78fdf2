"""The live page in a real browser (headless Chromium): steering, footprints, recording, view, a screenshot.

Skipped, saying why, where no Chromium or chromedriver is installed (``.ci/run`` installs them). The run is a tiny
trained one; ``MOGLOW_LIVE_RUN=pretrained:cpu MOGLOW_SCREENSHOT=docs/live.png`` takes the README's picture.
"""

import os
import time
from pathlib import Path

import numpy as np
import pytest

from moglow_jax.data.bvh import read_bvh
from moglow_jax.live import browser
from moglow_jax.live.character import LiveModel
from moglow_jax.live.recorded import load_motions
from moglow_jax.live.server import BackgroundServer, create_app

pytestmark = pytest.mark.skipif(browser.missing() is not None, reason=f"no browser to drive: {browser.missing()}")


def _wait(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module")
def driver(tmp_path_factory):
    downloads = tmp_path_factory.mktemp("downloads")
    d = browser.chromium(downloads)
    d.execute_cdp_cmd("Browser.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads)})
    d.downloads = downloads
    yield d
    d.quit()


def _hold(driver, keys, seconds: float) -> float:
    """Hold ``keys`` for ``seconds``; returns how long they were down at most (a busy machine delays the release)."""
    from selenium.webdriver.common.action_chains import ActionChains

    began = time.monotonic()
    chain = ActionChains(driver)
    for k in keys:
        chain.key_down(k)
    chain.perform()
    time.sleep(seconds)
    chain = ActionChains(driver)
    for k in keys:
        chain.key_up(k)
    chain.perform()
    return time.monotonic() - began


def _blank(png: Path) -> bool:
    from PIL import Image

    pixels = np.asarray(Image.open(png).convert("L"), np.float64)
    return pixels.std() < 2.0


def test_a_person_steers_the_character_and_records_it(driver, tiny_run, tmp_path):
    from selenium.webdriver.common.keys import Keys

    model = LiveModel.load(os.environ.get("MOGLOW_LIVE_RUN") or tiny_run("moglow"))
    with BackgroundServer(create_app(model)) as url:
        driver.get(url)
        state = _wait(lambda: (s := browser.page_state(driver)) and s["ready"] and s, 60, "the first frames")
        assert state["mode"] == "live" and state["connected"]
        driver.find_element("id", "record").click()
        start = np.array(browser.page_state(driver)["root"])
        _hold(driver, [Keys.ARROW_UP], 3.0)
        forward = np.array(browser.page_state(driver)["root"])
        held = _hold(driver, [Keys.ARROW_UP, Keys.ARROW_LEFT], 2.5)
        turned = np.array(browser.page_state(driver)["root"])
        time.sleep(0.5)
        state = browser.page_state(driver)
        # Forward: along the heading it started with (+Z), by about what 1.2 m/s for 3 s gives.
        heading = np.array([np.sin(start[2]), np.cos(start[2])])
        assert 2.0 < float((forward[:2] - start[:2]) @ heading) < 6.0, (start, forward)  # key latency adds a little
        assert abs(forward[2] - start[2]) < 0.05
        # Left: the heading rose (0.8 rad/s, the page's turn rate, for the 2.5 s or more the keys were down, less the
        # smoothing's ramp; 0.5 rad for the frames on their way at the release) and the walk bent to +X.
        assert 1.0 < turned[2] - forward[2] < 0.8 * held + 0.5, (forward, turned, held)
        assert turned[0] > forward[0] + 0.5
        assert state["footprints"] > 0 and state["fpsReceived"] and state["stats"]["step_ms_median"] > 0
        assert not state["errors"], state["errors"]
        screenshot = Path(os.environ.get("MOGLOW_SCREENSHOT") or tmp_path / "live.png")
        driver.save_screenshot(str(screenshot))
        assert not _blank(screenshot)
        driver.find_element("id", "record").click()
        # Draw a path with the mouse: the character follows it.
        from selenium.webdriver.common.action_chains import ActionChains

        driver.find_element("id", "draw").click()
        canvas = driver.find_element("css selector", "#scene canvas")
        chain = ActionChains(driver).move_to_element_with_offset(canvas, 0, 120).click_and_hold()
        for _ in range(10):
            chain = chain.move_by_offset(20, -6)
        chain.release().perform()
        _wait(lambda: browser.page_state(driver)["following"], 10, "the character to follow the drawn path")
        recording = _wait(lambda: browser.page_state(driver)["recording"], 60, "the recording")
        assert recording["frames"] > 5 * model.fps
        bvh_file = driver.downloads / Path(recording["bvh"]).name
        npz_file = driver.downloads / "samples.npz"
        _wait(lambda: bvh_file.exists() and npz_file.exists() and not list(driver.downloads.glob("*.crdownload")), 30,
              "the downloads")
        bvh = read_bvh(bvh_file)
        assert bvh.num_frames >= recording["frames"]
        worlds = np.load(npz_file)["world_positions_locked"]
        assert worlds.shape[:2] == (1, recording["frames"])


def test_view_plays_recorded_motion(driver, tiny_run, tmp_path, data_dir):
    clip = sorted((data_dir / "ds2").glob("*.bvh.gz"))[0]
    with BackgroundServer(create_app(motions=load_motions([clip]))) as url:
        driver.get(url)
        first = _wait(lambda: (s := browser.page_state(driver)) and s["view"] and s["view"]["duration"] > 0 and s, 60,
                      "the motion")
        assert first["mode"] == "view"
        time.sleep(1.0)
        later = browser.page_state(driver)
        assert later["view"]["time"] != first["view"]["time"]  # it plays
        driver.find_element("id", "play").click()
        paused = browser.page_state(driver)["view"]["time"]
        time.sleep(0.5)
        assert browser.page_state(driver)["view"]["time"] == paused
        png = tmp_path / "view.png"
        driver.save_screenshot(str(png))
        assert not _blank(png)
