"""The pages of ``motionlib serve`` in a real Chromium (Debian's, driven by Playwright).

``.ci/run`` installs ``/usr/bin/chromium`` with apt-get; Playwright's own browser
download is not used.  WebGL runs on SwiftShader (software), so the 3D player draws in
a headless browser without a GPU.  Set ``MOTIONLIB_SCREENSHOTS=DIR`` to keep the
screenshots (docs/img holds the ones the README shows).
"""

from __future__ import annotations

import io
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from webserver import build_sample_library, motionlib, running_server

from store import Library

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
DEMO_QUERY = 'RightForeArm.Xrotation ~ "(DU){4}"'


@pytest.fixture(scope="module")
def lib_dir(tmp_path_factory):
    return build_sample_library(tmp_path_factory.mktemp("webui"))


@pytest.fixture(scope="module")
def server(lib_dir):
    with running_server(lib_dir) as base:
        yield base


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        # CI (.ci/run, CI=true) installs Debian's chromium, so there a missing browser is a
        # failure; on a developer's machine with only Python the browser tests are skipped
        # with the one command that enables them.
        msg = f"{CHROMIUM} is missing: apt-get install chromium (.ci/run does)"
        if os.environ.get("CI"):
            raise FileNotFoundError(msg)
        pytest.skip(msg)
    profile = tempfile.mkdtemp(prefix="motionlib-chromium-")
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, args=ARGS, headless=True,
            viewport={"width": 1200, "height": 820})
        try:
            yield ctx
        finally:
            ctx.close()
            shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def page(browser):
    page = browser.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    yield page
    page.close()
    assert not errors, errors


def _shot(page, name: str, **kw) -> bytes:
    png = page.screenshot(**kw)
    keep = os.environ.get("MOTIONLIB_SCREENSHOTS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        (Path(keep) / f"{name}.png").write_bytes(png)
    return png


def _pixels(png: bytes) -> np.ndarray:
    import matplotlib.image

    return matplotlib.image.imread(io.BytesIO(png), format="png")[..., :3]


def _skeleton_pixels(rgb: np.ndarray) -> np.ndarray:
    """Pixels of the first skeleton's colour (#9fd3ff: antialiased edges count too)."""
    return (rgb[..., 2] > 0.75) & (rgb[..., 1] > 0.6) & (rgb[..., 0] > 0.4)


def test_library_page_lists_the_motions(page, server, lib_dir):
    with Library.open(lib_dir, read_only=True) as lib:
        expected = sorted((r["name"], r["id"]) for r in lib.list_motions())
    page.goto(server + "/")
    page.wait_for_selector("#motions tbody tr")
    rows = page.locator("#motions tbody tr")
    got = sorted((rows.nth(i).locator("td").nth(1).inner_text(), int(rows.nth(i).get_attribute("data-id")))
                 for i in range(rows.count()))
    assert got == expected
    page.wait_for_selector("#report .figures img")
    page.fill("#where", 'category = "walk"')
    page.click("#filter button")
    page.wait_for_function("document.querySelectorAll('#motions tbody tr').length === 2")
    assert "where=category" in page.url  # the filter is in the shareable URL
    page.goto(server + "/")
    page.wait_for_selector("#report .figures img")
    _shot(page, "library", full_page=False)


def test_search_shows_the_expected_motions_and_highlights(page, server, lib_dir):
    with Library.open(lib_dir, read_only=True) as lib:
        strings = {r["id"]: {c.name: c.string for c in lib.structure(r["id"]).channels}
                   for r in lib.list_motions()}
    expected = {mid for mid, s in strings.items() if re.search("(DU){4}", s["RightForeArm.Xrotation"])}
    page.goto(server + "/search")
    page.fill("#query", DEMO_QUERY)
    page.press("#query", "Enter")
    page.wait_for_selector("#results tr")
    ids = {int(x) for x in page.locator("#results tr").evaluate_all(
        "rows => rows.map(r => r.dataset.id)")}
    assert ids == expected
    for mid in expected:
        s = strings[mid]["RightForeArm.Xrotation"]
        mark = page.locator(f"#results tr[data-id='{mid}'] [data-channel='RightForeArm.Xrotation'] mark")
        assert mark.inner_text() == re.search("(DU){4}", s).group(0)
    # sortable: by name
    page.click("th[data-sort='name']")
    names = page.locator("#results tr td:nth-child(2)").all_inner_texts()
    assert names == sorted(names)
    assert "q=RightForeArm" in page.url
    _shot(page, "search")


def test_a_wrong_query_shows_the_cli_caret_message(page, server, lib_dir):
    bad = 'RightForeArm.Xrotation ~ "UD" and or'
    cli = motionlib("search", bad, "--lib", str(lib_dir), check=False)
    page.goto(server + "/search")
    page.fill("#query", bad)  # live validation: no submit
    page.wait_for_selector("#query-error:not([hidden])")
    text = page.inner_text("#query-error")
    assert text.strip() in cli.stderr
    col = int(re.match(r"column (\d+):", text).group(1))
    assert bad[col - 1:].startswith("or")
    lines = text.rstrip("\n").splitlines()
    assert lines[-1].index("^") == lines[-2].index(bad) + col - 1  # the caret under it
    page.fill("#query", DEMO_QUERY)
    page.wait_for_selector("#query-error", state="hidden")


def test_motion_page_draws_and_plays_the_skeleton(page, server, lib_dir):
    with Library.open(lib_dir, read_only=True) as lib:
        motion = lib.load_motion("02_01")
        mid = lib.resolve("02_01")
    page.goto(f"{server}/motions/{mid}")
    page.wait_for_selector("#player[data-ready='1']", state="attached", timeout=30000)
    rows = page.locator("#timeline .trow")
    assert rows.count() == motion.n_channels
    assert rows.evaluate_all("rs => rs.map(r => r.dataset.channel)") == list(motion.channel_names)
    canvas = page.locator("#player")
    page.wait_for_timeout(300)
    first = _pixels(canvas.screenshot())
    # the skeleton is drawn in light blue (#9fd3ff); the floor grid is a dull grey-blue
    bones = _skeleton_pixels(first)
    assert bones.mean() > 0.001, "no skeleton on the canvas"
    head0 = page.locator("#timeline .head").evaluate("e => e.getBoundingClientRect().left")
    page.click("#play")
    page.wait_for_timeout(1200)
    page.click("#play")  # pause
    moved = _skeleton_pixels(_pixels(canvas.screenshot())) != bones
    assert moved.mean() > 0.0005, "the skeleton did not move"
    head1 = page.locator("#timeline .head").evaluate("e => e.getBoundingClientRect().left")
    assert head1 > head0 + 5  # the play head moved along
    page.click("#balance")
    rows.nth(motion.channel_names.index("RightForeArm.Xrotation")).click()
    page.wait_for_function("document.querySelector('#plot img') && document.querySelector('#plot img').naturalWidth > 0")
    page.evaluate("window.scrollTo(0, 0)")
    _shot(page, "motion", full_page=False)


def test_simulate_at_the_peak_from_a_shared_url(page, server, lib_dir):
    """``?at=peak``: the samples meet the target at their peak; the page says which frame
    and the player stands there; the hand error is the one at that frame."""
    with Library.open(lib_dir, read_only=True) as lib:
        peak = lib.motion_info("02_06")["effectors"]["right_hand"]["peak"]
    target = np.add(peak["position_task_m"], [0.05, 0.0, 0.0])
    page.goto(server + "/simulate?target=" + ",".join(f"{v:.4f}" for v in target) + "&at=peak&top=3")
    page.wait_for_selector("#simulate-report dd", timeout=120000)
    assert page.input_value("#at") == "peak"
    report = page.locator("#simulate-report")
    assert float(report.get_attribute("data-hand-error-m")) < 1e-3
    shown = re.search(r"at\s*peak: frame (\d+) \(([0-9.]+) s\)", report.inner_text())
    assert shown, report.inner_text()
    page.wait_for_function("window.motionlibPlayer && window.motionlibPlayer.skeletons.length === 2")
    t = page.evaluate("window.motionlibPlayer.time")
    assert abs(t - float(shown.group(2))) < 0.02


def _open_with_target(page, server, lib_dir):
    """The simulate page with a target 15/10/10 cm from 02_06's final hand."""
    with Library.open(lib_dir, read_only=True) as lib:
        final = lib.motion_info("02_06")["effectors"]["right_hand"]["position_task_m"]
    page.goto(server + "/simulate")
    for axis, v in zip("xyz", np.add(final, [0.15, 0.10, 0.10])):
        page.fill(f"#simulate-target input[name='{axis}']", f"{v:.4f}")


def test_simulate_for_a_5th_percentile_woman(page, server, lib_dir):
    """The body fields reach the library: the verification lists ANSUR II's p5 woman
    (1.525 m, the published figure) and the URL keeps the body."""
    _open_with_target(page, server, lib_dir)
    page.fill("#body", "female p5")
    page.click("#simulate-run")
    page.wait_for_selector("#simulate-report dd", timeout=120000)
    text = page.locator("#simulate-report").inner_text()
    assert re.search(r"female p5: stature 1\.525 m \(stature ratio", text), text
    assert float(page.locator("#simulate-report").get_attribute("data-hand-error-m")) < 1e-3
    assert page.locator("#reach").is_hidden()
    assert "body=female+p5" in page.url


def test_simulate_reaches_the_target_and_stores_a_variant(page, server, lib_dir):
    _open_with_target(page, server, lib_dir)
    page.click("#simulate-run")
    page.wait_for_selector("#simulate-report dd", timeout=120000)
    report = page.locator("#simulate-report")
    assert float(report.get_attribute("data-hand-error-m")) < 1e-3
    shown = re.search(r"hand error\s*([0-9.e+-]+) mm", report.inner_text())
    assert shown and float(shown.group(1)) < 1.0
    assert page.locator("#ranking tbody tr").count() >= 1
    page.wait_for_function("window.motionlibPlayer && window.motionlibPlayer.skeletons.length === 2")
    _shot(page, "simulate", full_page=False)
    page.click("#simulate-store")
    page.wait_for_selector("#stored a")
    href = page.get_attribute("#stored a", "href")
    with Library.open(lib_dir, read_only=True) as lib:
        info = lib.motion_info(int(href.rsplit("/", 1)[1]))
    assert info["origin"] == "variant"
