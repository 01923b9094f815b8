"""Load the reports in headless Chromium: no JavaScript errors, no network loads, the 3-D view
draws, the slider changes it, the campaign's links lead to working run reports."""

from __future__ import annotations

import io
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from gpatlas.report import write_campaign_report, write_run_report

pytestmark = pytest.mark.browser

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--disable-quic"]
VIEWPORT = {"width": 1280, "height": 900}
LOAD_TIMEOUT_MS = 30_000
#: A drawn 3-D scene: some saturated (colour-scale / marker) pixels, not one flat colour.
MIN_PIXEL_STD = 8.0
MIN_SATURATION = 30
MIN_SATURATED_FRACTION = 0.02
#: Two slider positions differ at least this much (mean absolute pixel difference, 0-255).
MIN_SLIDER_DIFF = 0.5
LOCAL_SCHEMES = ("file:", "data:", "blob:", "about:")


def chromium_path() -> str | None:
    for candidate in ("/usr/bin/chromium", "chromium", "chromium-browser"):
        found = shutil.which(candidate)
        if found:
            return found
    return None


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    executable = chromium_path()
    if executable is None:
        pytest.skip("no Chromium executable (/usr/bin/chromium): install Debian's chromium")
    from playwright.sync_api import sync_playwright

    profile = tmp_path_factory.mktemp("chromium-profile")
    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(profile), executable_path=executable, headless=True, args=CHROMIUM_FLAGS,
            viewport=VIEWPORT)
        yield context
        context.close()


class Page:
    """A page with its console errors, page errors and non-local requests recorded."""

    def __init__(self, context, path: Path):
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.page = context.new_page()
        self.page.on("console", lambda m: self.errors.append(f"console: {m.text}")
                     if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(f"pageerror: {e}"))
        self.page.on("request", lambda r: None if r.url.startswith(LOCAL_SCHEMES)
                     else self.requests.append(r.url))
        self.page.goto(path.resolve().as_uri(), wait_until="load", timeout=LOAD_TIMEOUT_MS)

    def wait_plot(self, div_id: str, ready_js: str) -> None:
        self.page.wait_for_function(
            f"() => {{ const gd = document.getElementById({div_id!r});"
            f" return !!(gd && gd._fullLayout && ({ready_js})); }}", timeout=LOAD_TIMEOUT_MS)

    def js(self, expr: str):
        return self.page.evaluate(f"() => {{ const gd = document.getElementById('gpatlas-view');"
                                  f" return {expr}; }}")

    def shot(self, selector: str) -> np.ndarray:
        png = self.page.locator(selector).first.screenshot()
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)

    def assert_clean(self) -> None:
        assert not self.errors, self.errors
        assert not self.requests, f"network requests: {self.requests}"


def assert_drawn(img: np.ndarray, min_saturated: float = MIN_SATURATED_FRACTION) -> None:
    saturation = img.max(axis=2) - img.min(axis=2)
    assert img.std() > MIN_PIXEL_STD, f"blank screenshot (std {img.std():.1f})"
    assert (saturation > MIN_SATURATION).mean() > min_saturated, "nothing coloured drawn"


SCENE_READY = "gd._fullLayout.scene && gd._fullLayout.scene._scene"
#: The WebGL canvas of the 3-D scene (not the SVG legend / slider around it).
SCENE_CANVAS = "#gpatlas-view .gl-container canvas"


def test_run_report_in_browser(browser, run_folder, tmp_path):
    report = write_run_report(run_folder, figures=False)
    page = Page(browser, report)
    page.wait_plot("gpatlas-view", SCENE_READY)
    page.wait_plot("gpatlas-convergence", "gd._fullData && gd._fullData.length > 0")
    page.page.wait_for_timeout(500)  # let WebGL finish the first draw
    assert page.page.locator(SCENE_CANVAS).count() >= 1
    n_steps = page.js("gd.layout.sliders[0].steps.length")
    contacts_last = page.js("gd._fullData[1].x.length")
    assert page.js("gd._fullLayout.sliders[0].active") == n_steps - 1
    assert contacts_last > 0
    before = page.shot(SCENE_CANVAS)
    Image.fromarray(before.astype(np.uint8)).save(tmp_path / "view_last.png")
    assert_drawn(before)

    # Click the left end of the slider rail: the view goes to touch 0 (no contacts yet).
    box = page.page.locator("#gpatlas-view .slider-rail-touch-rect").bounding_box()
    page.page.mouse.click(box["x"] + 0.01 * box["width"], box["y"] + box["height"] / 2)
    page.page.wait_for_function(
        "() => { const gd = document.getElementById('gpatlas-view');"
        " return gd._fullLayout.sliders[0].active === 0 && gd._fullData[1].x.length === 0; }",
        timeout=LOAD_TIMEOUT_MS)
    page.page.wait_for_timeout(500)
    after = page.shot(SCENE_CANVAS)
    Image.fromarray(after.astype(np.uint8)).save(tmp_path / "view_first.png")
    assert_drawn(after)
    assert "before the first touch" in page.js("gd._fullLayout.title.text")
    assert np.abs(after - before).mean() > MIN_SLIDER_DIFF, "the slider did not change the view"

    assert_drawn(page.shot("#gpatlas-convergence"), min_saturated=0.001)
    n_lines = page.page.evaluate(
        "() => document.querySelectorAll('#gpatlas-convergence .scatterlayer .trace').length")
    assert n_lines == 5  # surface and atlas variance, target, RMSE, final RMSE
    page.assert_clean()
    page.page.close()


def test_campaign_report_in_browser(browser, campaign_folder, campaign_expected):
    report = write_campaign_report(campaign_folder)
    page = Page(browser, report)
    page.wait_plot("gpatlas-campaign", "gd._fullData && gd._fullData.length > 0")
    n_boxes = page.page.evaluate(
        "() => document.querySelectorAll('#gpatlas-campaign .boxlayer .trace').length")
    assert n_boxes == 2 * 2  # 2 strategies × (touches, error)
    assert_drawn(page.shot("#gpatlas-campaign"))
    page.assert_clean()
    # The relative link opens the run's report, which works too.
    page.page.click(f"a[href='runs/{campaign_expected['run_id']}/report.html']")
    page.page.wait_for_load_state("load")
    assert page.page.url.endswith(f"runs/{campaign_expected['run_id']}/report.html")
    page.wait_plot("gpatlas-view", SCENE_READY)
    page.assert_clean()
    page.page.close()
