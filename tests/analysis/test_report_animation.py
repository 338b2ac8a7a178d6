"""The animated report in a real browser: ``redlink analyze BAG --report F.html`` of the fixture
bag, opened from the file in Debian's headless Chromium driven by Playwright (the browser is the
system's ``chromium``; Playwright's own download is not used), with every network request
refused and counted. The page loads with none; playing advances the animation; the slider moves
the arm; and at a chosen frame the end effector is drawn where the bag says it is: the drawn
circle's centre in page coordinates, and the screenshot's pixel there, against the forward
kinematics of the bag's /joint_states of that step."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from redlink.analysis.bag import read_bag
from redlink.config import load_scenario
from redlink.scenario import build_mechanism

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "bags" / "fixtures" / "fixture_4r_B"
EE_RGB = (0x1A, 0x9A, 0x3A)            # the end effector's fill in the page's style


def chromium() -> str:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None:
        pytest.fail("Debian's chromium is needed for the report's browser test (apt-get install chromium)")
    return found


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report") / "report.html"
    run = subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "analyze", str(FIXTURE), "--report", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert out.is_file(), run.stderr
    return out


def test_report_animates_the_recorded_motion(report, tmp_path):
    from playwright import sync_api      # the test extra (pyproject.toml)
    bag = read_bag(FIXTURE)
    states = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: np.asarray(m.position) for _, m in bag["/joint_states"]}
    arm = build_mechanism(load_scenario(FIXTURE / "scenario.yaml"))
    requests: list[str] = []
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium(), args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1200, "height": 900})

        def refuse(route):
            if not route.request.url.startswith(("file:", "data:")):
                requests.append(route.request.url)
                route.abort()
            else:
                route.continue_()
        page.route("**/*", refuse)
        page.goto(report.as_uri())
        assert requests == [], f"the page asked the network for {requests}"
        assert page.evaluate("window.redlinkAnimations.length") == 1
        count = page.evaluate("window.redlinkAnimations[0].count")
        assert count >= 50 and page.evaluate("window.redlinkAnimations[0].frame") == 0

        # Play: the frame advances; pause: it stays.
        page.click("section.redlink-animation button")
        page.wait_for_function("window.redlinkAnimations[0].frame >= 5", timeout=10_000)
        page.click("section.redlink-animation button")
        held = page.evaluate("window.redlinkAnimations[0].frame")
        page.wait_for_timeout(300)
        assert page.evaluate("window.redlinkAnimations[0].frame") == held
        assert not page.evaluate("window.redlinkAnimations[0].playing")

        # The slider moves the arm to frame k.
        k = count * 2 // 3
        slider = page.locator("section.redlink-animation input[type=range]")
        slider.fill(str(k))
        assert page.evaluate("window.redlinkAnimations[0].frame") == k

        # Where the bag says the end effector is at that frame's step, in page coordinates.
        t_k = page.evaluate(f"window.redlinkAnimations[0].data.t[{k}]")
        stamp = min(states, key=lambda s: abs(s - t_k * 1e9 - min(states)))
        x, y, _phi = arm.forward_kinematics(states[stamp])
        svg = page.locator("section.redlink-animation svg")
        x0, y0, scale = (float(svg.get_attribute(a)) for a in ("data-x0", "data-y0", "data-scale"))
        page.evaluate("window.scrollTo(0, 0)")
        box = svg.bounding_box()
        border = svg.evaluate("e => [e.clientLeft, e.clientTop]")     # the drawing starts inside the border
        want = (box["x"] + border[0] + (x - x0) * scale, box["y"] + border[1] + (y0 - y) * scale)
        ee = page.locator("section.redlink-animation circle.ee").bounding_box()
        got = (ee["x"] + ee["width"] / 2, ee["y"] + ee["height"] / 2)
        assert abs(got[0] - want[0]) < 0.5 and abs(got[1] - want[1]) < 0.5, (got, want)
        # ... and the screenshot of that frame has the end effector's colour there.
        shot = tmp_path / "frame.png"
        page.screenshot(path=str(shot), full_page=True)
        browser.close()
    import matplotlib.image as mpimg
    pixels = mpimg.imread(shot)
    r, g, b = (pixels[round(want[1]), round(want[0]), :3] * 255).round()
    assert max(abs(r - EE_RGB[0]), abs(g - EE_RGB[1]), abs(b - EE_RGB[2])) < 30, (r, g, b)


def test_compare_report_moves_the_runs_in_step(tmp_path):
    """``redlink compare --report``: one animation per run, and moving one moves the others to
    the same simulated time."""
    from playwright import sync_api      # the test extra (pyproject.toml)
    out = tmp_path / "compare.html"
    run = subprocess.run([sys.executable, "-m", "redlink_nodes.cli", "compare", str(FIXTURE), "--scenario",
                          "lecture_4r_B_posture", "--set", "trajectory.duration=0.4", "--set", "sim.dt=0.01",
                          "--report", str(out)], capture_output=True, text=True, timeout=300)
    assert out.is_file(), run.stderr
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium(), args=["--no-sandbox"])
        page = browser.new_page()
        page.route("**/*", lambda route: route.abort() if not route.request.url.startswith(("file:", "data:"))
                   else route.continue_())
        page.goto(out.as_uri())
        assert page.evaluate("window.redlinkAnimations.length") == 2
        sliders = page.locator("section.redlink-animation input[type=range]")
        sliders.nth(0).fill("20")
        t = page.evaluate("window.redlinkAnimations.map(a => a.data.t[a.frame])")
        ends = page.evaluate("window.redlinkAnimations.map(a => a.data.t[a.count - 1])")
        browser.close()
    # The second run is shown at the first run's time, or at its own end if it is shorter.
    assert t[0] > 0 and (abs(t[1] - t[0]) < 0.011 or t[1] == ends[1]), (t, ends)
