"""The dependency rules of docs/architecture.md, checked on the source with ``ast``: a forbidden
import anywhere in a file (module level or inside a function) fails the test that names the rule.

Known exceptions are listed here with their reason; an entry that is no longer needed fails too
(``test_allowlists_have_no_stale_entries``), so the lists only shrink.
"""

from __future__ import annotations

import ast
import sys
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("companion", "sitl", "gcs", "benchmarks", "tests")
STDLIB = set(sys.stdlib_module_names)

# companion/core: pure algorithms (no sockets, clocks, environment, printing)
CORE_THIRD_PARTY = {"numpy", "cv2", "skfmm"}
CORE_COMPANION = ("companion.core", "companion.config")

# what sitl may import from companion (module -> why)
SITL_FROM_COMPANION = {
    "companion.agent": "the public Agent API (Agent, Observation) the evaluation flies",
    "companion.mission": "the shared mission step and the Plant protocol",
    "companion.config": "config models: camera intrinsics and map geometry are one definition",
    "companion.core.types": "shared value types (Pose, VelocityCommand, wrap_angle)",
    "companion.core.grid": "the only world <-> cell conversion",
    "companion.perception.protocol": "detector wire protocol",
    "companion.link.codec": "swarm-bus wire format",
    "companion.link.camera_codec": "SITL camera-stream wire format",
    "companion.link.messages": "swarm-bus messages (geometry checksum of the simulated hub)",
    "companion.link.signing": "MAVLink signing rules, shared by both ends of the link",
    "companion.link.curve": "CURVE key files of the detector link, shared by both ends",
    "companion.core.semantic_map": "the evaluation's plots draw a fused SemanticMap",
    "companion.core.lru": "one bounded LRU for the caches a peer can grow (prompt scores, embeddings)",
    "companion.link.endpoints": "one ZMQ endpoint syntax check for every command's --bind/--camera",
    "companion.link.mavlink_signing": "camera-only signs and verifies MAVLink as the companion's link does",
    "companion.perception.client": "query_outcome: the eval's detector-latency model is the shipped client's rule",
    # listed departures (issue 18): shared by the CLIs and the evaluation, kept on purpose for now
    "companion.cli": "CliError: one error type for every goalswarm sub-command",
    "companion.link.bus": "InMemoryHub: the seeded in-memory swarm bus of the evaluation",
    "companion.missionlog": "goalswarm launch reads the companions' mission logs",
    "companion.mission_config": "goalswarm launch reads the mission file the companions use",
    "companion.core.render": "map rendering for the demo and the plots",
}

# gcs may use sitl only for a scene to show (gcs/cli.py --scene)
GCS_FROM_SITL = {
    "sitl.scene.generate": "generate_house / default_house: the scene the ground station draws",
    "sitl.scene.io": "load_scene: a scene file the ground station draws",
    "sitl.scene.spec": "the one reading of --scene (default | seed | file) every command shares",
}

# tests importing a test module (test_*.py) instead of a helper module: known, to be moved to helpers
TEST_TO_TEST = {
    ("tests/integration/test_detector_curve.py", "tests.integration.test_detector_server"),
    ("tests/integration/test_swarm_curve.py", "tests.integration.test_swarm"),
    ("tests/integration/test_eval_small.py", "test_eval_runner"),
    ("tests/unit/test_detector_link_curve.py", "tests.unit.test_perception_client"),
    ("tests/unit/test_curve_allow_lists.py", "tests.unit.test_perception_client"),
    ("tests/integration/blocking_backends.py", "test_eval_runner"),
}

# benchmarks <-> tests (file, imported module)
BENCH_TEST = {
    ("benchmarks/bench_mapping.py", "tests.unit.projection_scenes"): "analytic depth scenes",
    ("benchmarks/bench_gcs.py", "tests.conftest"): "free_port",
    ("tests/integration/swarm_peer.py", "benchmarks.bench_sync"): "SyntheticExplorer",
    ("tests/unit/test_codec.py", "benchmarks.bench_sync"): "SyntheticExplorer",
    ("tests/unit/test_fuzz_short.py", "benchmarks.fuzzing"): "tests of the fuzz engine itself",
    ("tests/unit/test_fuzz_short.py", "benchmarks.fuzzing.engine"): "tests of the fuzz engine itself",
    ("tests/unit/test_bounded_caches.py", "benchmarks.fuzzing.target_detector"): "LexicalMatcher (no model)",
    (
        "tests/unit/test_curve_allow_lists.py",
        "benchmarks.fuzzing.target_detector",
    ): "LexicalMatcher (no model)",
}


def _files(package: str) -> list[Path]:
    return sorted(p for p in (ROOT / package).rglob("*.py") if ".venv" not in p.parts)


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _module_of(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


@cache
def _is_module(name: str) -> bool:
    base = ROOT.joinpath(*name.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


@cache
def imports_of(path: Path) -> frozenset[str]:
    """Every module ``path`` imports (absolute names; ``from a import b`` gives ``a`` and, when b is a
    module of this repository, ``a.b``; relative imports are resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    here = _module_of(path).split(".")
    pkg = here if path.name == "__init__.py" else here[:-1]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            for a in node.names:
                if _is_module(f"{mod}.{a.name}"):
                    out.add(f"{mod}.{a.name}")
    out.discard("")
    return frozenset(out)


def _root(name: str) -> str:
    return name.split(".")[0]


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def test_core_imports_only_numpy_cv2_skfmm_and_config() -> None:
    """companion/core imports the standard library, numpy, OpenCV, scikit-fmm, companion.config and
    companion.core only."""
    bad = []
    for f in _files("companion/core"):
        for m in imports_of(f):
            if _root(m) in STDLIB or _root(m) in CORE_THIRD_PARTY:
                continue
            if any(_under(m, p) for p in CORE_COMPANION):
                continue
            bad.append(f"{_rel(f)}: {m}")
    assert not bad, "companion/core must stay pure:\n" + "\n".join(bad)


def test_companion_imports_neither_sitl_nor_gcs() -> None:
    """Nothing in companion/ knows the simulator or the ground station."""
    bad = [
        f"{_rel(f)}: {m}" for f in _files("companion") for m in imports_of(f) if _root(m) in ("sitl", "gcs")
    ]
    assert not bad, "\n".join(bad)


def test_sitl_imports_from_companion_only_the_listed_modules() -> None:
    """sitl/ imports from companion only the modules of SITL_FROM_COMPANION (docs/architecture.md)."""
    bad = []
    for f in _files("sitl"):
        for m in imports_of(f):
            if _root(m) != "companion" or m == "companion":
                continue
            if not any(_under(m, allowed) for allowed in SITL_FROM_COMPANION):
                bad.append(f"{_rel(f)}: {m}")
    assert not bad, "not in SITL_FROM_COMPANION:\n" + "\n".join(bad)


def test_gcs_uses_sitl_only_through_the_scene_api() -> None:
    """gcs/ imports from sitl only the scene API of GCS_FROM_SITL, and only in gcs/cli.py."""
    bad = []
    for f in _files("gcs"):
        for m in imports_of(f):
            if _root(m) != "sitl" or m in ("sitl", "sitl.scene"):
                continue
            if _rel(f) != "gcs/cli.py" or not any(_under(m, a) for a in GCS_FROM_SITL):
                bad.append(f"{_rel(f)}: {m}")
    assert not bad, "\n".join(bad)


def _is_test_module(name: str) -> bool:
    return name.split(".")[-1].startswith("test_")


def test_tests_import_helpers_not_test_modules() -> None:
    """A test imports shared code from helper modules (conftest, *_helpers, doubles...), never from
    another test_*.py, except the known sites of TEST_TO_TEST."""
    bad = []
    for f in _files("tests"):
        for m in imports_of(f):
            if (
                _is_test_module(m)
                and (_rel(f), m) not in TEST_TO_TEST
                and (
                    _root(m) == "tests"
                    or _is_module(f"tests.integration.{m}")
                    or _is_module(f"tests.unit.{m}")
                )
            ):
                bad.append(f"{_rel(f)}: {m}")
    assert not bad, "move the shared code into a helper module:\n" + "\n".join(bad)


def test_benchmarks_and_tests_do_not_import_each_other() -> None:
    """benchmarks/ does not import tests/ and tests/ does not import benchmarks/, except BENCH_TEST."""
    bad = []
    for src, other in (("benchmarks", "tests"), ("tests", "benchmarks")):
        for f in _files(src):
            for m in imports_of(f):
                if _root(m) == other and m != other and (_rel(f), m) not in BENCH_TEST:
                    bad.append(f"{_rel(f)}: {m}")
    assert not bad, "\n".join(bad)


def test_no_hidden_import_cycles_in_the_autopilot() -> None:
    """sitl/autopilot has no TYPE_CHECKING block and no function-local import (cycles stay visible)."""
    bad = []
    for f in _files("sitl/autopilot"):
        tree = ast.parse(f.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                bad.append(f"{_rel(f)}:{node.lineno}: TYPE_CHECKING")
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for inner in ast.walk(node):
                    if isinstance(inner, (ast.Import, ast.ImportFrom)):
                        bad.append(f"{_rel(f)}:{inner.lineno}: import inside {node.name}")
    assert not bad, "\n".join(bad)


def test_link_reads_time_only_from_its_injected_clock() -> None:
    """companion/link calls no time.* function (the clock and sleep come from the constructors;
    ``time.monotonic`` as a default argument is a reference, not a call)."""
    bad = []
    for f in _files("companion/link"):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            fn = node.func if isinstance(node, ast.Call) else None
            if isinstance(fn, ast.Attribute) and isinstance(fn.value, ast.Name) and fn.value.id == "time":
                bad.append(f"{_rel(f)}:{node.lineno}: time.{fn.attr}()")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("table", ["SITL_FROM_COMPANION", "GCS_FROM_SITL", "TEST_TO_TEST", "BENCH_TEST"])
def test_allowlists_have_no_stale_entries(table: str) -> None:
    """Every allowed exception is still used somewhere: a fixed violation must leave its list."""
    used: set[object] = set()
    for pkg in PACKAGES:
        for f in _files(pkg):
            for m in imports_of(f):
                used.add(m)
                used.add((_rel(f), m))
    entries = globals()[table]
    stale = [e for e in entries if e not in used]
    assert not stale, f"{table}: no longer needed: {stale}"


def test_rules_catch_a_forbidden_import() -> None:
    """The parser sees module-level, function-local and relative imports, and a forbidden one makes
    the rule fail: a probe module in companion/core importing sitl inside a function."""
    f = ROOT / "companion" / "core" / "_probe_for_import_rules.py"
    try:
        f.write_text(
            "import os\nfrom . import grid\n\n\ndef g():\n    import sitl.world.lockstep\n", encoding="utf-8"
        )
        got = imports_of(f)
        assert {"os", "companion.core", "companion.core.grid", "sitl.world.lockstep"} <= got
        with pytest.raises(AssertionError, match="_probe_for_import_rules.py: sitl.world.lockstep"):
            test_core_imports_only_numpy_cv2_skfmm_and_config()
        with pytest.raises(AssertionError, match="sitl.world.lockstep"):
            test_companion_imports_neither_sitl_nor_gcs()
    finally:
        f.unlink(missing_ok=True)
