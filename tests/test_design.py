"""The design study: --vary specs, the design grid, the bound's footprint growth, a small real study
(bound never below confirmed, the chosen files reproduce the confirmation through `stops`), resume,
Dask, the Pareto front and the bad input."""

from __future__ import annotations

import itertools
import json
import math
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_bad_input import _run

from tendonplan.errors import UserInputError
from tendonplan.plan import design as design_module
from tendonplan.plan.carrier import CarrierParams
from tendonplan.plan.coverage import footprint_centre
from tendonplan.plan.design import (
    ResultStore,
    Stage,
    StudySpec,
    _run_stages,
    _run_tasks,
    _wrist_ceiling,
    bound_task,
    each_arm_first,
    run_study,
)
from tendonplan.plan.design_context import study_context
from tendonplan.plan.design_coverage import grown_footprint
from tendonplan.plan.design_space import Design, apply_changes, change_size, design_grid, parse_vary
from tendonplan.plan.ik_verdict import angle_limit_deg
from tendonplan.plan.reasons_check import FOUND, PROOFS
from tendonplan.plan.stops import ViewpointOutcome, ViewpointStatus
from tendonplan.plan.stops_reasons import WRIST_BLOCKED
from tendonplan.plan.targets import scene_viewpoints
from tendonplan.presets import load_preset
from tendonplan.report.design_figure import pareto_front
from tendonplan.robot import PaperArmParams, load_routing
from tendonplan.robot.arm import paper_arm_urdf
from tendonplan.scene import build_scene, load_scene

CABLE = "L3-C"  # reachable from upright stops (test_stops.py)
# A small study: 4 m of corridor at 1 m steps, two masts, two tilts, small maps and IK budgets.
SMALL_PRESET = """
[carrier]
mast_min_m = 0.7
mast_max_m = 1.0
mast_steps = 2
tilts_deg = [0.0, 90.0]
yaw_step_deg = 180.0
stop_step_m = 1.0
lateral_steps = 1

[stops]
max_ik_calls = 40
max_diagnoses = 4
diagnose_stops = 1

[design]
map_samples = 60000
confirm_best = 1
check_samples = 1
check_stops = 1
"""
VARIES = ["probe_length_m=0.05,0.1", "elbow_sheave_radius_m=0,0.03"]


@pytest.fixture(scope="module")
def scene_toml(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_scene("rect", length_m=4.0).write(tmp_path_factory.mktemp("rect4"))


@pytest.fixture(scope="module")
def small_preset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("preset") / "small.toml"
    path.write_text(SMALL_PRESET)
    return path


# --- the design space ---------------------------------------------------------------------------


def test_vary_specs_give_the_values_they_say() -> None:
    assert parse_vary("probe_length_m=0.05:0.25:5").values == pytest.approx((0.05, 0.1, 0.15, 0.2, 0.25))
    assert parse_vary("probe_bend_deg=0,45,-90").values == (0.0, 45.0, -90.0)
    assert parse_vary("carrier.tilts_deg=0,90,-90/0").values == ((0.0, 90.0, -90.0), (0.0,))
    steps = parse_vary("carrier.mast_steps=1,3").values
    assert steps == (1, 3) and all(type(v) is int for v in steps)
    assert parse_vary("geometry.upper_arm_radius_m=0.01").values == (0.01,)


@pytest.mark.parametrize(("text", "needle"), [
    ("forearm_m=0.1", "--vary forearm_m: unknown parameter"),
    ("probe_length_m", "expected NAME=SPEC"),
    ("probe_length_m=0.1:0.2", "a range is A:B:N"),
    ("probe_length_m=0.1:0.2:1", "N must be >= 2"),
    ("probe_length_m=a", "'a' is not a number"),
    ("probe_length_m=inf", "'inf' is not finite"),
    ("probe_length_m=-0.1", "probe_length_m"),
    ("upper_arm_m=0", "upper_arm_m"),
    ("probe_bend_deg=0,150", "probe_bend_deg must be <= 120"),
    ("carrier.mast_steps=1.5", "1.5 is not a whole number"),
    ("probe_length_m=0.1,0.1", "a value is given twice"),
    ("carrier.tilts_deg=0,0", "carrier.tilts_deg=0,0"),
])
def test_bad_vary_is_refused_naming_it(text: str, needle: str) -> None:
    with pytest.raises(UserInputError, match=None) as info:
        parse_vary(text)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_the_grid_is_the_product_and_records_only_real_changes() -> None:
    arm, carrier = PaperArmParams(), CarrierParams()
    varies = [parse_vary("probe_length_m=0.05,0.15"), parse_vary("geometry.probe_radius_m=0.008,0.005,0.004")]
    designs = design_grid(arm, carrier, varies)
    assert len(designs) == 6
    assert designs[0].changes == {} and designs[0].arm == arm  # the paper arm's own values
    last = designs[-1]
    assert last.changes == {"probe_length_m": 0.15, "geometry.probe_radius_m": 0.004}
    assert last.arm.probe_length_m == 0.15 and last.arm.geometry.probe_radius_m == 0.004
    assert last.arm.geometry.upper_arm_radius_m == arm.geometry.upper_arm_radius_m
    # change size: a share of each sweep's span (0.1 of 0.1, 0.004 of 0.004)
    assert change_size(last, varies, arm, carrier) == pytest.approx(2.0)
    assert change_size(designs[1], varies, arm, carrier) == pytest.approx(0.003 / 0.004)
    with pytest.raises(UserInputError, match="is varied twice"):
        design_grid(arm, carrier, [varies[0], varies[0]])
    a, c = apply_changes(arm, carrier, {"carrier.tilts_deg": (0.0, 90.0), "masses.probe_kg": 1.0})
    assert c.tilts_deg == (0.0, 90.0) and a.masses.probe_kg == 1.0 and a.probe_length_m == arm.probe_length_m


def test_grown_footprints_hold_every_tilted_foot(scene_toml: Path, rng: np.random.Generator) -> None:
    """A reached viewpoint's footprint follows its axis anywhere in the cone: the grown nominal
    footprint must hold each such footprint whole (foot shift + radius within the grown radius)."""
    scene = load_scene(scene_toml)
    preset = load_preset("default")
    cone = math.radians(angle_limit_deg(preset.ik, preset.probe.acceptance_deg))
    vps = [vp for vp in scene_viewpoints(scene.cables) if vp.cable in ("L3-C", "R3-B")][::7]
    assert len(vps) > 40
    for vp in vps:
        grown = grown_footprint(vp, math.degrees(cone))
        extra = grown.footprint.radius_m - vp.footprint.radius_m
        assert 0.005 < extra < 0.02  # ~ standoff · tan 15° on a 0.06 m jacket, more on the joint
        s0, phi0 = footprint_centre(vp)
        for _ in range(20):
            u = rng.normal(size=3)
            u -= (u @ vp.approach) * vp.approach
            u /= np.linalg.norm(u)
            tilt = cone * math.sqrt(rng.uniform())
            s, phi = footprint_centre(vp, math.cos(tilt) * vp.approach + math.sin(tilt) * u)
            dphi = (phi - phi0 + math.pi) % (2 * math.pi) - math.pi
            assert math.hypot(s - s0, vp.footprint.jacket_radius_m * dphi) <= extra


def test_the_ceiling_is_zero_when_the_wrist_proof_blocks_every_ring(scene_toml: Path, tmp_path: Path) -> None:
    """The ceiling on outcomes made by hand: nothing blocked leaves the whole band (1), blocking
    more of the confirmation's ring viewpoints never raises it, and blocking all of them leaves 0
    (a ceiling counted over other viewpoints than the rings' would not). The `design` preset's
    rings, 1 m apart."""
    ctx = study_context(_spec(scene_toml, Path("design"), tmp_path))
    rings = ctx.sampled
    assert len(rings) < len(ctx.viewpoints)  # the rings are a sample of the full density
    ceilings = []
    for k in np.linspace(0, len(rings), 6).round().astype(int):
        blocked = rings[:k]
        outcomes = [ViewpointOutcome(vp, ViewpointStatus.COLLISION, category=WRIST_BLOCKED) for vp in blocked]
        ceilings.append(_wrist_ceiling(ctx, outcomes))
    assert ceilings[0] == pytest.approx(1.0, abs=1e-12) and ceilings[-1] == 0.0
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(ceilings))
    assert any(0.0 < c < 1.0 for c in ceilings)


def test_pareto_front_keeps_the_undominated() -> None:
    points = [(3.0, 0.5), (3.0, 0.7), (4.0, 0.6), (4.5, 0.9), (2.0, 0.1), (5.0, 0.9)]
    assert pareto_front(points) == [4, 1, 3]


# --- a small real study -----------------------------------------------------------------------


def _spec(scene_toml: Path, preset: Path, tmp_path: Path) -> StudySpec:
    return StudySpec(str(scene_toml), str(preset), 0, PaperArmParams(), (CABLE,), str(tmp_path / "maps"))


def _timeless(data: dict) -> dict:
    return {k: v for k, v in data.items() if k != "seconds"}


@pytest.fixture(scope="module")
def study(scene_toml: Path, small_preset: Path, tmp_path_factory: pytest.TempPathFactory):
    """`tendonplan design` on the 4 m rect, one cable, 2 × 2 designs."""
    out = tmp_path_factory.mktemp("design") / "out"
    args = ["design", str(scene_toml), "-o", str(out), "--preset", str(small_preset), "--cables", CABLE,
            "--json"] + [a for v in VARIES for a in ("--vary", v)]
    assert _run(args) == 0
    return out, json.loads((out / "design.json").read_text())


def test_the_bound_is_never_below_the_confirmed_coverage(study) -> None:
    _, data = study
    rows = [data["paper_arm"], *data["designs"]]
    confirmed = [r for r in rows if r["confirmed"] is not None]
    assert len(confirmed) >= 3  # the paper arm (twice: it is a grid point too) and the best bound
    assert data["paper_arm"]["confirmed"] > 0.0
    for r in confirmed:
        # the same cells on both sides (the rings' bands), and the whole jacket
        assert 0.0 <= r["confirmed"] <= r["bound_sampled"] <= 1.0
        assert 0.0 <= r["confirmed_total"] <= r["bound"] <= 1.0
        for cable, value in r["confirmed_per_cable"].items():
            assert value <= r["bound_sampled_per_cable"][cable]
        # The wrist proof's ceiling: every viewpoint it leaves, reached or not, grown by the cone,
        # so never below what was reached.
        assert r["confirmed"] <= r["ceiling"] <= 1.0
    # The whole band when the proof blocks none of the chosen design's viewpoints, less otherwise.
    chosen = data["designs"][data["chosen"]]
    blocked = [v for v in data["uncovered"]["viewpoints"] if v["category"] == WRIST_BLOCKED]
    assert (chosen["ceiling"] < 1.0) if blocked else (chosen["ceiling"] == pytest.approx(1.0, abs=1e-12))


def test_design_json_says_what_the_issue_asks(study) -> None:
    _, data = study
    assert len(data["designs"]) == 4 and isinstance(data["chosen"], int)
    for r in [data["paper_arm"], *data["designs"]]:
        assert {"parameters", "bound", "confirmed", "stops", "mass_kg", "peak_tension_n"} <= r.keys()
        # the arm's mass: its bodies' masses, summed independently of Pinocchio
        assert r["mass_kg"] == pytest.approx(sum(vars(PaperArmParams().masses).values()), rel=1e-12)
        if r["peak_tension_n"] is not None:
            assert PaperArmParams().tension_min_n <= r["peak_tension_n"] <= PaperArmParams().tension_max_n
    assert data["paper_arm"]["parameters"] == {}
    chosen = data["designs"][data["chosen"]]
    best = max(r["confirmed"] for r in data["designs"] if r["confirmed"] is not None)
    assert chosen["confirmed"] == best  # no design reaches 95 % here: the best confirmed is chosen
    assert data["reached_target"] is False
    steps = data["ablation"]
    assert steps[0]["step"] == "paper arm" and steps[0]["confirmed"] == data["paper_arm"]["confirmed"]
    assert steps[-1]["confirmed"] == chosen["confirmed"]
    uncovered = data["uncovered"]
    across = "reachable only across a barrier from a stop's answers"
    search = ("not diagnosed", "reachable, no chosen stop", across, "outside every viewpoint's footprint",
              "solver failure")
    physical = {k: v for k, v in uncovered["area_by_reason_m2"].items() if k not in search}
    assert uncovered["unexplored_m2"] == pytest.approx(sum(uncovered["area_by_reason_m2"].values())
                                                       - sum(physical.values()), rel=1e-12)
    assert all(v["reason"] or v["category"] for v in uncovered["viewpoints"])
    # Every uncovered category that is not a proof is checked by the broad search, on a sample.
    counts = Counter(v["category"] for v in uncovered["viewpoints"] if v["category"])
    checks = {c["category"]: c for c in uncovered["reason_checks"]}
    assert checks and set(checks) == set(counts) - set(PROOFS)
    for category, c in checks.items():
        assert c["viewpoints"] == counts[category] and c["sampled"] == 1 >= c["answered"]
        assert c["confirmed"] == (c["answered"] == 0) and len(c["checks"]) == 1
        assert c["checks"][0]["found_from"] is None or c["checks"][0]["found_by"]
    # By constraint: a checked category's area goes whole to its one sample's finding (found, or
    # the IK's diagnosis), the others' stays; the total is the same, and what binds is the
    # largest constraint of the arm or the scene, not the search's or the sampling's.
    expected: Counter[str] = Counter()
    for category, area in uncovered["area_by_reason_m2"].items():
        check = checks[category]["checks"][0] if category in checks else None
        found = check is not None and check["found_from"] is not None
        label = category if check is None else FOUND if found else check["diagnosis"]
        expected[label] += area
    assert uncovered["area_by_constraint_m2"] == pytest.approx(dict(expected), rel=1e-12)
    arm = {k: v for k, v in expected.items() if k not in (*search, FOUND)}
    assert uncovered["binding"] == max(arm, key=arm.get)
    assert uncovered["reachable_m2"] == pytest.approx(expected[FOUND] + expected["reachable, no chosen stop"]
                                                      + expected[across])


def test_the_chosen_files_reproduce_the_confirmation(study, scene_toml: Path, tmp_path: Path) -> None:
    """chosen/ holds the arm (params, URDF, routing) and preset: `stops` with them confirms the
    same coverage as the study did for the chosen design."""
    out, data = study
    chosen = data["designs"][data["chosen"]]
    arm = PaperArmParams.load(out / "chosen" / "params.toml")
    expected, _ = apply_changes(PaperArmParams(), CarrierParams(), {
        k: tuple(v) if isinstance(v, list) else v for k, v in chosen["parameters"].items()})
    assert arm == expected
    assert (out / "chosen" / "paper_arm.urdf").read_text() == paper_arm_urdf(arm)
    assert len(load_routing(out / "chosen" / "paper_arm.routing.toml").cables) == 10
    preset = load_preset(out / "chosen" / "preset.toml")
    assert preset.capability.samples == 60000 and preset.carrier.tilts_deg == (0.0, 90.0)
    stops_out = tmp_path / "stops"
    assert _run(["stops", str(scene_toml), "-o", str(stops_out), "--params",
                 str(out / "chosen" / "params.toml"), "--preset", str(out / "chosen" / "preset.toml"),
                 "--cables", CABLE, "--json"]) == 0
    again = json.loads((stops_out / "stops.json").read_text())
    assert again["coverage"]["total"] == pytest.approx(chosen["confirmed_total"], abs=1e-12)


def test_a_sampled_study_resumes_from_its_finished_tasks(scene_toml: Path, small_preset: Path, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Rings 0.5 m apart: the confirmation plans a fifth of the viewpoints, its share stays below
    the bound on the same bands; a second run takes every task from the store."""
    sampled = tmp_path / "sampled.toml"
    sampled.write_text(SMALL_PRESET + "confirm_axial_step_m = 0.5\nablation = false\n")
    spec = _spec(scene_toml, sampled, tmp_path)
    varies = [parse_vary("probe_length_m=0.05,0.1")]
    store = ResultStore(tmp_path / "store")
    calls: list[tuple[str, dict]] = []

    def recording(name: str):
        real = getattr(design_module, name)

        def run(spec_: StudySpec, changes: dict, *extra: object) -> dict:
            calls.append((name, changes))
            return real(spec_, changes, *extra)
        return run

    for name in ("bound_task", "confirm_task", "check_task"):
        monkeypatch.setattr(design_module, name, recording(name))
    first = run_study(spec, varies, store=store).data
    monkeypatch.undo()
    # The paper arm's confirmation needs no bound: it goes first, then every bound, then the rest.
    assert calls[0] == ("confirm_task", {})
    kinds = [name for name, _ in calls[1:]]
    # bounds, then confirmations, then the reason checks
    assert kinds == sorted(kinds, key=["bound_task", "confirm_task", "check_task"].index)
    assert {"bound_task", "confirm_task", "check_task"} <= set(kinds)
    paper = first["paper_arm"]
    assert 0.0 < paper["confirmed"] <= paper["bound_sampled"] <= 1.0
    full = len(scene_viewpoints([c for c in load_scene(scene_toml).cables if c.id == CABLE]))
    confirmation = json.loads(next((tmp_path / "store").glob("confirm_*.json")).read_text())
    assert confirmation["viewpoints"] < full / 4

    def never(*_args: object) -> None:
        raise AssertionError("a finished task ran again")

    for name in ("bound_task", "confirm_task", "check_task"):
        monkeypatch.setattr(design_module, name, never)
    again = run_study(spec, varies, store=store).data
    assert _timeless(again) == _timeless(first)


def test_bounds_on_a_dask_cluster_equal_the_in_process_ones(scene_toml: Path, small_preset: Path,
                                                            tmp_path: Path) -> None:
    from distributed import Client, LocalCluster

    spec = _spec(scene_toml, small_preset, tmp_path)
    changes = [{}, {"probe_length_m": 0.1}]
    here = [bound_task(spec, c) for c in changes]
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        there = _run_tasks("bound", bound_task, spec, changes, client, ResultStore(None), None)
    for a, b in zip(here, there, strict=True):
        assert _timeless(a) == _timeless(b)


def test_stages_run_in_the_given_order_once_a_design_and_resume_from_the_store(
        scene_toml: Path, small_preset: Path, tmp_path: Path) -> None:
    """run_study starts the paper arm's confirmation before the bounds: _run_stages runs the
    stages' tasks in the given order (as a cluster is given them), a design listed twice in a
    stage once, each stage's results in its own order; a second run takes them all from the store."""
    spec = _spec(scene_toml, small_preset, tmp_path)
    ran: list[tuple[str, float | None]] = []

    def task(stage: str):
        def run(_spec: StudySpec, changes: dict) -> dict:
            ran.append((stage, changes.get("probe_length_m")))
            return {"stage": stage, "probe": changes.get("probe_length_m")}
        return run

    stages = [Stage("confirm", task("confirm"), [{}]),
              Stage("bound", task("bound"), [{}, {"probe_length_m": 0.1}, {}, {"probe_length_m": 0.1}])]
    store = ResultStore(tmp_path / "store")
    out = _run_stages(stages, spec, None, store, None)
    assert ran == [("confirm", None), ("bound", None), ("bound", 0.1)]
    assert out == [[{"stage": "confirm", "probe": None}],
                   [{"stage": "bound", "probe": p} for p in (None, 0.1, None, 0.1)]]
    ran.clear()
    assert _run_stages(stages, spec, None, store, None) == out and ran == []
    # With extras, each task gets its own and is stored under it: same changes, two tasks.
    seen: list[object] = []

    def with_extra(_spec: StudySpec, changes: dict, extra: object) -> dict:
        seen.append(extra)
        return {"extra": extra}

    split = [Stage("check", with_extra, [{}, {}, {}], extras=[["a"], ["b"], ["a"]])]
    expected = [[{"extra": ["a"]}, {"extra": ["b"]}, {"extra": ["a"]}]]
    assert _run_stages(split, spec, None, store, None) == expected
    assert seen == [["a"], ["b"]]
    assert _run_stages(split, spec, None, store, None)[0][1] == {"extra": ["b"]} and len(seen) == 2


def test_each_arms_first_design_goes_first() -> None:
    """Eight designs of three arms, the last option varied fastest (as design_grid makes them):
    the first of each arm, then the second of each, then the third, each group in grid order."""
    arms = ["a", "a", "b", "b", "a", "c", "b", "c"]
    todo = [10, 11, 12, 13, 14, 15, 16, 17]
    assert each_arm_first(todo, arms) == [10, 12, 15, 11, 13, 17, 14, 16]
    assert each_arm_first(todo, list("abcdefgh")) == todo


def test_a_sweep_over_the_budget_is_refused_with_the_estimate(scene_toml: Path, small_preset: Path,
                                                              tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    code = _run(["design", str(scene_toml), "-o", str(out), "--preset", str(small_preset), "--cables", CABLE,
                 "--vary", "probe_length_m=0.05:0.3:40", "--vary", "probe_bend_deg=0:90:10",
                 "--budget-s", "60"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "the sweep would take about" in err and "401 bounds" in err and "--budget-s" in err
    assert not out.exists()


@pytest.mark.parametrize(("argv", "needle"), [
    (["--vary", "forearm_m=1"], "unknown parameter"),
    (["--vary", "probe_bend_deg=130"], "probe_bend_deg must be <= 120"),
    (["--vary", "upper_arm_m=-0.5,0.65"], "upper_arm_m"),
    (["--budget-s", "0"], "--budget-s must be > 0"),
    (["--preset", "nosuch"], "unknown preset 'nosuch'"),
])
def test_bad_design_input_is_one_line(argv: list[str], needle: str, scene_toml: Path, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    code = _run(["design", str(scene_toml), "-o", str(out), *argv])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and needle in err and "Traceback" not in err
    assert not out.exists()


def test_design_labels_name_the_changes() -> None:
    d = Design(PaperArmParams(), CarrierParams(), {"probe_length_m": 0.25, "carrier.tilts_deg": (0.0, 90.0)})
    assert d.label() == "probe_length_m = 0.25, carrier.tilts_deg = (0, 90)"
    assert replace(d, changes={}).label() == "paper arm"
