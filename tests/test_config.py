import subprocess
import sys

import numpy as np
import pytest

from faithpilot.camera import CameraModel
from faithpilot.config import ConfigError, FaithpilotConfig, load_config, parse_config

from conftest import REPO


def test_shipped_config_equals_defaults():
    assert load_config(REPO / "config.toml") == FaithpilotConfig()


def test_error_names_key_value_and_range():
    with pytest.raises(ConfigError) as info:
        parse_config({"pipeline": {"flow": {"min_points": 1}}})
    message = str(info.value)
    assert "pipeline.flow.min_points = 1" in message
    assert "greater than or equal to 3" in message


def test_unknown_key_is_named():
    with pytest.raises(ConfigError, match=r"pipeline\.foe\.iteratons: unknown key"):
        parse_config({"pipeline": {"foe": {"iteratons": 10}}})


def test_cross_field_rule_is_reported():
    with pytest.raises(ConfigError, match="hover_throttle_us = 1900"):
        parse_config({"control": {"altitude": {"hover_throttle_us": 1900}}})


def test_check_config_cli(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[pipeline.noise]\nrefractory_us = -5\n")
    result = subprocess.run([sys.executable, "-m", "faithpilot", "check-config", str(bad)], capture_output=True, text=True)
    assert result.returncode == 2
    assert "pipeline.noise.refractory_us = -5" in result.stderr
    good = subprocess.run([sys.executable, "-m", "faithpilot", "check-config", str(REPO / "config.toml")], capture_output=True, text=True)
    assert good.returncode == 0, good.stderr


def test_undistortion_table_matches_shipped_calibration(shared_data):
    lut = np.load(shared_data / "dvs240_undistortion.npz")
    camera = CameraModel()
    xs, ys = np.meshgrid(np.arange(240), np.arange(180), indexing="ij")
    xn, yn = camera.undistort_normalised(xs, ys)
    # The fitted radial model reproduces the authors' table to a tenth of a pixel everywhere, corners included.
    assert np.abs(xn - lut["map_x"]).max() * camera.fx_px < 0.1
    assert np.abs(yn - lut["map_y"]).max() * camera.fy_px < 0.1
    # And projecting the undistorted positions back lands on the raw pixels.
    px, py = camera.project(xn, yn)
    assert np.abs(px - xs).max() < 1e-6 and np.abs(py - ys).max() < 1e-6


def _field_paths(model_cls, prefix=()):
    from pydantic import BaseModel

    for name, field in model_cls.model_fields.items():
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            yield from _field_paths(annotation, prefix + (name,))
        else:
            yield prefix + (name,)


def test_every_tunable_is_in_the_shipped_config():
    import tomllib

    data = tomllib.loads((REPO / "config.toml").read_text())
    missing = []
    for path in _field_paths(FaithpilotConfig):
        node = data
        for part in path:
            if not isinstance(node, dict) or part not in node:
                # a None default cannot be written in TOML: it must appear as a commented line instead
                missing.append(".".join(path))
                break
            node = node[part]
    commented = (REPO / "config.toml").read_text()
    missing = [m for m in missing if f"# {m.rsplit('.', 1)[-1]} =" not in commented]
    assert not missing, f"config.toml lacks: {missing}"
