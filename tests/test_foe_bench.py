"""`faithpilot bench foe` and its synthetic flow fields."""

import argparse
import csv
import sys
import types

import numpy as np
import pytest

from faithpilot.bench import foe as bench_foe
from faithpilot.bench.synthetic_flow import NOISE_FREE, SCENES, course_error_deg, foe_px, make_field
from faithpilot.camera import CameraModel

CAMERA = CameraModel()


def _args(*argv):
    parser = argparse.ArgumentParser()
    bench_foe.add_arguments(parser)
    return parser.parse_args(list(argv))


@pytest.mark.parametrize("scene", SCENES)
def test_noise_free_normal_flow_points_away_from_the_known_foe(scene):
    fld = make_field(np.random.default_rng(0), CAMERA, scene, 12.0, -5.0, 500, NOISE_FREE)
    f = fld.flow
    fx, fy = foe_px(CAMERA, 12.0, -5.0)
    assert (fld.foe_x_px, fld.foe_y_px) == pytest.approx((fx, fy))
    assert fx == pytest.approx(CAMERA.cx_px + CAMERA.fx_px * np.tan(np.radians(12.0)))
    # Normal flow of a translation: its component along (p − FOE) is positive for every vector.
    assert np.all(f["u"] * (f["x"] - fx) + f["v"] * (f["y"] - fy) > 0)
    assert np.all(np.hypot(f["u"], f["v"]) >= 0.99)


def test_full_flow_is_radial():
    fld = make_field(np.random.default_rng(1), CAMERA, "dense", -7.0, 3.0, 300, NOISE_FREE, full_flow=True)
    f = fld.flow.astype([(n, "f8") for n in fld.flow.dtype.names])
    cross = f["u"] * (f["y"] - fld.foe_y_px) - f["v"] * (f["x"] - fld.foe_x_px)
    assert np.max(np.abs(cross) / np.hypot(f["u"], f["v"])) < 1e-3  # px, float32 storage


def test_sparse_edges_leave_most_of_the_image_empty():
    fld = make_field(np.random.default_rng(2), CAMERA, "sparse-edge", 0.0, 0.0, 1000, NOISE_FREE)
    occupied = np.unique(np.floor(fld.flow["x"] / 12) * 100 + np.floor(fld.flow["y"] / 12)).size
    assert occupied < 0.5 * (240 / 12) * (180 / 12)


def test_course_error_of_a_known_angle():
    x10, _ = foe_px(CAMERA, 10.0, 0.0)
    assert course_error_deg(CAMERA, x10, CAMERA.cy_px, CAMERA.cx_px, CAMERA.cy_px) == pytest.approx(10.0)


def test_bench_prints_table_and_writes_csv(tmp_path, capsys):
    out = tmp_path / "foe.csv"
    assert bench_foe.run(_args("--trials", "2", "--vectors", "300", "--csv", str(out), "--seed", "3")) == 0
    text = capsys.readouterr().out
    for row in bench_foe.ROWS:
        assert row in text
    assert "4.84 ± 2.53" in text and "17.39" in text
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 2 * len(SCENES) * len(bench_foe.ROWS)
    assert all(float(r["error_deg"]) >= 0 for r in rows)


def test_bench_kalman_section(capsys):
    assert bench_foe.run(_args("--trials", "1", "--vectors", "200", "--scenes", "dense", "--kalman")) == 0
    assert "faith+kalman" in capsys.readouterr().out


def test_unknown_scene_is_refused(capsys):
    assert bench_foe.run(_args("--scenes", "moon")) == 2


def test_rendered_delegates_with_its_options(monkeypatch):
    seen = {}
    fake = types.ModuleType("faithpilot.bench.foe_rendered")
    fake.run_rendered = lambda args: seen.setdefault("args", args) and 0
    monkeypatch.setitem(sys.modules, "faithpilot.bench.foe_rendered", fake)
    import faithpilot.bench

    monkeypatch.setattr(faithpilot.bench, "foe_rendered", fake, raising=False)
    args = _args("--rendered", "--trajectories", "3", "--jobs", "2", "--plot", "p.png", "--scenes", "arena", "--seed", "9",
                 "--pixels", "both")
    assert bench_foe.run(args) == 0
    got = seen["args"]
    assert (got.trajectories, got.jobs, got.plot, got.scenes, got.seed, got.csv, got.pixels) == (
        3, 2, "p.png", ["arena"], 9, None, "both")


def test_rendered_flies_both_pixel_models_on_the_same_courses():
    from faithpilot.bench.foe_rendered import fly, plan_runs

    new, clean = plan_runs(["arena_one_pole"], 1, 0, "both")
    assert (new.clean, clean.clean) == (False, True)
    assert (new.course_deg, new.seed, new.sway) == (clean.course_deg, clean.seed, clean.sway)
    vectors = {run.clean: np.mean([r["vectors"] for r in fly(run) if r["method"] == "faith"]) for run in (new, clean)}
    # the ideal pixel's sharp, settled edges give the plane fit about twice the real sensor's vectors
    assert vectors[True] > 1.5 * vectors[False] > 0
