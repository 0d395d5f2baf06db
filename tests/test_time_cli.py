"""`tendonplan time`: a plan's JSON into a checked trajectory folder; bad plans refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tendonplan.cli import main
from tendonplan.outputs import read_manifest
from tendonplan.plan.check_file import check_file
from tendonplan.report.trajectory import read_trajectory

START = ["11.5", "17.2", "17.2", "-34.4", "0", "0", "0"]
GOAL = ["11.5", "17.2", "17.2", "34.4", "0", "0", "0"]


@pytest.fixture(scope="module")
def plan_json(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["plan", "--json", "--deg", "--start", *START, "--goal", *GOAL]) == 0
    path = tmp_path_factory.mktemp("plan") / "plan.json"
    path.write_text(out.getvalue())
    return path


def test_plan_to_checked_trajectory(plan_json: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    out_dir = tmp_path / "traj"
    assert main(["time", str(plan_json), "-o", str(out_dir), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "timed" and out["check"]["ok"] and out["check"]["violations"] == []
    assert read_manifest(out_dir)["kind"] == "trajectory"
    assert {"trajectory.csv", "trajectory.json", "cable_lengths.png", "cable_speeds.png",
            "tensions.png"} <= {p.name for p in out_dir.iterdir()}
    traj = read_trajectory(out_dir / "trajectory.csv")
    plan = json.loads(plan_json.read_text())
    np.testing.assert_allclose(traj.q[0], plan["waypoints"][0], atol=1e-12)
    np.testing.assert_allclose(traj.q[-1], plan["waypoints"][-1], atol=1e-9)
    assert traj.duration_s == pytest.approx(out["duration_s"])
    assert np.diff(traj.t_s).max() <= 0.01 + 1e-12  # the 100 Hz control rate
    assert traj.metadata["limits"]["cable_speed_m_s"] == 0.1 and traj.metadata["robot"] == plan["robot"]
    assert check_file(out_dir / "trajectory.csv").ok  # the written files pass the checker again
    assert main(["check", str(out_dir / "trajectory.csv")]) == 0


def test_the_figures_legend_sits_beside_the_curves(plan_json: Path, tmp_path: Path) -> None:
    """Each trajectory figure is 1200 × 600 px and its legend, one entry per cable, lies wholly
    to the right of the axes (fixed margins, no "best" search: report/figures.py)."""
    from matplotlib.legend import Legend

    from tendonplan.report import figures

    assert main(["time", str(plan_json), "-o", str(tmp_path / "traj")]) == 0
    traj = read_trajectory(tmp_path / "traj" / "trajectory.csv")
    drawn = []
    real = figures.png_bytes

    def keep(fig):  # type: ignore[no-untyped-def]
        drawn.append(fig)
        return real(fig)

    figures.png_bytes = keep
    try:
        pngs = figures.trajectory_figure_bytes(traj, traj.metadata["limits"])
    finally:
        figures.png_bytes = real
    assert list(pngs) == list(figures.TRAJECTORY_FIGURES) and len(drawn) == 3
    for fig, png in zip(drawn, pngs.values(), strict=True):
        assert int.from_bytes(png[16:20], "big") == 1200 and int.from_bytes(png[20:24], "big") == 600
        [ax] = fig.axes
        [legend] = [c for c in ax.get_children() if isinstance(c, Legend)]
        renderer = fig.canvas.get_renderer()
        assert legend.get_window_extent(renderer).x0 > ax.get_window_extent(renderer).x1
        assert len(legend.get_texts()) == traj.n_cables


def _plan_variant(plan_json: Path, tmp_path: Path, **changes: object) -> Path:
    data = json.loads(plan_json.read_text()) | changes
    path = tmp_path / "variant.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(("changes", "message"), [
    ({"waypoints": [[0.1] * 7]}, "at least 2 waypoints"),
    ({"waypoints": [[0.1] * 7, [0.1, 0.1, 0.1, 3.0, 0.1, 0.1, 0.1]]}, "waypoint 1 leaves the limits"),
    ({"waypoints": [[0.1] * 6, [0.1] * 6]}, "rows of 7 coordinates"),
    ({"waypoints": [["a"] * 7, [0.1] * 7]}, "lists of numbers"),
    ({"status": "timeout"}, "only a solved plan"),
    ({"robot": {"urdf": 3}}, "'robot' must be a table"),
    ({"base": {"x": 5.0}}, "'base'"),
])
def test_bad_plans_are_refused(plan_json: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                               changes: dict, message: str) -> None:
    if "base" in changes:  # the base is read once the scene has loaded
        scene = tmp_path / "rect"
        assert main(["scene", "build", "rect", "--length", "5", "-o", str(scene)]) == 0
        capsys.readouterr()
        changes["scene"] = str(scene / "scene.toml")
    path = _plan_variant(plan_json, tmp_path, **changes)
    out = tmp_path / "out"
    assert main(["time", str(path), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and not out.exists()


def test_not_a_plan_and_bad_limits(plan_json: Path, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    bogus = tmp_path / "bogus.json"
    bogus.write_text("[1, 2]")
    assert main(["time", str(bogus), "-o", str(tmp_path / "o")]) == 2
    assert "not the output of `tendonplan plan --json`" in capsys.readouterr().err
    preset = tmp_path / "zero.toml"
    preset.write_text("[timing]\ncable_speed_m_s = 0.0\n")
    assert main(["time", str(plan_json), "--preset", str(preset), "-o", str(tmp_path / "o")]) == 2
    assert "cable_speed_m_s must be > 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_output_is_refused_before_the_timing_and_a_failure_leaves_nothing(
        plan_json: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["time", str(plan_json), "-o", str(blocker)]) == 2
    assert capsys.readouterr().err.strip().endswith("is a file, not a folder")
    across = {"waypoints": [[0.3, 0.4, -0.5, 1.2, 0.2, 0.1, 0.3], [0.3, 0.4, -0.5, 1.8, 0.2, 0.1, 0.3]]}
    out = tmp_path / "out"
    assert main(["time", str(_plan_variant(plan_json, tmp_path, **across)), "-o", str(out),
                 "--json"]) == 0  # through the elbow barrier: no timing exists
    assert json.loads(capsys.readouterr().out)["status"] == "infeasible"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "variant.json"]
