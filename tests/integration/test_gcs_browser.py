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


def test_page_shows_mission_and_commands_reach_drones(tmp_path: Path) -> None:
    """Map canvas fills in, markers move, a prompt set in the page reaches both companions, abort lands them."""
    playwright = pytest.importorskip("playwright.sync_api")
    base = free_base_port(2)
    gcs_ep = f"tcp://127.0.0.1:{free_port()}"
    gcs, url = start_gcs(base, gcs_ep, "--scene", "default")
    sim = start_sim(
        base,
        gcs_ep,
        "--prompt",
        "chair",
        "--speedup",
        "4",
        "--detector",
        "none",
        "--sync-every",
        "4",
        "--max-s",
        "120",
    )
    try:
        sim.wait_line(lambda s: s.startswith("ready"), 40)
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1360, "height": 860})
            page.goto(url + "/")
            # 1. the fused map fills in: explored-colour pixels on the visible canvas
            page.wait_for_function(f"() => ({EXPLORED_JS})() > 5000", timeout=25_000)
            # 2. drone markers move: both poses change in the page state
            first = page.evaluate("() => gcs.state.drones.map(d => d.pose && d.pose.px)")
            assert all(px is not None for px in first), first
            page.wait_for_function(
                """(first) => gcs.state.drones.every((d, k) => d.pose &&
                     Math.hypot(d.pose.px[0] - first[k][0], d.pose.px[1] - first[k][1]) > 4)""",
                arg=first,
                timeout=20_000,
            )
            assert page.evaluate("() => gcs.tiles") > 0
            # 3. a new prompt through the page (with its confirm dialog) reaches both companions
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
            # 4. abort: both fly back and land; the page shows the mission landed
            page.click("#abort")
            page.wait_for_selector("#confirm[open]", timeout=5_000)
            page.click("#confirm-ok")
            for i in (1, 2):
                sim.wait_line(lambda s, i=i: s == f"abort {i}", 10)
            for i in (1, 2):
                sim.wait_line(lambda s, i=i: s == f"landed {i}", 40)
            page.wait_for_function("() => gcs.state.mission.state === 'landed'", timeout=10_000)
            assert "landed" in page.inner_text("#mission")
            browser.close()
    finally:
        sim.stop()
        gcs.stop()
    assert not any("Traceback" in line for line in gcs.lines), "\n".join(gcs.lines[-20:])
