"""Scene data model: array normalisation, lookups, ceiling queries."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.scene.model import Instance, Room, Scene


def _scene() -> Scene:
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 1, 3]])
    inst = Instance(1, "chair", "red wooden chair", (200, 30, 30), "wooden", (0, 0, 0), (1, 0, 1), 1, 1, "a")
    rooms = [Room("a", "kitchen", (0, 0), (1, 1), 2.5), Room("b", "office", (1, 0), (3, 1), 2.8)]
    return Scene(verts, faces, np.array([0, 1]), np.zeros((2, 3)), [inst], rooms, (0.5, 0.5), 3, ["chair"])


def test_arrays_are_normalised_and_lookups_work() -> None:
    """Arrays get the contract dtypes; instance()/instances_of()/bounds()/ceiling_at() answer."""
    s = _scene()
    assert s.vertices.dtype == np.float32 and s.faces.dtype == np.int32
    assert s.face_instance.dtype == np.int32 and s.face_color.dtype == np.uint8
    assert s.instance(1).category == "chair"
    assert [i.id for i in s.instances_of("chair")] == [1]
    assert s.instances_of("sofa") == []
    lo, hi = s.bounds()
    assert lo.tolist() == [0, 0, 0] and hi.tolist() == [1, 1, 1]
    assert s.ceiling_at(2.0, 0.5) == 2.8
    assert s.ceiling_at(10.0, 10.0) == 2.5
    with pytest.raises(KeyError, match="no instance with id 7"):
        s.instance(7)


def test_inconsistent_arrays_rejected() -> None:
    """Per-face arrays of the wrong length or out-of-range indices are a one-line ValueError."""
    with pytest.raises(ValueError, match="disagree"):
        Scene(
            np.zeros((3, 3)),
            np.array([[0, 1, 2]]),
            np.array([0, 0]),
            np.zeros((1, 3)),
            [],
            [],
            (0, 0),
            None,
            [],
        )
    with pytest.raises(ValueError, match="out of range"):
        Scene(
            np.zeros((3, 3)), np.array([[0, 1, 5]]), np.array([0]), np.zeros((1, 3)), [], [], (0, 0), None, []
        )
