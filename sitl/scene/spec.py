"""A scene named on the command line or in a mission file: ``default``, a house seed, or a file.

One reading for every command (``sitl``, ``detector``, ``gcs``, ``launch``) and the mission file:
``default`` is the built-in house (:func:`sitl.scene.generate.default_house`), a non-negative
integer a procedural house of that seed, anything else a ``.glb`` / ``.obj`` scene file. Errors are
:class:`~sitl.scene.io.SceneError` with one line that names the value.
"""

from __future__ import annotations

from pathlib import Path

from sitl.config import SceneConfig
from sitl.scene.io import SceneError
from sitl.scene.model import Scene

__all__ = ["DEFAULT_SCENE", "check_seed", "load_scene_spec", "scene_seed"]

DEFAULT_SCENE = "default"


def check_seed(seed: int) -> int:
    """``seed`` if it is a valid house seed (>= 0), else SceneError."""
    if seed < 0:
        raise SceneError(f"house seed must be >= 0, got {seed}")
    return seed


def scene_seed(spec: str) -> int | None:
    """The house seed ``spec`` names (``default`` = the built-in house's), or None for a file."""
    from sitl.scene.generate import DEFAULT_HOUSE_SEED

    text = spec.strip()
    if text == DEFAULT_SCENE:
        return DEFAULT_HOUSE_SEED
    try:
        seed = int(text)
    except ValueError:
        return None
    return check_seed(seed)


def load_scene_spec(spec: str, cfg: SceneConfig | None = None) -> Scene:
    """The scene ``spec`` names (``default``, a seed or a file; module docstring); SceneError if none."""
    if not spec.strip():
        raise SceneError("the scene must be 'default', a house seed or a scene file, got ''")
    seed = scene_seed(spec)
    if seed is not None:
        from sitl.scene.generate import generate_house
        from sitl.scene.layout import LayoutError

        try:
            return generate_house(seed, cfg)
        except LayoutError as err:
            raise SceneError(f"house seed {seed}: {err}") from None
    path = Path(spec)
    if not path.is_file():
        raise SceneError(f"scene {spec!r} is not 'default', a house seed or an existing scene file")
    from sitl.scene.io import load_scene

    return load_scene(path)
