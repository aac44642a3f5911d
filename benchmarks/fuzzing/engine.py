"""Deterministic mutation engine: seeded inputs into a target, crashes saved with their traceback.

A :class:`Target` is one attack surface: ``run(data)`` feeds bytes to the real code path and
returns when the input was handled or rejected the documented way; it raises (an exception of
the product code, or :class:`InvariantError` from the target's own checks) on a crash. The engine
draws every input from one injected ``numpy.random.Generator``: the same seed gives the same
inputs in the same order, whatever the targets do (no feedback), so a run, its crash list and
the short test are reproducible. An input is a seed (valid traffic from ``Target.seeds``) or a
seed after 1..``max_stack`` stacked mutations: the target's structure-aware ones (which keep
checksums and lengths valid so the mutation reaches the handler) and generic byte mutations
(bit flips, interesting bytes, insertions, deletions, duplicated chunks, splices with another
seed, truncation). An input running longer than ``hang_s`` seconds of wall time is a crash
(``Hang``). Crashing inputs go to ``out_dir/<target>/<kind>-<sha1>.bin`` with a ``.txt`` next to
it holding the target name, the seed, the input index and the traceback; :func:`replay` runs one
again.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import signal
import sys
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

import numpy as np

__all__ = [
    "Hang",
    "InvariantError",
    "Mutator",
    "Report",
    "Target",
    "byte_mutate",
    "generate",
    "replay",
    "run_target",
]

Mutator = Callable[[bytes, np.random.Generator], bytes]

HANG_S = 5.0
"""Wall-clock seconds one input may take before it counts as a hang."""
MAX_STACK = 4
"""Most mutations stacked on one seed."""
SEED_PROB = 0.03
"""Probability that an input is an unmutated seed."""
STRUCTURED_PROB = 0.65
"""Probability that one mutation is the target's structure-aware one (else a generic byte mutation)."""
MAX_SAVED_PER_CRASH = 3
"""Inputs saved per distinct crash (exception type and innermost product frame)."""

_INTERESTING_BYTES = np.array([0x00, 0x01, 0x7F, 0x80, 0xFF, 0xFE, 0xFD, 0x40, 0x20, 0x10], dtype=np.uint8)


class InvariantError(AssertionError):
    """A target's check failed: the input left the code under test in a state it must never reach."""


class Hang(BaseException):  # noqa: N818 - BaseException so product code's ``except Exception`` cannot swallow it
    """One input ran longer than the hang limit."""


@dataclasses.dataclass
class Target:
    """One fuzzed surface.

    ``run`` is the target function (bytes -> None, raises on a crash); ``seeds`` builds the valid
    inputs mutations start from; ``mutate`` is the structure-aware mutator (None: generic only);
    ``max_len`` caps the input length (bytes); ``stats`` counts outcomes the target wants to report
    (e.g. messages that reached the handler), for the run report; ``close`` releases resources.
    """

    name: str
    run: Callable[[bytes], None]
    seeds: Callable[[np.random.Generator], list[bytes]]
    mutate: Mutator | None = None
    max_len: int = 4096
    stats: Counter[str] = dataclasses.field(default_factory=Counter)
    close: Callable[[], None] = lambda: None


@dataclasses.dataclass
class Report:
    """Outcome of fuzzing one target: inputs run, crashes (all / distinct), wall seconds, target stats."""

    target: str
    seed: int
    inputs: int = 0
    crashes: int = 0
    distinct_crashes: int = 0
    seconds: float = 0.0
    crash_files: list[str] = dataclasses.field(default_factory=list)
    crash_kinds: dict[str, int] = dataclasses.field(default_factory=dict)
    stats: dict[str, int] = dataclasses.field(default_factory=dict)

    @property
    def inputs_per_s(self) -> float:
        """Throughput, inputs per wall-clock second."""
        return self.inputs / self.seconds if self.seconds > 0 else 0.0

    def as_dict(self) -> dict[str, object]:
        """JSON-able form (with ``inputs_per_s``)."""
        d = dataclasses.asdict(self)
        d["inputs_per_s"] = round(self.inputs_per_s, 1)
        return d


# ------------------------------------------------------------------------------ byte mutations
def _flip_bit(d: bytearray, rng: np.random.Generator) -> None:
    i = int(rng.integers(len(d)))
    d[i] ^= 1 << int(rng.integers(8))


def _set_byte(d: bytearray, rng: np.random.Generator) -> None:
    i = int(rng.integers(len(d)))
    d[i] = int(rng.choice(_INTERESTING_BYTES)) if rng.random() < 0.5 else int(rng.integers(256))


def _insert(d: bytearray, rng: np.random.Generator) -> None:
    i = int(rng.integers(len(d) + 1))
    d[i:i] = rng.integers(0, 256, int(rng.integers(1, 9)), dtype=np.uint8).tobytes()


def _delete(d: bytearray, rng: np.random.Generator) -> None:
    i = int(rng.integers(len(d)))
    del d[i : i + int(rng.integers(1, 9))]


def _duplicate(d: bytearray, rng: np.random.Generator) -> None:
    i = int(rng.integers(len(d)))
    j = min(len(d), i + int(rng.integers(1, 65)))
    k = int(rng.integers(len(d) + 1))
    d[k:k] = d[i:j]


def _truncate(d: bytearray, rng: np.random.Generator) -> None:
    del d[int(rng.integers(len(d))) :]


def _word(d: bytearray, rng: np.random.Generator) -> None:
    """Overwrite 2, 4 or 8 bytes with an extreme little-endian integer or float."""
    width = int(rng.choice([2, 4, 8]))
    if len(d) < width:
        return
    i = int(rng.integers(len(d) - width + 1))
    choices: list[bytes] = [
        b"\xff" * width,
        b"\x00" * width,
        b"\x7f" + b"\xff" * (width - 1),
        (b"\xff" * (width - 1) + b"\x7f"),
        (b"\x00" * (width - 1) + b"\x80"),
    ]
    if width == 4:
        choices += [np.float32(v).tobytes() for v in (np.nan, np.inf, -np.inf, 3.4e38, -1.0)]
    if width == 8:
        choices += [np.float64(v).tobytes() for v in (np.nan, np.inf, 1e300)]
    d[i : i + width] = choices[int(rng.integers(len(choices)))]


_BYTE_OPS = (_flip_bit, _set_byte, _insert, _delete, _duplicate, _truncate, _word)


def byte_mutate(data: bytes, rng: np.random.Generator) -> bytes:
    """One generic byte mutation of ``data`` (an empty input gets random bytes)."""
    d = bytearray(data)
    if not d:
        return rng.integers(0, 256, int(rng.integers(1, 33)), dtype=np.uint8).tobytes()
    _BYTE_OPS[int(rng.integers(len(_BYTE_OPS)))](d, rng)
    return bytes(d)


def generate(target: Target, corpus: list[bytes], rng: np.random.Generator) -> bytes:
    """The next input: a seed, or a seed with stacked structure-aware / byte mutations or a splice."""
    base = corpus[int(rng.integers(len(corpus)))]
    if rng.random() < SEED_PROB:
        return base
    data = base
    for _ in range(int(rng.integers(1, MAX_STACK + 1))):
        r = rng.random()
        if target.mutate is not None and r < STRUCTURED_PROB:
            data = target.mutate(data, rng)
        elif r < STRUCTURED_PROB + 0.05:
            other = corpus[int(rng.integers(len(corpus)))]
            cut_a = int(rng.integers(len(data) + 1))
            cut_b = int(rng.integers(len(other) + 1))
            data = data[:cut_a] + other[cut_b:]
        else:
            data = byte_mutate(data, rng)
    return data[: target.max_len]


# ------------------------------------------------------------------------------ running
@contextmanager
def _hang_limit(seconds: float) -> Iterator[None]:
    """Raise :class:`Hang` in this thread after ``seconds`` (only where signals work: the main thread)."""
    if seconds <= 0 or threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_alarm(signum: int, frame: FrameType | None) -> None:
        raise Hang(f"input ran longer than {seconds:.1f} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


@contextmanager
def _quiet() -> Iterator[None]:
    """Silence logging and file descriptor 2 (every rejected input logs a warning somewhere, and
    libjpeg / libpng print their complaints about corrupt images there); restore both afterwards."""
    previous = logging.root.manager.disable
    logging.disable(logging.CRITICAL)
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
        logging.disable(previous)


def _crash_kind(err: BaseException) -> str:
    """Exception type plus the innermost frame: one name per distinct bug."""
    tb = traceback.extract_tb(err.__traceback__)
    where = f"{Path(tb[-1].filename).stem}:{tb[-1].lineno}" if tb else "?"
    return f"{type(err).__name__}@{where}"


def _save(out_dir: Path, target: str, seed: int, index: int, data: bytes, err: BaseException) -> Path:
    folder = out_dir / target
    folder.mkdir(parents=True, exist_ok=True)
    kind = _crash_kind(err)
    slug = "".join(c if c.isalnum() or c in "-_" else "_" for c in kind)
    path = folder / f"{slug}-{hashlib.sha1(data).hexdigest()[:16]}.bin"
    path.write_bytes(data)
    tb = "".join(traceback.format_exception(type(err), err, err.__traceback__))
    path.with_suffix(".txt").write_text(
        f"target: {target}\nseed: {seed}\ninput: {index}\nkind: {kind}\nbytes: {len(data)}\n\n{tb}"
    )
    return path


def run_target(
    target: Target,
    n_inputs: int,
    rng: np.random.Generator,
    seed: int = 0,
    out_dir: Path | None = None,
    hang_s: float = HANG_S,
    time_budget_s: float | None = None,
    progress: Callable[[Report], None] | None = None,
    progress_every: int = 50_000,
) -> Report:
    """Fuzz ``target`` with ``n_inputs`` inputs drawn from ``rng`` (or until ``time_budget_s``).

    Crashing inputs are saved under ``out_dir`` (when given, at most ``MAX_SAVED_PER_CRASH`` per
    distinct crash). ``seed`` is only recorded in the report and the crash files.
    """
    report = Report(target=target.name, seed=seed)
    kinds: Counter[str] = Counter()
    corpus = target.seeds(rng)
    if not corpus:
        raise ValueError(f"target {target.name} has no seeds")
    t0 = time.perf_counter()
    with _quiet():
        for i in range(n_inputs):
            if time_budget_s is not None and time.perf_counter() - t0 >= time_budget_s:
                break
            data = generate(target, corpus, rng)
            try:
                with _hang_limit(hang_s):
                    target.run(data)
            except (Exception, SystemExit, Hang) as err:
                report.crashes += 1
                kind = _crash_kind(err)
                kinds[kind] += 1
                if out_dir is not None and kinds[kind] <= MAX_SAVED_PER_CRASH:
                    report.crash_files.append(str(_save(out_dir, target.name, seed, i, data, err)))
            report.inputs += 1
            if progress is not None and report.inputs % progress_every == 0:
                report.seconds = time.perf_counter() - t0
                progress(report)
    report.seconds = time.perf_counter() - t0
    report.distinct_crashes = len(kinds)
    report.crash_kinds = dict(kinds)
    report.stats = dict(target.stats)
    return report


def replay(target: Target, data: bytes, hang_s: float = HANG_S) -> BaseException | None:
    """Run one input again; the exception it raises (None when it passes now)."""
    try:
        with _hang_limit(hang_s):
            target.run(data)
    except (Exception, SystemExit, Hang) as err:
        return err
    return None
