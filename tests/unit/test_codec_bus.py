"""Bus bookkeeping and the seeded in-memory hub: latency, loss, determinism, peers, claims, map requests."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config import SwarmConfig
from companion.link.bus import GCS_ID, BusCore, InMemoryHub
from companion.link.codec import (
    FORMAT_VERSION,
    Claim,
    FullMap,
    GcsCommand,
    Heartbeat,
    MapRequest,
    encode,
)

CRC = 1234


def _hb(x: float = 0.0) -> Heartbeat:
    return Heartbeat(x_m=x, y_m=0.0, z_m=2.0, yaw_rad=0.0)


def _hub(seed: int = 0, **kw: float) -> InMemoryHub:
    return InMemoryHub(
        SwarmConfig(peer_timeout_s=1.0, heartbeat_hz=2.0), CRC, np.random.default_rng(seed), 0.25, **kw
    )


def test_delivery_after_latency_ticks_not_to_sender() -> None:
    """A message sent at tick t reaches the other endpoints at t + latency, never the sender itself."""
    hub = _hub(latency_ticks=3)
    a, b, c = hub.endpoint(1), hub.endpoint(2), hub.endpoint(3)
    a.send(_hb(1.0))
    for _ in range(2):
        hub.step()
        assert b.receive() == [] and c.receive() == []
    hub.step()
    got_b, got_c = b.receive(), c.receive()
    assert [m.x_m for m in got_b if isinstance(m, Heartbeat)] == [1.0]
    assert [m.sender for m in got_c] == [1]
    assert all(not isinstance(m, Heartbeat) for m in a.receive())


def _trace(seed: int) -> list[tuple[int, int, int]]:
    hub = _hub(seed, loss_prob=0.3)
    eps = [hub.endpoint(i) for i in (1, 2, 3)]
    out = []
    for tick in range(40):
        for ep in eps:
            ep.send(Claim(frontier_id=tick, x_m=0.0, y_m=0.0, score=1.0, valid_for_s=5.0))
        hub.step()
        for ep in eps:
            out += [(ep.my_id, m.sender, m.seq) for m in ep.receive() if isinstance(m, Claim)]
    return out


def test_loss_is_seeded_and_reproducible() -> None:
    """With 30 % loss, the same seed delivers the same messages; another seed differs; about 70 % arrive."""
    a, b, other = _trace(5), _trace(5), _trace(6)
    assert a == b and a != other
    assert 0.6 < len(a) / (40 * 3 * 2) < 0.8


def test_bad_frames_are_dropped_and_counted() -> None:
    """Garbage, wrong version, wrong geometry, replays and our own echoes are counted; the rest pass."""
    hub = _hub()
    ep = hub.endpoint(1)
    good = encode(Heartbeat(sender=2, seq=5, geom_crc=CRC, x_m=0, y_m=0, z_m=1, yaw_rad=0))
    for frame in (
        b"\x00garbage",
        good[:10],
        good[:2] + bytes([FORMAT_VERSION + 7]) + good[3:],
        encode(Heartbeat(sender=2, seq=6, geom_crc=CRC + 1, x_m=0, y_m=0, z_m=1, yaw_rad=0)),
        good,
        good,
        encode(Heartbeat(sender=2, seq=4, geom_crc=CRC, x_m=0, y_m=0, z_m=1, yaw_rad=0)),
        encode(Heartbeat(sender=1, seq=99, geom_crc=CRC, x_m=0, y_m=0, z_m=1, yaw_rad=0)),
    ):
        ep.inject(frame)
    got = ep.receive()
    assert [(m.sender, m.seq) for m in got] == [(2, 5)]
    s = ep.stats
    assert (s["malformed"], s["wrong_version"], s["wrong_geometry"], s["stale"], s["own"]) == (2, 1, 1, 2, 1)


def test_restarted_sender_with_new_epoch_is_accepted() -> None:
    """A sender that restarts (new epoch) is heard again although its seq starts over."""
    core = BusCore(1, SwarmConfig(), CRC, clock=lambda: 0.0)
    first = Heartbeat(sender=2, seq=50, epoch=1, geom_crc=CRC, x_m=0, y_m=0, z_m=1, yaw_rad=0)
    again = Heartbeat(sender=2, seq=1, epoch=2, geom_crc=CRC, x_m=0, y_m=0, z_m=1, yaw_rad=0)
    assert core.accept(encode(first)) is not None
    assert core.accept(encode(again)) is not None
    assert core.accept(encode(again)) is None and core.stats["stale"] == 1


def test_silent_peer_lost_and_claim_released() -> None:
    """A peer silent for longer than peer_timeout_s is marked lost and its claim leaves active_claims."""
    hub = _hub()
    a, b = hub.endpoint(1), hub.endpoint(2)
    b.send(Claim(frontier_id=3, x_m=1.0, y_m=2.0, score=0.5, valid_for_s=100.0))
    hub.step()
    a.receive()
    assert list(a.active_claims()) == [2] and not a.peers()[2].lost
    for _ in range(4):  # 1.0 s at 0.25 s a tick: not yet past the timeout
        hub.step()
        a.receive()
    assert 2 in a.active_claims()
    hub.step()
    a.receive()
    assert a.peers()[2].lost and a.active_claims() == {}
    assert a.stats["peers_lost"] == 1 and a.stats["claims_released"] == 1
    b.send(_hb())  # it comes back: live again, claim stays released until it claims again
    hub.step()
    a.receive()
    assert not a.peers()[2].lost and a.active_claims() == {}


def test_claims_expire_and_can_be_withdrawn() -> None:
    """A claim lasts valid_for_s after receipt; released=True withdraws it at once."""
    t = [0.0]
    core = BusCore(1, SwarmConfig(peer_timeout_s=100.0), CRC, clock=lambda: t[0])
    c = Claim(sender=2, seq=1, geom_crc=CRC, frontier_id=1, x_m=0, y_m=0, score=1, valid_for_s=2.0)
    core.accept(encode(c))
    t[0] = 1.9
    assert 2 in core.active_claims()
    t[0] = 2.1
    assert core.active_claims() == {}
    core.housekeeping()
    assert core.stats["claims_expired"] == 1
    core.accept(
        encode(Claim(sender=3, seq=1, geom_crc=CRC, frontier_id=2, x_m=0, y_m=0, score=1, valid_for_s=9))
    )
    core.accept(
        encode(
            Claim(
                sender=3,
                seq=2,
                geom_crc=CRC,
                frontier_id=2,
                x_m=0,
                y_m=0,
                score=1,
                valid_for_s=9,
                released=True,
            )
        )
    )
    assert core.active_claims() == {}


def test_new_peer_is_asked_for_full_map_until_it_arrives() -> None:
    """First contact schedules a MapRequest, repeated every map_request_retry_s until a FullMap comes."""
    t = [0.0]
    core = BusCore(1, SwarmConfig(map_request_retry_s=1.0, peer_timeout_s=100.0), CRC, clock=lambda: t[0])
    core.accept(encode(Heartbeat(sender=2, seq=1, geom_crc=CRC, x_m=0, y_m=0, z_m=1, yaw_rad=0)))
    reqs = core.housekeeping()
    assert len(reqs) == 1 and isinstance(reqs[0], MapRequest) and reqs[0].target == 2
    t[0] = 0.5
    assert core.housekeeping() == []
    t[0] = 1.0
    assert len(core.housekeeping()) == 1
    full = FullMap(sender=2, seq=2, geom_crc=CRC, width_cells=4, n_channels=2, snapshot=1)
    core.accept(encode(full))
    t[0] = 5.0
    assert core.housekeeping() == [] and core.stats["full_maps_received"] == 1


def test_map_request_for_us_sets_the_full_map_flag_once() -> None:
    """A MapRequest aimed at us (or at everybody) raises full_map_requested() once; others do not."""
    hub = _hub()
    a, b, c = hub.endpoint(1), hub.endpoint(2), hub.endpoint(3)
    c.send(MapRequest(target=2))
    hub.step()
    a.receive()
    b.receive()
    assert not a.full_map_requested()
    assert b.full_map_requested() and not b.full_map_requested()


def test_gcs_command_reaches_drones_and_is_not_a_peer() -> None:
    """The ground station's commands are delivered; the ground station does not appear among peers."""
    hub = _hub()
    gcs, a = hub.endpoint(GCS_ID), hub.endpoint(1)
    gcs.send(GcsCommand(command="set_prompt", prompt="chair"))
    hub.step()
    got = a.receive()
    assert [(type(m).__name__, m.prompt) for m in got if isinstance(m, GcsCommand)] == [
        ("GcsCommand", "chair")
    ]
    assert GCS_ID not in a.peers()
    gcs.send(MapRequest(target=-1))  # the monitor asks for maps: we answer, it still is no peer
    gcs.send(_hb())
    hub.step()
    a.receive()
    assert a.full_map_requested() and GCS_ID not in a.peers()


def test_heartbeat_due_follows_rate() -> None:
    """heartbeat_due() is true at start and again 1/heartbeat_hz after each heartbeat."""
    hub = _hub()
    a = hub.endpoint(1)
    assert a.heartbeat_due()
    a.send(_hb())
    assert not a.heartbeat_due()
    hub.step()
    assert not a.heartbeat_due()
    hub.step()
    assert a.heartbeat_due()


def test_hub_rejects_bad_parameters() -> None:
    """Zero latency or a loss probability of 1 are refused with one-line errors."""
    with pytest.raises(ValueError, match="latency_ticks"):
        _hub(latency_ticks=0)
    with pytest.raises(ValueError, match="loss_prob"):
        _hub(loss_prob=1.0)


def test_map_message_of_another_shape_is_dropped() -> None:
    """With map_shape set, a map message whose own size fields disagree is counted as wrong_geometry."""
    hub = InMemoryHub(SwarmConfig(), CRC, np.random.default_rng(0), 0.25, map_shape=(2, 4))
    ep = hub.endpoint(1)
    ok = FullMap(sender=2, seq=1, geom_crc=CRC, width_cells=4, n_channels=2, snapshot=1)
    bad = FullMap(sender=2, seq=2, geom_crc=CRC, width_cells=5, n_channels=2, snapshot=1)
    ep.inject(encode(ok))
    ep.inject(encode(bad))
    assert [m.seq for m in ep.receive()] == [1] and ep.stats["wrong_geometry"] == 1


def test_full_map_answers_are_rate_limited() -> None:
    """Requests every tick get at most one full-map answer per map_request_retry_s; none is lost."""
    t = [0.0]
    core = BusCore(1, SwarmConfig(map_request_retry_s=1.0, peer_timeout_s=100.0), CRC, clock=lambda: t[0])
    answers = []
    for k in range(1, 13):  # a request every 0.25 s for 3 s
        t[0] = 0.25 * k
        core.accept(encode(MapRequest(sender=2, seq=k, geom_crc=CRC, target=1)))
        answers.append(core.full_map_requested())
    assert sum(answers) == 3 and answers[0]
    t[0] = 10.0
    assert core.full_map_requested() and not core.full_map_requested()
