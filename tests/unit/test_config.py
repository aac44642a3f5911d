"""Configuration: paper defaults, YAML files in configs/ load, and bad input is one clear line."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import CompanionConfig, ConfigError, load_config
from sitl.config import SitlConfig

ROOT = Path(__file__).resolve().parents[2]


def test_paper_defaults() -> None:
    cfg = CompanionConfig()
    assert cfg.map.width_cells == 480
    assert cfg.map.n_channels == 18
    assert cfg.value_map.mu0 == 0.5 and cfg.value_map.var0 == 0.5 and cfg.value_map.c_min == 0.25
    assert cfg.frontier.ucb_beta == 1.7
    assert cfg.navigation.d_safe_m == 1.0
    assert cfg.timing.sync_every_ticks == 25
    assert cfg.perception.query_every_ticks == 3 and cfg.perception.tau_gate == 0.3
    assert abs(cfg.camera.vfov_deg - 24.4) < 0.1


@pytest.mark.parametrize(("name", "model"), [("companion.yaml", CompanionConfig), ("sitl.yaml", SitlConfig)])
def test_shipped_yaml_equals_defaults(name: str, model: type) -> None:
    assert load_config(ROOT / "configs" / name, model) == model()


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("map:\n  cell_mm: 0.05\n", "map.cell_mm: unknown key"),
        ("map:\n  cell_m: fast\n", "map.cell_m: Input should be a valid number"),
        ("map:\n  cell_m: -1\n", "map.cell_m: Input should be greater than 0"),
        ("navigation: [1, 2\n", "line"),
        ("- a\n- b\n", "<root>: expected a mapping"),
    ],
)
def test_bad_config_is_one_line(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(f, CompanionConfig)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(str(f))
    assert needle in msg


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml", CompanionConfig)
