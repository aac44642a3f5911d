"""Pure parts of the fault handling (issue 10), each checked without sockets:

- allocation records the frontier a drone yielded to a stronger peer claim, and takes it once the
  claim is gone (what a peer does when the claimant is lost);
- the MAVLink telemetry state counts an autopilot restart when its time since boot goes back;
- the SITL's land detector lands a descent that stops on furniture, as ArduPilot/PX4 do;
- the SITL's TCP server still reads a client that reconnects after the previous one vanished.
"""

from __future__ import annotations

import selectors
import socket
import struct
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import BiddingConfig
from companion.core.allocation import AllocationContext, PeerClaim, PeerState, make_strategy
from companion.core.frontiers import Frontier
from companion.link.mavlink_state import TelemetryState
from sitl.autopilot import Autopilot
from sitl.autopilot.flavor import ARDUPILOT, PX4, Flavor
from sitl.autopilot.link import VehicleLink
from sitl.config import AutopilotConfig, CameraConfig, VehicleConfig
from sitl.world.vehicle import Multirotor, VehicleState
from tests.unit.autopilot_helpers import DT, Outbox, cmd, set_mode

M = mavlink


def _ctx(costs: list[float], peers: list[PeerState], my_id: int = 1) -> AllocationContext:
    """Frontiers i at (5 (i + 1), 0) m with geodesic cost ``costs[i]``, utility 1, size 10."""
    fronts = [
        Frontier(i, np.zeros((10, 2), np.int64), (0.0, 0.0), 10, 1.0, (0, 0)) for i in range(len(costs))
    ]
    xy = np.array([[5.0 * (i + 1), 0.0] for i in range(len(costs))]).reshape(-1, 2)
    return AllocationContext(my_id, (0.0, 0.0), 0.0, fronts, xy, np.array(costs, float), peers)


def test_yield_is_recorded_and_taken_over_when_the_claim_goes() -> None:
    """Drone 1's best frontier (0) is claimed by a stronger drone 2: it goes to frontier 1 and the
    assignment names drone 2 and frontier 0's goal point; with drone 2's claim gone (lost peer,
    claim released) the same allocation takes frontier 0. Free best or all-contested: no yield."""
    strat = make_strategy("goalswarm", BiddingConfig(sep_lambda=0.0), np.random.default_rng(0))
    free = strat.allocate(_ctx([1.0, 3.0], []))
    assert free.frontier_id == 0 and free.yielded_to is None and free.yielded_xy is None
    strong = PeerClaim((5.0, 0.0), free.score + 1.0, 0.0)
    a = strat.allocate(_ctx([1.0, 3.0], [PeerState(2, (9.0, 9.0), strong)]))
    assert a.frontier_id == 1 and a.yielded_to == 2 and a.yielded_xy == (5.0, 0.0)
    lost = strat.allocate(_ctx([1.0, 3.0], [PeerState(2, (9.0, 9.0), None)]))
    assert lost.frontier_id == 0 and lost.target_xy == a.yielded_xy and lost.yielded_to is None
    weak = PeerClaim((5.0, 0.0), free.score - 1.0, 0.0)
    assert strat.allocate(_ctx([1.0, 3.0], [PeerState(2, (9.0, 9.0), weak)])).yielded_to is None
    both = [PeerState(2, (9.0, 9.0), strong), PeerState(3, (9.0, 9.0), PeerClaim((10.0, 0.0), 9.0, 0.0))]
    contested = strat.allocate(_ctx([1.0, 3.0], both))
    assert contested.contested and contested.frontier_id == 0 and contested.yielded_to is None


def _attitude(time_boot_ms: int) -> M.MAVLink_message:
    msg = M.MAVLink_attitude_message(time_boot_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    msg.pack(M.MAVLink(None, srcSystem=1, srcComponent=1))
    return msg


def test_boot_time_going_back_is_a_reboot() -> None:
    """time_boot_ms only grows while an autopilot runs: a step back by more than a second is a
    restart (counted once), jitter between message types is not, nor the uint32 wrap."""
    tel = TelemetryState()
    for t in (1000, 5000, 90_000, 89_500, 90_100):
        tel.apply(_attitude(t), 0.0)
    assert tel.reboots == 0
    tel.apply(_attitude(300), 0.0)  # restarted: 0.3 s since boot
    tel.apply(_attitude(400), 0.0)
    assert tel.reboots == 1 and tel.snapshot(0.0, 3.0).reboots == 1
    assert not tel.note_boot_time(2**32 - 10) and not tel.note_boot_time(20)  # wrapped after 49.7 days
    assert tel.note_boot_time(5) is False and tel.note_boot_time(2**31) is False
    assert tel.note_boot_time(1000) and tel.reboots == 2


class TableCollider:
    """A table top at ``top_m`` under the box |x|, |y| <= 1 m (the walls are elsewhere)."""

    def __init__(self, top_m: float) -> None:
        self.top_m = top_m

    def limit_motion(self, p0, p1, radius_m: float, half_height_m: float):  # noqa: ANN001, ANN201
        p = np.array(p1, dtype=np.float64)
        over = abs(p[0]) <= 1.0 + radius_m and abs(p[1]) <= 1.0 + radius_m
        floor = self.top_m + half_height_m
        if over and p0[2] >= floor - 1e-9 and p[2] < floor:
            p[2] = floor
            return p, True
        return p, False

    def gap_m(self, p, radius_m: float, half_height_m: float) -> float:  # noqa: ANN001
        over = abs(p[0]) <= 1.0 + radius_m and abs(p[1]) <= 1.0 + radius_m
        return float(p[2]) - half_height_m - self.top_m if over else float("inf")


def _over_table(flavor: Flavor, top_m: float = 0.75) -> tuple[Autopilot, Multirotor, Outbox]:
    """Airborne at 1.6 m over a table (the vehicle took off beside it and moved over it)."""
    vcfg = VehicleConfig()
    veh = Multirotor(vcfg, TableCollider(top_m), VehicleState(3.0, 0.0, 0.0))
    out = Outbox(1)
    ap = Autopilot(1, flavor, veh, out, AutopilotConfig(), vcfg, CameraConfig(), (-5.0, -5.0), (5.0, 5.0))
    _run(ap, veh, 1.1)
    if flavor is ARDUPILOT:
        assert set_mode(ap, out, "GUIDED") == M.MAV_RESULT_ACCEPTED
    assert cmd(ap, out, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    alt = 1.5 if flavor is ARDUPILOT else ap.geo.alt_m + 1.6
    assert cmd(ap, out, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == M.MAV_RESULT_ACCEPTED
    _run(ap, veh, 4.0)
    veh.teleport(VehicleState(0.0, 0.0, veh.state.z_m))  # now over the table, hovering
    ap.hold_m = np.array([0.0, 0.0, veh.state.z_m])
    _run(ap, veh, 0.5)
    assert veh.state.z_m > 1.4 and not ap.on_ground
    return ap, veh, out


def _run(ap: Autopilot, veh: Multirotor, seconds: float) -> None:
    for _ in range(int(round(seconds / DT))):
        ap.update(DT)
        veh.step(DT)


@pytest.mark.parametrize("flavor", [ARDUPILOT, PX4], ids=["ardupilot", "px4"])
def test_land_on_furniture_is_detected_and_disarms(flavor: Flavor) -> None:
    """LAND over a 0.75 m table: the descent stops on the table top; after land_detect_s of no
    descent the autopilot reports ON_GROUND and disarms land_disarm_s later (not stuck in LAND)."""
    ap, veh, out = _over_table(flavor)
    if flavor is ARDUPILOT:
        assert cmd(ap, out, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    else:
        assert set_mode(ap, out, "AUTO_LAND") == M.MAV_RESULT_ACCEPTED
    # 1.6 m -> 0.85 m at 0.5 m/s is 1.5 s; then the detector's 1 s, then the disarm delay (2 s)
    _run(ap, veh, 1.5 + 0.5 + ap.cfg.land_detect_s)
    assert veh.state.z_m == pytest.approx(0.75 + 0.1, abs=0.01)
    assert ap.landed_state == M.MAV_LANDED_STATE_ON_GROUND and ap.armed
    _run(ap, veh, ap.cfg.land_disarm_s + 0.2)
    assert not ap.armed and any("Landed" in m.text for m in out.of("STATUSTEXT"))


def test_rest_height_is_forgotten_once_the_vehicle_leaves() -> None:
    """Landed on the table, re-armed and taken off again: back in the air it is not 'on ground'
    at the table's height any more (a later hover at that height is flight, not a landing)."""
    ap, veh, out = _over_table(ARDUPILOT)
    assert cmd(ap, out, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    _run(ap, veh, 6.0)
    assert not ap.armed and ap.rest_z_m is not None
    assert set_mode(ap, out, "GUIDED") == M.MAV_RESULT_ACCEPTED
    assert cmd(ap, out, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert cmd(ap, out, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0.5) == M.MAV_RESULT_ACCEPTED
    _run(ap, veh, 3.0)
    assert veh.state.z_m > 1.2 and ap.rest_z_m is None and not ap.on_ground


def _serve_once(link: VehicleLink, sel: selectors.BaseSelector, timeout_s: float = 1.0) -> list:
    out: list = []
    for key, _ in sel.select(timeout=timeout_s):
        lk, endpoint, kind = key.data
        out.extend(lk.on_readable(endpoint, kind, key.fileobj))
    return out


def test_tcp_client_dropped_while_sending_does_not_deafen_the_next() -> None:
    """A TCP client that vanishes while the SITL sends to it is dropped and unregistered: the next
    client (which gets the same file descriptor number) is read, so its commands arrive."""
    sel = selectors.DefaultSelector()
    link = VehicleLink(1, sel, None)
    srv = link.add_tcp_server("127.0.0.1", 0)
    port = srv.sock.getsockname()[1]
    gone = socket.create_connection(("127.0.0.1", port))
    _serve_once(link, sel)  # accept
    assert len(srv.clients) == 1
    gone.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    gone.close()  # reset: the next sends fail
    hb = link.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
    for _ in range(50):
        if not srv.clients:
            break
        link.send(hb)
        time.sleep(0.01)
    assert not srv.clients, "the dead client was never dropped"
    new = socket.create_connection(("127.0.0.1", port))
    try:
        _serve_once(link, sel)  # accept (very likely on the dead client's descriptor number)
        gcs = M.MAVLink(None, srcSystem=255, srcComponent=190)
        new.sendall(gcs.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(gcs))
        got = []
        for _ in range(20):
            got += _serve_once(link, sel, 0.1)
            if got:
                break
        assert [m.get_type() for m in got] == ["HEARTBEAT"] and got[0].get_srcSystem() == 255
    finally:
        new.close()
        link.close()
        sel.close()
