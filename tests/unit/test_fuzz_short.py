"""Short deterministic fuzz run of every target, and proof that the harness catches and saves crashes.

The long job (``benchmarks/fuzz.py``, 10^6 inputs per target) and ``benchmarks/bench_fuzz.py`` use
the same targets and engine (``benchmarks/fuzzing``).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import sitl.autopilot.messages
from benchmarks.fuzzing import TARGETS, Target, make, replay, run_target, target_rng
from benchmarks.fuzzing.engine import Hang, generate

SEED = 11
N_INPUTS = {"sitl_mavlink": 300, "companion_mavlink": 600, "swarm_codec": 500, "detector_protocol": 800}
# what shows that the inputs got past the parsers into the handlers
REACHED = {
    "sitl_mavlink": ("delivered", "armed_inputs", "airborne_inputs"),
    "companion_mavlink": ("messages",),
    "swarm_codec": ("received", "map_messages"),
    "detector_protocol": ("server_answered", "server_detections", "client_used"),
}


@pytest.fixture(scope="module")
def targets() -> Iterator[dict[str, Target]]:
    made = {name: make(name) for name in TARGETS}
    yield made
    for t in made.values():
        t.close()


@pytest.mark.parametrize("name", list(TARGETS))
def test_short_run_of_every_target_has_no_crash(
    name: str, targets: dict[str, Target], tmp_path: Path
) -> None:
    """The first inputs of a fixed seed run through each real target without a crash, and reach its handlers."""
    target = targets[name]
    target.stats.clear()
    r = run_target(target, N_INPUTS[name], target_rng(SEED, name), SEED, tmp_path)
    assert r.inputs == N_INPUTS[name]
    assert r.crashes == 0, f"{r.crash_kinds}; inputs and tracebacks: {r.crash_files}"
    for stat in REACHED[name]:
        assert r.stats.get(stat, 0) > 0, f"{name}: no input reached '{stat}' ({r.stats})"


@pytest.mark.parametrize("name", list(TARGETS))
def test_same_seed_gives_the_same_inputs(name: str, targets: dict[str, Target]) -> None:
    """Seeds and mutations come only from the injected generator: same seed, same inputs; another seed, others."""

    def inputs(seed: int) -> list[bytes]:
        rng = target_rng(seed, name)
        corpus = targets[name].seeds(rng)
        return [generate(targets[name], corpus, rng) for _ in range(200)]

    first = inputs(3)
    assert inputs(3) == first
    assert inputs(4) != first
    assert len(set(first)) > 100  # mutations, not the same few inputs


def test_a_handler_bug_is_reported_as_a_crash_and_its_input_replays(
    targets: dict[str, Target], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A planted bug in the SITL's PING handler is found, saved with its traceback, and replays until removed."""

    def broken_ping(ap: object, msg: object) -> None:
        raise RuntimeError("planted bug")

    monkeypatch.setattr(sitl.autopilot.messages, "_ping", broken_ping)
    target = targets["sitl_mavlink"]
    r = run_target(target, 150, target_rng(SEED, target.name), SEED, tmp_path)
    assert r.crashes > 0 and list(r.crash_kinds) == [
        "RuntimeError@test_fuzz_short:" + str(_line(broken_ping))
    ]
    saved = Path(r.crash_files[0])
    assert saved.parent == tmp_path / "sitl_mavlink"
    text = saved.with_suffix(".txt").read_text()
    assert "planted bug" in text and f"seed: {SEED}" in text
    err = replay(target, saved.read_bytes())
    assert isinstance(err, RuntimeError) and str(err) == "planted bug"
    monkeypatch.undo()
    assert replay(target, saved.read_bytes()) is None


def test_a_backend_exception_behind_an_error_reply_is_a_crash(
    targets: dict[str, Target], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A planted exception in the SITL detector backend, which the server answers with a "backend
    failure" error reply and survives, is still a crash of the detector target, with the backend's
    own exception type and frame; without it the same inputs replay clean."""
    import sitl.detector.backend

    real = sitl.detector.backend.SitlDetectorBackend.detect_request

    def broken(self: object, req: object) -> object:
        if getattr(req, "prompt", "") == "sofa":
            raise KeyError("planted backend bug")
        return real(self, req)  # type: ignore[arg-type]

    monkeypatch.setattr(sitl.detector.backend.SitlDetectorBackend, "detect_request", broken)
    target = targets["detector_protocol"]
    r = run_target(target, 200, target_rng(SEED, target.name), SEED, tmp_path)
    assert r.crashes > 0 and list(r.crash_kinds) == ["KeyError@test_fuzz_short:" + str(_line(broken) + 1)]
    saved = Path(r.crash_files[0])
    assert isinstance(replay(target, saved.read_bytes()), KeyError)
    monkeypatch.undo()
    assert replay(target, saved.read_bytes()) is None


def _line(fn: object) -> int:
    return fn.__code__.co_firstlineno + 1  # type: ignore[attr-defined]


def test_invariant_violations_and_hangs_are_crashes(tmp_path: Path) -> None:
    """A target that breaks an invariant, raises an unexpected error or hangs gets each input counted and saved."""

    def run(data: bytes) -> None:
        if data[:1] == b"h":
            time.sleep(5.0)  # interrupted by the hang limit
        if data[:1] == b"z":
            raise ZeroDivisionError("unexpected")

    seeds = [b"h", b"z", b"ok"]
    toy = Target("toy", run, lambda rng: seeds, mutate=lambda d, rng: d, max_len=8)
    rng = np.random.default_rng(0)
    r = run_target(toy, 40, rng, 0, tmp_path, hang_s=0.05)
    kinds = {k.split("@")[0] for k in r.crash_kinds}
    assert kinds == {"Hang", "ZeroDivisionError"}
    assert r.distinct_crashes == 2 and 0 < r.crashes < 40
    assert all(Path(f).exists() and Path(f).with_suffix(".txt").exists() for f in r.crash_files)
    assert isinstance(replay(toy, b"h", hang_s=0.05), Hang)
