"""Scene files: exact GLB round trip, external labelled meshes, one-line errors for bad files, CLI."""

from __future__ import annotations

import json
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh

from companion.cli import main
from sitl.scene.generate import generate_house
from sitl.scene.io import SceneError, load_scene, save_scene
from tests.conftest import child_env, goalswarm_argv


@pytest.fixture(scope="module")
def house():
    return generate_house(5)


def test_glb_round_trip_is_exact(house, tmp_path: Path) -> None:
    """save -> load gives identical mesh arrays and annotations; the file is a glTF other tools read."""
    p = tmp_path / "h.glb"
    save_scene(house, p)
    back = load_scene(p)
    for k in ("vertices", "faces", "face_instance", "face_color"):
        assert np.array_equal(getattr(house, k), getattr(back, k)), k
    assert back.instances == house.instances and back.rooms == house.rooms
    assert back.start_xy == house.start_xy and back.seed == 5 and back.categories == house.categories
    tm = trimesh.load(str(p), force="scene", process=False)
    assert sum(len(g.faces) for g in tm.geometry.values()) == house.n_triangles
    # y-up in the file: the ceiling height is the file's y extent
    assert tm.bounds[1][1] == pytest.approx(float(house.bounds()[1][2]), abs=1e-5)


def _one_line(err: pytest.ExceptionInfo) -> str:
    msg = str(err.value)
    assert "\n" not in msg and msg
    return msg


def test_bad_files_each_get_a_one_line_error(house, tmp_path: Path) -> None:
    """Missing, empty, wrong-suffix, truncated, garbage, corrupt-JSON and bad-annotation files raise
    SceneError with one line naming the file and the problem."""
    good = tmp_path / "good.glb"
    save_scene(house, good)
    data = good.read_bytes()
    cases: dict[str, tuple[bytes | None, str]] = {
        "missing.glb": (None, "no such file"),
        "empty.glb": (b"", "empty file"),
        "scene.ply": (b"ply\n", "unsupported scene format"),
        "trunc.glb": (data[: len(data) // 2], "truncated"),
        "garbage.glb": (b"hello world, not a glb at all", "not a GLB"),
    }
    js_len = struct.unpack_from("<I", data, 12)[0]
    bad_json = data[:20] + b"{" * js_len + data[20 + js_len :]
    cases["badjson.glb"] = (bad_json, "corrupt GLB JSON")
    doc = json.loads(data[20 : 20 + js_len])
    doc["asset"]["extras"]["goalswarm"]["instances"][0]["tri_start"] = 10**9
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    rest = data[20 + js_len :]
    blob = (
        struct.pack("<4sII", b"glTF", 2, 20 + len(js) + len(rest))
        + struct.pack("<II", len(js), 0x4E4F534A)
        + js
        + rest
    )
    cases["badann.glb"] = (blob, "triangle range outside the mesh")
    for name, (content, expect) in cases.items():
        p = tmp_path / name
        if content is not None:
            p.write_bytes(content)
        with pytest.raises(SceneError) as err:
            load_scene(p)
        msg = _one_line(err)
        assert expect in msg and name in msg, msg


def _external(tmp_path: Path, names: list[str], suffix: str = ".glb") -> Path:
    s = trimesh.Scene()
    for k, n in enumerate(names):
        m = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
        m.apply_translation((k * 1.0, 0.25, 0.0))
        m.visual.face_colors = [200, 30, 30, 255]
        s.add_geometry(m, node_name=n, geom_name=n + "_mesh")
    p = tmp_path / ("ext" + suffix)
    s.export(str(p))
    return p


def test_external_mesh_labelled_by_names_and_category_map(tmp_path: Path) -> None:
    """Nodes named after a category become instances (floor moved to z = 0); a category map labels
    other names; a file where nothing matches is 'unlabelled'."""
    p = _external(tmp_path, ["walls", "red_chair_1", "Sofa_big"])
    s = load_scene(p)
    assert sorted(i.category for i in s.instances) == ["chair", "sofa"]
    assert s.bounds()[0][2] == pytest.approx(0.0, abs=1e-6)
    assert s.seed is None and s.face_instance.max() == 2
    p2 = _external(tmp_path, ["walls", "seat_01"])
    s2 = load_scene(p2, {"seat": "chair"})
    assert [i.category for i in s2.instances] == ["chair"]
    with pytest.raises(SceneError) as err:
        load_scene(p2)
    assert "unlabelled" in _one_line(err)


def test_external_obj(tmp_path: Path) -> None:
    """An OBJ with a labelled object loads through trimesh."""
    m = trimesh.creation.box(extents=(1, 1, 1))
    p = tmp_path / "toilet.obj"
    p.write_text("o toilet_1\n" + trimesh.exchange.obj.export_obj(m, include_normals=False))
    s = load_scene(p)
    assert [i.category for i in s.instances] == ["toilet"]


def test_cli_generate_and_info(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`goalswarm scene generate` (a real subprocess) writes a GLB identical to the house generated
    here, `scene info --json` summarises it; a bad file exits 2 with one line on stderr."""
    out = tmp_path / "h.glb"
    r = subprocess.run(
        goalswarm_argv("scene", "generate", "--seed", "3", "--out", str(out)),
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert out.is_file() and "instances" in r.stdout
    assert main(["scene", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    ref = generate_house(3)
    assert info["triangles"] == ref.n_triangles and info["instances"] == len(ref.instances)
    assert info["per_category"] == dict(sorted(ref.category_counts().items()))
    assert len(info["rooms"]) == len(ref.rooms) and len(info["bounds_m"]) == 2
    # the house generated in another process is byte-identical to this one
    other = load_scene(out)
    for k in ("vertices", "faces", "face_instance", "face_color"):
        assert getattr(other, k).tobytes() == getattr(ref, k).tobytes(), k
    assert other.instances == ref.instances and other.rooms == ref.rooms
    assert main(["scene", "info", str(out)]) == 0
    assert "triangles" in capsys.readouterr().out
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"nope")
    assert main(["scene", "info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "not a GLB" in err
