"""Detector round trip: one 360x640 frame over loopback to ``goalswarm detector --backend sitl``.

``detector_rtt_ms_p50`` / ``_p99``: client call (JPEG encode, send with the instance-id and depth
arrays, server decode + SITL backend + RLE reply, client decode) with the server in its own
process; ``detector_server_ms_p50``: the server's share; ``detector_sitl_inprocess_ms_p50``: the
backend called directly, as the lockstep evaluation does. Target: rtt p50 <= 15 ms.
"""

from __future__ import annotations

import json
import os
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.perception.client import DetectorClient  # noqa: E402
from sitl.config import DetectorNoiseConfig  # noqa: E402

THREADS_USED = {"detector_rtt_ms_p50": 2}  # client process + server process, one thread each

INSTANCES = [
    {"id": 1, "category": "sofa", "description": "grey fabric sofa"},
    {"id": 2, "category": "chair", "description": "red wooden chair"},
    {"id": 3, "category": "chair", "description": "blue plastic chair"},
    {"id": 4, "category": "table", "description": "oak dining table"},
    {"id": 5, "category": "tv", "description": "black flat screen tv"},
    {"id": 6, "category": "plant", "description": "green potted plant"},
]


def _frame(h: int = 360, w: int = 640) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth synthetic rgb, an instance image with 6 objects and a depth ramp."""
    yy, xx = np.mgrid[0:h, 0:w]
    rgb = np.stack([(xx * 255 // w), (yy * 255 // h), ((xx + yy) % 256)], axis=-1).astype(np.uint8)
    ids = np.zeros((h, w), dtype=np.int32)
    for k in range(1, 7):
        ids[80 + 10 * k : 260, (k - 1) * 100 + 10 : (k - 1) * 100 + 90] = k
    depth = (1.0 + 3.0 * xx / w).astype(np.float32)
    return rgb, ids, depth


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start_server(labels: Path, port: int) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")
    argv = [sys.executable, "-m", "companion.cli", "detector", "--backend", "sitl"]
    argv += ["--instances", str(labels), "--bind", f"tcp://127.0.0.1:{port}"]
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    lines: queue.Queue[str] = queue.Queue()
    out = proc.stdout
    if out is None:
        raise RuntimeError("no stdout pipe")
    threading.Thread(target=lambda: [lines.put(x) for x in out], daemon=True).start()
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            if "serving" in lines.get(timeout=0.5):
                return proc
        except queue.Empty:
            if proc.poll() is not None:
                break
    proc.kill()
    raise RuntimeError("detector server did not start")


def _inprocess_ms(n: int) -> float:
    from sitl.detector.backend import SitlDetectorBackend
    from sitl.detector.cli import LabelledInstance, LabelledScene
    from sitl.detector.textmatch import TextMatcher

    scene = LabelledScene([LabelledInstance(**i) for i in INSTANCES], [])
    backend = SitlDetectorBackend(scene, DetectorNoiseConfig(), np.random.default_rng(0), TextMatcher())
    _, ids, depth = _frame()
    backend.detect("chair", ids, depth)
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        backend.detect("chair", ids, depth)
        times.append((time.perf_counter() - t0) * 1000.0)
    return float(np.median(times))


def run(quick: bool) -> dict[str, float]:
    """Measure the loopback round trip; returns the metrics named in the module docstring."""
    n = 30 if quick else 300
    rgb, ids, depth = _frame()
    with tempfile.TemporaryDirectory() as tmp:
        labels = Path(tmp) / "labels.json"
        labels.write_text(json.dumps(INSTANCES))
        port = _free_port()
        proc = _start_server(labels, port)
        try:
            client = DetectorClient(f"tcp://127.0.0.1:{port}", timeout_ms=5000, retries=0)
            meta = {"instance_id": ids, "depth_m": depth}
            for i in range(5):  # warm up: first prompt embedding, connection
                client.detect("chair", i, rgb, meta)
            rtt, server = [], []
            for i in range(n):
                t0 = time.perf_counter()
                dets = client.detect("chair", 100 + i, rgb, meta)
                rtt.append((time.perf_counter() - t0) * 1000.0)
                if dets is None:
                    raise RuntimeError(f"no reply: {client.last_error}")
                server.append(client.stats.last_server_ms)
            client.close()
        finally:
            proc.terminate()
            proc.wait(timeout=10)
    return {
        "detector_rtt_ms_p50": float(np.percentile(rtt, 50)),
        "detector_rtt_ms_p99": float(np.percentile(rtt, 99)),
        "detector_server_ms_p50": float(np.percentile(server, 50)),
        "detector_sitl_inprocess_ms_p50": _inprocess_ms(10 if quick else 100),
    }


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
