"""``index.html`` in a real browser: headless Chromium (Debian's chromium + chromium-driver) via selenium.

Checks that every figure loaded (naturalWidth > 0), the interactive 3-D view rendered (a plotly
scene with its WebGL canvas, and non-blank pixels in it), nothing was fetched from the network,
the console has no SEVERE entry, and a screenshot of the first screen is not blank.

Where the browser cannot be had the test FAILS, saying why; set ``QPMPC_NO_BROWSER=1`` to skip it
deliberately (the reason is printed by pytest -rs). ``QPMPC_CHROMIUM`` / ``QPMPC_CHROMEDRIVER``
override the binaries' paths.
"""

from __future__ import annotations

import io
import os
import shutil
import tempfile
import time

import numpy as np
import pytest
from _report_data import MISSION, write_bench, write_campaign, write_run

from sim.cli import main as cli

CHROMIUM_CANDIDATES = ("chromium", "chromium-browser", "google-chrome")
DRIVER_CANDIDATES = ("chromedriver", "chromium-driver")
# --disable-gpu leaves WebGL to SwiftShader, which Chromium only uses for content when told
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
         "--disable-dev-shm-usage", "--window-size=1280,900")


def _find(env: str, names) -> str | None:
    p = os.environ.get(env)
    if p:
        return p if os.path.exists(p) else None
    for n in names:
        hit = shutil.which(n) or (f"/usr/bin/{n}" if os.path.exists(f"/usr/bin/{n}") else None)
        if hit:
            return hit
    return None


@pytest.fixture(scope="module")
def driver():
    if os.environ.get("QPMPC_NO_BROWSER") == "1":
        pytest.skip("QPMPC_NO_BROWSER=1: the browser test of the report was deliberately skipped")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError as exc:
        pytest.fail(f"selenium is not installed ({exc}): install it (pip install selenium) or set QPMPC_NO_BROWSER=1")
    chromium = _find("QPMPC_CHROMIUM", CHROMIUM_CANDIDATES)
    drv = _find("QPMPC_CHROMEDRIVER", DRIVER_CANDIDATES)
    if chromium is None or drv is None:
        pytest.fail("no headless browser for the report test: "
                    f"chromium {'found' if chromium else 'NOT found'}, chromedriver {'found' if drv else 'NOT found'}. "
                    "Install them (apt-get install chromium chromium-driver) or set QPMPC_NO_BROWSER=1 to skip.")
    profile = tempfile.mkdtemp(prefix="qpmpc-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for f in FLAGS + (f"--user-data-dir={profile}",):
        opts.add_argument(f)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    try:
        d = webdriver.Chrome(service=Service(drv), options=opts)
    except Exception as exc:  # noqa: BLE001 - any failure to start is the message
        shutil.rmtree(profile, ignore_errors=True)
        pytest.fail(f"headless chromium ({chromium}) with {drv} did not start: {type(exc).__name__}: {exc}. "
                    "Set QPMPC_NO_BROWSER=1 to skip deliberately.")
    d.set_page_load_timeout(120)
    yield d
    d.quit()
    shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    root = tmp_path_factory.mktemp("browser")
    runs = root / "in"
    write_run(runs / "nominal", T=10.0)
    write_run(runs / "faulted", faulted=True, T=20.0)
    write_campaign(runs / "camp", n=5)
    write_bench(runs / "bench")
    out = root / "rep"
    assert cli(["report", str(runs / "nominal"), str(runs / "faulted"), str(runs / "camp"), str(runs / "bench"),
                "--mission", str(MISSION), "--out", str(out)]) == 0
    return out / "index.html"


def _wait(cond, timeout=60.0, step=0.25):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(step)
    return cond()


def test_report_in_headless_chromium(driver, page):
    from PIL import Image

    driver.get(page.as_uri())
    assert _wait(lambda: driver.execute_script("return document.readyState") == "complete")
    # the page's first screen, before scrolling: not blank
    shot = np.asarray(Image.open(io.BytesIO(driver.get_screenshot_as_png())).convert("L"), dtype=float)
    assert shot.std() > 10.0, f"first screen looks blank (pixel std {shot.std():.2f})"

    # every figure loaded
    imgs = driver.execute_script("return Array.from(document.images).map(i => [i.id, i.complete, i.naturalWidth])")
    assert len(imgs) == 12, imgs
    bad = [i for i in imgs if not i[1] or i[2] <= 0]
    assert not bad, f"figures that did not load: {bad}"

    # the interactive 3-D view of the first flight rendered: a plotly scene with its WebGL canvas
    def rendered():
        return driver.execute_script(
            "var p = document.querySelector('.js-view3d.js-plotly-plot');"
            "if (!p) return null;"
            "var c = p.querySelector('.gl-container canvas');"
            "return c && p.querySelector('.main-svg') ? [c.width, c.height] : null;")
    size = _wait(rendered)
    assert size and size[0] > 100 and size[1] > 100, f"no rendered 3-D view (canvas {size})"
    gl = driver.execute_script(
        "var c = document.querySelector('.js-view3d .gl-container canvas');"
        "var g = c.getContext('webgl', {preserveDrawingBuffer: true}) || c.getContext('experimental-webgl');"
        "return !!g;")
    assert gl, "the 3-D view's canvas has no WebGL context"
    el = driver.find_element("css selector", ".js-view3d.js-plotly-plot")
    driver.execute_script("arguments[0].scrollIntoView()", el)
    time.sleep(1.0)
    view = np.asarray(Image.open(io.BytesIO(el.screenshot_as_png)).convert("RGB"), dtype=float)
    assert view.std() > 5.0, f"the 3-D view looks blank (pixel std {view.std():.2f})"
    # opening the second flight's view renders it too
    driver.execute_script("document.querySelectorAll('details.view3d')[1].open = true")
    n = _wait(lambda: driver.execute_script("return document.querySelectorAll('.js-view3d.js-plotly-plot').length") >= 2)
    assert n, "the second 3-D view did not render when opened"

    # nothing came from the network: every resource is the file itself or data: URIs
    res = driver.execute_script("return performance.getEntriesByType('resource').map(r => r.name)")
    remote = [r for r in res if not (r.startswith("data:") or r.startswith("file:") or r.startswith("blob:"))]
    assert not remote, f"fetched from the network: {remote[:5]}"

    # no console errors
    severe = [e for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
    assert not severe, f"console errors: {severe[:3]}"
