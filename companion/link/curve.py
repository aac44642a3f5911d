"""ZMQ CURVE keys for the swarm bus and the detector link, a ZAP handler that admits only listed
public keys, and a handshake monitor that tells why a CURVE handshake failed.

Key directory layout (written by ``goalswarm keys generate``), ZMQ certificate files:
``drone-<id>.key`` (public key) and ``drone-<id>.key_secret`` (public + secret), the ground
station's ``gcs.key`` / ``gcs.key_secret`` and the detector server's ``detector.key`` /
``detector.key_secret``. Every drone's directory holds every public key of the swarm and its own
secret file.

Each link admits only its own peers (:func:`allowed_names`): the file ``<link>.allow`` of the
directory (``swarm.allow``, ``detector.allow``: one key name a line, ``#`` comments), written by
``goalswarm keys generate``, lists them; without one, the swarm bus admits the drones
(``drone-*``) and the ground station (``gcs``), and the detector admits the drones only. So the
detector's own key is never a swarm peer, and the ground station's key does not buy detector
time. A peer is admitted when its public key is that of a listed name; anything else is refused,
logged and counted.

:class:`ZapHandler` answers ZAP requests (RFC 27) without a thread: the bus (and the detector
server) polls its socket in the same loop as its own sockets, so a handshake completes within one
``receive()`` (or serve-loop) step. A ZAP handler only sees CURVE clients whose hello it could
decrypt; a plaintext client (mechanism mismatch) or a client holding the wrong server key fails
earlier, inside ZMQ, which :class:`HandshakeMonitor` reports from the socket's monitor events.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import zmq
import zmq.auth
import zmq.utils.monitor
import zmq.utils.z85

__all__ = [
    "HANDSHAKE_EVENTS",
    "ZAP_ENDPOINT",
    "CurveError",
    "LINKS",
    "HandshakeMonitor",
    "KeyPair",
    "ZapHandler",
    "allowed_names",
    "default_members",
    "explain_handshake_failure",
    "generate_keys",
    "key_name",
    "list_keys",
    "load_keypair",
    "load_public_key",
    "make_curve_client",
    "make_curve_server",
    "write_allow_lists",
]

log = logging.getLogger(__name__)

ZAP_ENDPOINT = "inproc://zeromq.zap.01"
ZAP_DOMAIN = "goalswarm"
LINKS = ("swarm", "detector")
"""The links with a CURVE server, each with its own allow-list."""


class CurveError(ValueError):
    """A missing or unreadable key; ``str()`` is one line."""


KeyPair = tuple[bytes, bytes]
"""(public, secret) Z85-encoded 40-byte keys."""


_NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def key_name(node_id: int | str) -> str:
    """File stem of a node's keys: ``drone-<id>`` for a drone id, ``gcs`` for id 0, else the name itself.

    A name is a name, never a path: letters, digits, ``_``, ``.`` and ``-`` (not first), at most 64
    characters; anything else (``../x``, ``a/b``, empty) is a :class:`CurveError`."""
    if isinstance(node_id, int):
        return "gcs" if node_id == 0 else f"drone-{node_id}"
    name = str(node_id)
    if not _NAME_RE.fullmatch(name) or ".." in name:
        raise CurveError(f"key name {name!r} is not a plain name (letters, digits, '_', '.', '-'; no paths)")
    return name


def generate_keys(keys_dir: Path, node_id: int | str, overwrite: bool = False) -> tuple[Path, Path]:
    """Create a CURVE keypair for one node (zmq.curve_keypair); returns (public file, secret file).

    CurveError (one line) for a bad name or a directory that cannot be created or written."""
    name = key_name(node_id)
    pub = keys_dir / f"{name}.key"
    sec = keys_dir / f"{name}.key_secret"
    if keys_dir.exists() and not keys_dir.is_dir():
        raise CurveError(f"{keys_dir} exists and is not a directory")
    try:
        keys_dir.mkdir(parents=True, exist_ok=True)
        if not overwrite and (pub.exists() or sec.exists()):
            raise CurveError(f"keys for {name} already exist in {keys_dir} (use --force to replace them)")
        public, secret = zmq.auth.create_certificates(str(keys_dir), name)
        Path(secret).chmod(0o600)
    except OSError as err:
        raise CurveError(f"cannot write keys in {keys_dir}: {err.strerror or err}") from None
    return Path(public), Path(secret)


def _load(path: Path) -> tuple[bytes, bytes | None]:
    try:
        public, secret = zmq.auth.load_certificate(str(path))
    except (OSError, ValueError) as err:
        raise CurveError(f"cannot read CURVE key {path}: {err}") from None
    return public, secret


def load_public_key(keys_dir: Path, node_id: int | str) -> bytes:
    """Z85 public key of a node; raises :class:`CurveError` if its ``.key`` file is missing."""
    path = keys_dir / f"{key_name(node_id)}.key"
    if not path.is_file():
        raise CurveError(f"no public key {path.name} in {keys_dir}")
    return _load(path)[0]


def load_keypair(keys_dir: Path, node_id: int | str) -> KeyPair:
    """(public, secret) of a node from its ``.key_secret`` file."""
    path = keys_dir / f"{key_name(node_id)}.key_secret"
    if not path.is_file():
        raise CurveError(f"no secret key {path.name} in {keys_dir}")
    public, secret = _load(path)
    if secret is None:
        raise CurveError(f"{path} holds no secret key")
    return public, secret


def list_keys(keys_dir: Path) -> list[tuple[str, bytes, bool]]:
    """(name, public key, has secret file) for every ``*.key`` file, sorted by name."""
    if not keys_dir.is_dir():
        raise CurveError(f"{keys_dir} is not a directory")
    out = []
    for path in sorted(keys_dir.glob("*.key")):
        public, _ = _load(path)
        out.append((path.stem, public, path.with_suffix(".key_secret").is_file()))
    return out


def default_members(link: str, name: str) -> bool:
    """Whether key ``name`` is admitted on ``link`` when the directory has no ``<link>.allow``:
    drones on both links, the ground station on the swarm bus only."""
    if link not in LINKS:
        raise CurveError(f"unknown link {link!r} (one of {', '.join(LINKS)})")
    drone = name.startswith("drone-") and name[len("drone-") :].isdigit()
    return drone or (link == "swarm" and name == "gcs")


def allowed_names(keys_dir: Path, link: str) -> list[str]:
    """The key names ``link`` admits: those of ``keys_dir/<link>.allow``, else :func:`default_members`
    among the directory's keys. A listed name without its ``.key`` file is a :class:`CurveError`."""
    names = [name for name, _, _ in list_keys(keys_dir)]
    allow = keys_dir / f"{link}.allow"
    if not allow.is_file():
        return [n for n in names if default_members(link, n)]
    try:
        text = allow.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise CurveError(f"cannot read {allow}: {err}") from None
    listed = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
    listed = [n for n in listed if n]
    missing = sorted(set(listed) - set(names))
    if missing:
        raise CurveError(f"{allow} lists {missing[0]}, which has no {missing[0]}.key in {keys_dir}")
    return list(dict.fromkeys(listed))


def write_allow_lists(keys_dir: Path) -> list[Path]:
    """Create or extend ``<link>.allow`` for each link with the directory's keys that belong to it
    by default (:func:`default_members`); names already listed (or removed by hand from an existing
    file) are left as they are, except that newly generated keys are appended."""
    names = [name for name, _, _ in list_keys(keys_dir)]
    written = []
    for link in LINKS:
        allow = keys_dir / f"{link}.allow"
        members = [n for n in names if default_members(link, n)]
        if allow.is_file():
            listed = set(allowed_names(keys_dir, link))
            text = allow.read_text(encoding="utf-8")
            new = [n for n in members if n not in listed and f"# removed: {n}" not in text]
            if new:
                allow.write_text(text.rstrip("\n") + "\n" + "".join(f"{n}\n" for n in new), encoding="utf-8")
        else:
            head = f"# keys admitted on the {link} link, one name a line (goalswarm keys generate)\n"
            allow.write_text(head + "".join(f"{n}\n" for n in members), encoding="utf-8")
        written.append(allow)
    return written


def make_curve_server(sock: zmq.Socket, mine: KeyPair) -> None:
    """Make ``sock`` (before bind) a CURVE server with our key pair, checked by the ZAP handler."""
    sock.curve_server = True
    sock.curve_publickey, sock.curve_secretkey = mine
    sock.zap_domain = ZAP_DOMAIN.encode()


def make_curve_client(sock: zmq.Socket, mine: KeyPair, server_key: bytes) -> None:
    """Make ``sock`` (before connect) a CURVE client with our key pair that pins ``server_key``."""
    sock.curve_serverkey = server_key
    sock.curve_publickey, sock.curve_secretkey = mine


class ZapHandler:
    """ZAP responder for one ZMQ context: CURVE clients whose public key is listed are admitted.

    ``refused`` / ``admitted`` count handshakes; each refusal is logged with the peer address.
    """

    def __init__(self, context: zmq.Context, allowed: dict[bytes, str]) -> None:
        self._allowed = {zmq.utils.z85.decode(k): name for k, name in allowed.items()}
        self.socket = context.socket(zmq.REP)
        self.socket.linger = 0
        try:
            self.socket.bind(ZAP_ENDPOINT)
        except zmq.ZMQError as err:
            self.socket.close()
            raise CurveError(f"cannot start the ZAP handler: {err}") from None
        self.refused = 0
        self.admitted = 0

    @classmethod
    def from_dir(cls, context: zmq.Context, keys_dir: Path, link: str) -> ZapHandler:
        """Admit the public keys of ``keys_dir`` that ``link`` allows (:func:`allowed_names`)."""
        allowed = set(allowed_names(keys_dir, link))
        return cls(context, {public: name for name, public, _ in list_keys(keys_dir) if name in allowed})

    def handle(self) -> int:
        """Answer every pending ZAP request (non-blocking); returns how many were answered."""
        n = 0
        while True:
            try:
                frames = self.socket.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return n
            n += 1
            self._answer(frames)

    def _answer(self, frames: list[bytes]) -> None:
        if len(frames) < 6:
            log.warning("malformed ZAP request (%d frames)", len(frames))
            self.refused += 1
            self.socket.send_multipart([b"1.0", b"", b"400", b"malformed request", b"", b""])
            return
        version, request_id, _domain, address, _identity, mechanism = frames[:6]
        credentials = frames[6:]
        name = None
        if mechanism == b"CURVE" and credentials:
            name = self._allowed.get(credentials[0])
        if name is None:
            self.refused += 1
            key = (
                zmq.utils.z85.encode(credentials[0]).decode()
                if mechanism == b"CURVE" and credentials
                else "-"
            )
            log.warning(
                "refused a %s connection from %s (key %s not authorised)",
                mechanism.decode(errors="replace"),
                address.decode(errors="replace"),
                key,
            )
            reply = [version, request_id, b"400", b"key not authorised", b"", b""]
        else:
            self.admitted += 1
            log.info("admitted %s from %s", name, address.decode(errors="replace"))
            reply = [version, request_id, b"200", b"OK", name.encode(), b""]
        self.socket.send_multipart(reply)

    def close(self) -> None:
        """Close the ZAP socket."""
        self.socket.close(0)


HANDSHAKE_EVENTS = (
    zmq.EVENT_HANDSHAKE_SUCCEEDED
    | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
    | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
    | zmq.EVENT_HANDSHAKE_FAILED_AUTH
)
"""Monitor events (libzmq >= 4.3) :class:`HandshakeMonitor` listens to."""


def explain_handshake_failure(event: int, value: int, *, server: bool, curve: bool) -> str | None:
    """Why a handshake failed, in one line, from a monitor ``event`` and its ``value``.

    ``server``: the event is of the side that binds; ``curve``: that side uses CURVE. None for an
    event that is not a handshake failure (e.g. ``EVENT_HANDSHAKE_SUCCEEDED``).
    """
    if event == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
        if server:
            return f"client key not authorised (ZAP status {value})"
        return f"the server refused our key (ZAP status {value}: not authorised there)"
    if event == zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL:
        if value == zmq.PROTOCOL_ERROR_ZMTP_MECHANISM_MISMATCH:
            other = {
                (True, True): "a plaintext client",
                (True, False): "a CURVE client; this server is plaintext",
                (False, True): "the server does not use CURVE",
                (False, False): "the server requires CURVE",
            }[(server, curve)]
            return f"security mechanism mismatch ({other})"
        if value == zmq.PROTOCOL_ERROR_ZMTP_CRYPTOGRAPHIC:
            if server:
                return "CURVE hello not decryptable (the client has the wrong server key)"
            return "CURVE cryptographic error (wrong server key?)"
        return f"ZMTP protocol error 0x{value:08x}"
    if event == zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL:
        if server:  # a peer that hung up first, e.g. a plaintext client that saw the mismatch first
            return "connection closed during the handshake (a plaintext client, or one that gave up)"
        if curve:
            return "the server dropped the CURVE handshake (wrong server key?)"
        return "the server dropped the handshake (does it require CURVE?)"
    return None


class HandshakeMonitor:
    """Handshake outcomes of one socket, read without blocking from its ZMQ monitor socket.

    ``succeeded`` counts completed handshakes, ``failed`` failed ones (ZAP refusals included);
    :meth:`poll` returns the one-line reasons of the failures since the last call. With
    ``watch_disconnects`` it also counts, in ``disconnected``, the connections that dropped after
    their handshake (a client learns so that its server died or restarted).
    """

    def __init__(
        self, sock: zmq.Socket, *, server: bool, curve: bool, watch_disconnects: bool = False
    ) -> None:
        self._watched = sock
        self.server = server
        self.curve = curve
        events = HANDSHAKE_EVENTS | (zmq.EVENT_DISCONNECTED if watch_disconnects else 0)
        self.socket = sock.get_monitor_socket(events)
        self.socket.linger = 0
        self.succeeded = 0
        self.failed = 0
        self.disconnected = 0

    def poll(self) -> list[tuple[int, str]]:
        """(event, reason) of every handshake failure since the last call (non-blocking)."""
        out: list[tuple[int, str]] = []
        while True:
            try:
                msg = zmq.utils.monitor.recv_monitor_message(self.socket, zmq.NOBLOCK)
            except zmq.Again:
                return out
            except zmq.ZMQError as err:  # the monitor socket is gone: nothing more to read
                log.debug("handshake monitor closed: %s", err)
                return out
            except (ValueError, IndexError, TypeError) as err:  # a torn monitor message
                log.debug("unreadable monitor event: %s", err)
                continue
            event, value = int(msg["event"]), int(msg["value"])
            if event == zmq.EVENT_HANDSHAKE_SUCCEEDED:
                self.succeeded += 1
                continue
            if event == zmq.EVENT_DISCONNECTED:
                self.disconnected += 1
                continue
            reason = explain_handshake_failure(event, value, server=self.server, curve=self.curve)
            if reason is not None:
                self.failed += 1
                out.append((event, reason))

    def close(self) -> None:
        """Stop monitoring and close the monitor socket (call before closing the watched socket)."""
        try:
            self._watched.disable_monitor()
        except zmq.ZMQError:
            pass
        self.socket.close(0)
