"""MAVLink 2 signing: the frame check, key files, and the SITL vehicle link that admits or drops frames.

The vehicle-link tests run a real :class:`sitl.autopilot.link.VehicleLink` with a UDP endpoint on loopback
and an :class:`~sitl.autopilot.Autopilot` behind it: frames are packed by pymavlink encoders (signed
with the right key, a wrong key, or not at all), sent over the socket, parsed and checked by the link
exactly as in ``goalswarm sitl``; what passes is handled by the autopilot, whose answers come back
over the socket.
"""

from __future__ import annotations

import hashlib
import selectors
import socket
import stat
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.cli import main as goalswarm
from companion.config import ConfigError, load_config
from companion.link.mavlink_signing import LinkSigner
from companion.link.signing import (
    NEW_STREAM_WINDOW_TICKS,
    TICKS_PER_S,
    SigningKeyError,
    Verdict,
    check_frame,
    load_key,
    parse_key,
    signing_timestamp,
)
from companion.mission_config import LinkConfig, LinkSigningConfig, load_mission
from sitl.autopilot import Autopilot
from sitl.autopilot.flavor import ARDUPILOT
from sitl.autopilot.link import VehicleLink
from sitl.autopilot.signing import SigningStoreError, VehicleSigning
from sitl.config import AutopilotConfig, CameraConfig, SigningConfig, SitlConfig, VehicleConfig
from sitl.world.vehicle import Multirotor, VehicleState

M = mavlink
KEY = hashlib.sha256(b"right").digest()
WRONG = hashlib.sha256(b"wrong").digest()
NOW_TS = signing_timestamp(1.8e9)  # 2027


def encoder(sysid: int, key: bytes | None = None, ts: int = NOW_TS, link_id: int = 0) -> M.MAVLink:
    """A pymavlink encoder that signs with ``key`` from timestamp ``ts`` (unsigned without a key)."""
    enc = M.MAVLink(None, srcSystem=sysid, srcComponent=190)
    if key is not None:
        enc.signing.secret_key, enc.signing.sign_outgoing = key, True
        enc.signing.timestamp, enc.signing.link_id = ts, link_id
    return enc


def arm(enc: M.MAVLink) -> bytes:
    return enc.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc)


def parsed(frame: bytes) -> M.MAVLink_message:
    msgs = M.MAVLink(None).parse_buffer(frame)
    assert msgs and len(msgs) == 1
    return msgs[0]


def _check(frame: bytes, streams: dict, local_ts: int = NOW_TS, key: bytes = KEY) -> Verdict:
    m = parsed(frame)
    return check_frame(key, m.get_msgbuf(), m.get_srcSystem(), m.get_srcComponent(), streams, local_ts)[0]


def test_check_frame_rules() -> None:
    """Signed with the key: OK; unsigned, wrong key, altered byte, replay, a new stream > 1 min old: refused;
    a forged frame with a far-future timestamp does not block the genuine stream (pymavlink's check would)."""
    streams: dict[tuple[int, int, int], int] = {}
    good = encoder(250, KEY)
    assert _check(arm(good), streams) is Verdict.OK
    first = arm(good)
    assert _check(first, streams) is Verdict.OK
    assert _check(first, streams) is Verdict.REPLAY
    assert _check(arm(encoder(250)), streams) is Verdict.UNSIGNED
    assert _check(arm(encoder(250, WRONG, NOW_TS + 10**9)), streams) is Verdict.BAD_SIGNATURE
    assert _check(arm(good), streams) is Verdict.OK  # the forged future timestamp was not recorded
    altered = bytearray(arm(good))
    altered[14] ^= 0x01  # payload byte: CRC recomputed below so that only the signature is wrong
    crc = mavlink.x25crc(altered[1:-15])
    crc.accumulate(bytes([M.MAVLink_command_long_message.crc_extra]))
    altered[-15:-13] = crc.crc.to_bytes(2, "little")
    assert _check(bytes(altered), streams) is Verdict.BAD_SIGNATURE
    old = encoder(250, KEY, NOW_TS - NEW_STREAM_WINDOW_TICKS - TICKS_PER_S, link_id=7)
    assert _check(arm(old), streams) is Verdict.OLD_TIMESTAMP
    recent = encoder(250, KEY, NOW_TS - NEW_STREAM_WINDOW_TICKS + TICKS_PER_S, link_id=8)
    assert _check(arm(recent), streams) is Verdict.OK
    assert signing_timestamp(1_420_070_400 + 1.0) == 100_000  # 10 us ticks since 2015-01-01


def test_key_files(tmp_path: Path) -> None:
    """Raw 32 bytes and 64 hex characters load; anything else (and the all-zero key) is one clear line."""
    (tmp_path / "raw").write_bytes(KEY)
    (tmp_path / "hex").write_text(KEY.hex().upper() + "\n")
    assert load_key(tmp_path / "raw") == KEY == load_key(tmp_path / "hex")
    for content in (b"", b"abc", KEY.hex()[:-1].encode(), b"zz" * 32, bytes(32)):
        with pytest.raises(SigningKeyError) as info:
            parse_key(content, "k")
        assert "\n" not in str(info.value)
    with pytest.raises(SigningKeyError, match="cannot read signing key"):
        load_key(tmp_path / "missing")


def test_shipped_configs_sign_nothing(tmp_path: Path) -> None:
    """Signing is off by default on both ends (the shipped YAML mirrors the models); install needs a key."""
    root = Path(__file__).resolve().parents[2]
    assert load_mission(root / "configs" / "mission.yaml").link.signing == LinkSigningConfig()
    assert load_config(root / "configs" / "sitl.yaml", SitlConfig).signing == SigningConfig()
    bad = tmp_path / "link.yaml"
    bad.write_text("signing:\n  install: true\n")
    with pytest.raises(ConfigError, match="install needs key_file"):
        load_config(bad, LinkConfig)


def test_keys_cli_and_sitl_bad_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``goalswarm keys signing`` writes MAVProxy's passphrase key (hex, 0600) and refuses to overwrite;
    ``goalswarm sitl`` with a bad key file exits 2 with one line."""
    out = tmp_path / "k.hex"
    assert goalswarm(["keys", "signing", "--out", str(out), "--passphrase", "right"]) == 0
    assert load_key(out) == KEY and stat.S_IMODE(out.stat().st_mode) == 0o600
    assert goalswarm(["keys", "signing", "--out", str(out)]) == 2
    assert goalswarm(["keys", "signing", "--out", str(out), "--force"]) == 0 and load_key(out) != KEY
    capsys.readouterr()
    (tmp_path / "bad").write_text("not a key")
    assert goalswarm(["sitl", "--scene", "none", "--signing-key", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip()
    assert "not a MAVLink signing key" in err and len(err.splitlines()) == 1


class Rig:
    """A VehicleLink (UDP on loopback) with its autopilot, and a client socket playing the ground station."""

    def __init__(self, store: Path | None, trust_primary: bool = False) -> None:
        self.sel = selectors.DefaultSelector()
        self.link = VehicleLink(1, self.sel, None, ARDUPILOT.unsigned_ok_msgs, trust_primary, store)
        self.ep = self.link.add_udp(("127.0.0.1", 0), None)
        vcfg = VehicleConfig()
        veh = Multirotor(vcfg, None, VehicleState(0.0, 0.0, 0.0))
        self.ap = Autopilot(
            1, ARDUPILOT, veh, self.link, AutopilotConfig(ekf_init_s=0.0), vcfg, CameraConfig(),
            (-5.0, -5.0), (5.0, 5.0), signing=self.link.signing,
        )  # fmt: skip
        self.client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.client.bind(("127.0.0.1", 0))
        self.client.settimeout(2.0)
        self.parser = M.MAVLink(None)

    def deliver(self, frame: bytes) -> list[M.MAVLink_message]:
        """Send one frame to the vehicle; what the link admitted (and handed to the autopilot)."""
        self.client.sendto(frame, self.ep.sock.getsockname())
        assert self.sel.select(timeout=2.0), "datagram did not arrive"
        msgs = self.link.on_readable(self.ep, "udp", self.ep.sock)
        for m in msgs:
            self.ap.handle(m)
        return msgs

    def replies(self) -> list[M.MAVLink_message]:
        """Frames the vehicle sent back (to the client, a learnt UDP peer)."""
        self.client.settimeout(0.0)
        out: list[M.MAVLink_message] = []
        try:
            while True:
                out.extend(self.parser.parse_buffer(self.client.recv(65536)) or [])
        except BlockingIOError:
            pass
        return out

    def acks(self) -> list[int]:
        return [m.result for m in self.replies() if m.get_type() == "COMMAND_ACK"]

    def close(self) -> None:
        self.client.close()
        self.link.close()
        self.sel.close()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path / "vehicle1.signing")
    yield r
    r.close()


def _setup_signing(enc: M.MAVLink, key: bytes, ts: int = 0) -> bytes:
    return enc.setup_signing_encode(1, 1, list(key), ts).pack(enc)


def test_setup_signing_installs_persists_and_signs(rig: Rig, tmp_path: Path) -> None:
    """Unsigned SETUP_SIGNING to a keyless vehicle installs the key: it is stored (key + timestamp, 0600)
    and from then on every frame the vehicle sends is signed with it; a restart loads it back."""
    enc = encoder(250)
    guided = enc.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0).pack(enc)
    assert len(rig.deliver(guided)) == 1 and rig.acks() == [M.MAV_RESULT_ACCEPTED]  # no key: all admitted
    assert rig.deliver(_setup_signing(encoder(250), KEY, NOW_TS))
    assert rig.link.signing.enabled and rig.link.signing.timestamp >= NOW_TS
    store = tmp_path / "vehicle1.signing"
    assert store.read_bytes()[:32] == KEY and stat.S_IMODE(store.stat().st_mode) == 0o600
    rig.ap.send_built(M.MAVLINK_MSG_ID_HEARTBEAT)
    hb = [m for m in rig.replies() if m.get_type() == "HEARTBEAT"][-1]
    verdict, _ = check_frame(KEY, hb.get_msgbuf(), 1, 1, {}, 0)
    assert verdict is Verdict.OK
    rig.link.close()  # persists the timestamp
    again = VehicleSigning(M.MAVLink(None, 1, 1), frozenset(), store)
    assert again.load() and again.timestamp >= rig.link.signing.timestamp


def test_signed_admitted_others_dropped_and_counted(rig: Rig) -> None:
    """With a key: signed commands act; unsigned, wrongly signed, replayed and stale ones never reach the
    autopilot (no ACK, vehicle stays disarmed) and are counted per reason; unsigned RADIO_STATUS passes."""
    rig.link.signing.install(KEY, NOW_TS)
    rig.replies()
    dropped = [
        arm(encoder(250)),
        arm(encoder(251, WRONG)),
        arm(encoder(252, KEY, NOW_TS - NEW_STREAM_WINDOW_TICKS - TICKS_PER_S)),
    ]
    for frame in dropped:
        assert rig.deliver(frame) == []
    assert not rig.ap.armed and rig.acks() == []
    good = encoder(253, KEY, rig.link.signing.timestamp)
    frame = arm(good)
    assert len(rig.deliver(frame)) == 1 and rig.ap.armed and rig.acks() == [M.MAV_RESULT_ACCEPTED]
    assert rig.deliver(frame) == [] and rig.acks() == []  # the same frame again: a replay
    radio = encoder(254)
    assert len(rig.deliver(radio.radio_status_encode(200, 180, 100, 20, 10, 0, 0).pack(radio))) == 1
    c = rig.link.counters
    assert (c["signing_unsigned"], c["signing_bad_signature"], c["signing_old_timestamp"]) == (1, 1, 1)
    assert c["signing_replay"] == 1 and rig.link.signing_rejected == 4


def test_zero_key_disables_only_when_signed(rig: Rig, tmp_path: Path) -> None:
    """An unsigned all-zero SETUP_SIGNING is dropped; signed with the key it turns signing off (stored
    as zeros), after which unsigned commands act again. Refused while armed (ArduPilot)."""
    rig.link.signing.install(KEY, NOW_TS)
    assert rig.deliver(_setup_signing(encoder(250), bytes(32))) == []
    assert rig.link.signing.enabled
    good = encoder(251, KEY, rig.link.signing.timestamp)
    rig.ap.armed = True
    rig.deliver(_setup_signing(good, bytes(32)))
    texts = [m.text for m in rig.replies() if m.get_type() == "STATUSTEXT"]
    assert rig.link.signing.enabled and "ERROR: Won't setup signing when armed" in texts
    rig.ap.armed = False
    rig.deliver(_setup_signing(good, bytes(32)))
    assert not rig.link.signing.enabled
    assert (tmp_path / "vehicle1.signing").read_bytes()[:32] == bytes(32)
    assert len(rig.deliver(arm(encoder(250)))) == 1 and rig.ap.armed


def test_trusted_primary_and_bad_store(tmp_path: Path) -> None:
    """trust_primary_link: the primary endpoint admits unsigned frames (ArduPilot's channel 0); a store
    of the wrong size is a one-line error and is left as it was."""
    r = Rig(None, trust_primary=True)
    try:
        r.link.signing.install(KEY, NOW_TS)
        assert len(r.deliver(arm(encoder(250)))) == 1 and r.link.signing_rejected == 0
    finally:
        r.close()
    bad = tmp_path / "vehicle1.signing"
    bad.write_bytes(b"short")
    with pytest.raises(SigningStoreError) as info:
        VehicleSigning(M.MAVLink(None, 1, 1), frozenset(), bad).load()
    assert "\n" not in str(info.value) and bad.read_bytes() == b"short"


def test_link_signer_admits_and_counts() -> None:
    """The companion's check: only frames signed with its key (and unsigned radio status) are used, unsigned
    ones also while installing the key, never wrongly signed ones; an accepted frame raises its timestamp."""
    mav = encoder(201, KEY, NOW_TS)
    signer = LinkSigner(KEY, 0, threading.Lock())
    autopilot = encoder(1, KEY, NOW_TS + 5 * TICKS_PER_S)
    hb = autopilot.heartbeat_encode(2, 3, 0, 0, 0)
    assert signer.admit(parsed(hb.pack(autopilot)), mav) and mav.signing.timestamp > NOW_TS + 4 * TICKS_PER_S
    assert not signer.admit(parsed(hb.pack(encoder(1))), mav)
    assert not signer.admit(parsed(hb.pack(encoder(1, WRONG))), mav)
    radio = encoder(51)
    assert signer.admit(parsed(radio.radio_status_encode(200, 180, 100, 20, 10, 0, 0).pack(radio)), mav)
    assert signer.rejected == 2
    signer.accept_unsigned = True  # installing: the autopilot has no key yet
    assert signer.admit(parsed(hb.pack(encoder(1))), mav) and not signer.admit(
        parsed(hb.pack(encoder(1, WRONG))), mav
    )
    old, new = encoder(201, KEY, 500), encoder(201, KEY, 100)
    LinkSigner.carry_over(type("C", (), {"mav": old})(), type("C", (), {"mav": new})())
    assert new.signing.timestamp == 501  # a reopened connection continues the same stream
