"""The ground station in headless Chromium against a running 2-drone mission (tests/integration/swarm_sim.py).

The mission is the swarm sim: real Agents in a lockstep World, each on a real ZMQ SwarmBus, the GCS
a real ``goalswarm gcs`` process. Chromium (Debian package) is driven by Playwright.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.integration.gcs_procs import free_base_port, free_port, start_gcs, start_sim

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
EXPLORED_JS = """() => {
  if (!(window.gcs && window.gcs.hello)) return 0;
  // pixels of the explored colour on the visible map canvas
  const g = document.getElementById('map').getContext('2d');
  const d = g.getImageData(0, 0, 960, 960).data; let n = 0;
  for (let i = 0; i < d.length; i += 4) if (d[i] === 205 && d[i + 1] === 205 && d[i + 2] === 200) n++;
  return n;
}"""


pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} missing (scripts/install_browser.sh)"
    ),
]


def test_page_flies_a_mission_and_commands_reach_drones() -> None:
    """From the page: start (after a cancelled confirm) -> both drones take off, the map canvas fills in,
    the markers move; the heat toggle and PNG export work; a new prompt reaches both companions;
    abort flies them home and lands them."""
    playwright = pytest.importorskip("playwright.sync_api")
    base = free_base_port(2)
    gcs_ep = f"tcp://127.0.0.1:{free_port()}"
    gcs, url = start_gcs(base, gcs_ep, "--scene", "default")
    sim = start_sim(
        base, gcs_ep, "--speedup", "4", "--detector", "none", "--sync-every", "4", "--max-s", "120"
    )
    try:
        sim.wait_line(lambda s: s.startswith("ready"), 40)
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1360, "height": 860})
            page.goto(url + "/")
            # the drones wait on the ground (their idle heartbeats give the poses)
            page.wait_for_function("() => gcs.state && gcs.state.drones.every(d => d.pose)", timeout=15_000)
            home = page.evaluate("() => gcs.state.drones.map(d => d.pose.px)")
            # 1. start, with the confirm dialog: cancel sends nothing, confirm sends prompt + start
            page.fill("#prompt", "chair")
            page.click("#start")
            page.wait_for_selector("#confirm[open]", timeout=5_000)
            page.click("#confirm-cancel")
            page.wait_for_function("() => document.getElementById('toast').textContent.includes('cancelled')")
            page.click("#start")
            page.wait_for_selector("#confirm[open]", timeout=5_000)
            assert "chair" in page.inner_text("#confirm-text")
            page.click("#confirm-ok")
            for i in (1, 2):
                sim.wait_line(lambda s, i=i: s == f"start {i}", 10)
            assert [s for s in sim.lines if s.startswith("prompt ")] == ["prompt 1 chair", "prompt 2 chair"]
            # 2. the fused map fills in: explored-colour pixels on the visible canvas
            page.wait_for_function(f"() => ({EXPLORED_JS})() > 5000", timeout=25_000)
            assert page.evaluate("() => gcs.tiles") > 0
            # 3. the drone markers move (poses in the page state)
            page.wait_for_function(
                """(home) => gcs.state.drones.every((d, k) =>
                     Math.hypot(d.pose.px[0] - home[k][0], d.pose.px[1] - home[k][1]) > 10)""",
                arg=home,
                timeout=20_000,
            )
            # the heat overlay toggle brings the value-map layer's tiles; Export PNG downloads the view
            page.check("#heat")
            page.wait_for_function("() => (gcs.tilesByLayer.heat || 0) > 0", timeout=10_000)
            with page.expect_download(timeout=10_000) as dl:
                page.click("#snapshot")
            png = Path(dl.value.path()).read_bytes()
            assert dl.value.suggested_filename.endswith(".png") and png[:8] == b"\x89PNG\r\n\x1a\n"
            # 4. a new prompt through the page reaches both companions
            page.fill("#prompt", "wooden table")
            page.click("#set-prompt")
            page.wait_for_selector("#confirm[open]", timeout=5_000)
            assert "wooden table" in page.inner_text("#confirm-text")
            page.click("#confirm-ok")
            for i in (1, 2):
                sim.wait_line(lambda s, i=i: s == f"prompt {i} wooden table", 10)
            page.wait_for_function("() => gcs.state.mission.prompt === 'wooden table'", timeout=5_000)
            if os.environ.get("GCS_SCREENSHOT"):
                page.screenshot(path=os.environ["GCS_SCREENSHOT"])
            # 5. abort: both fly back to their start and land; the page shows the mission landed
            page.click("#abort")
            page.wait_for_selector("#confirm[open]", timeout=5_000)
            page.click("#confirm-ok")
            for i in (1, 2):
                line = sim.wait_line(lambda s, i=i: s.startswith(f"home {i} "), 40)
                assert line.endswith("(home)"), line
            for i in (1, 2):
                sim.wait_line(lambda s, i=i: s == f"landed {i}", 20)
            page.wait_for_function("() => gcs.state.mission.state === 'landed'", timeout=10_000)
            assert "landed" in page.inner_text("#mission")
            final = page.evaluate("() => gcs.state.drones.map(d => [d.pose.px, d.pose.z_m])")
            for (px, z_m), start in zip(final, home, strict=True):
                assert abs(px[0] - start[0]) < 12 and abs(px[1] - start[1]) < 12, (px, start)  # 0.6 m
                assert z_m < 0.3
            browser.close()
    finally:
        sim.stop()
        gcs.stop()
    assert not any("Traceback" in line for line in gcs.lines), "\n".join(gcs.lines[-20:])
