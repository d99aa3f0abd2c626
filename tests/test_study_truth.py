"""Studies with model mismatch (a case's ``truth``), turbulence realisations drawn from the seeds,
and the versus figures against a truth parameter and a swept controller setting."""

import csv
import re
import textwrap
import tomllib
from pathlib import Path

import numpy as np
import pytest

from gustctl.closedloop import simulate_closed_loop
from gustctl.plant import Plant, case_plant
from gustctl.sensors import Sensors
from gustctl.simulation import TimeGrid, simulate, time_grid
from gustctl.study import StudyError, load_study, parse_study, run_study, store
from gustctl.study.compute import execute_task
from gustctl.study.scoring import GAP_TOL
from gustctl.study.spec import TRUTH_PARAMETERS

STEPS, RATE, GR, GAIN = 200, 200.0, 0.5, 500.0
TAU1 = (0.3, 0.46)

TRUTH = f"""
name = "truth"
steps = {STEPS}
sample_rate = {RATE}

[[controllers]]
name = "proportional"
label = "P"
gain = [100.0, {GAIN}]

[[controllers]]
name = "lqr"
label = "LQR"

[[cases]]
label = "mismatch"
gust_ratios = [{GR}]
truth = {{ tau1 = [{TAU1[0]}, {TAU1[1]}] }}

[[cases]]
label = "design"
gust_ratios = [{GR}]

[report]
figures = ["versus:truth_tau1", "versus:gain"]
"""

TURBULENT = f"""
name = "turbulent"
steps = {STEPS}
sample_rate = {RATE}

[[controllers]]
name = "proportional"
label = "P"
gain = {GAIN}

[[cases]]
label = "drawn"
gust_ratios = [{GR}]
gusts = ["von-karman:intensity=0.1,length_scale=4"]
seeds = [0, 1]

[[cases]]
label = "fixed"
gust_ratios = [{GR}]
gusts = ["von-karman:intensity=0.1,length_scale=4,seed=3"]
seeds = [0, 1]

[[cases]]
label = "top-hat"
gust_ratios = [{GR}]
gusts = ["top-hat:edge=0.3", "top-hat:edge=0.1"]
"""


def write(folder: Path, text: str) -> Path:
    path = folder / "study.toml"
    path.write_text(textwrap.dedent(text))
    return path


@pytest.fixture(scope="module")
def truth_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("truth")
    study = load_study(write(tmp, TRUTH))
    return study, run_study(study, tmp / "out", jobs=1), tmp / "out"


def rows_of(res, controller):
    return {r["truth_tau1"]: r for r in res.rows if r["controller"] == controller}


def test_a_truth_sweep_gives_one_row_per_value_with_its_column(truth_run):
    study, res, out = truth_run
    design_tau1 = case_plant(GR).params.tau1
    assert res.ok and study.truth_parameters == ("tau1",)
    for label in ("none", "optimal", "P gain=100", f"P gain={GAIN:g}", "LQR"):
        assert sorted(rows_of(res, label)) == sorted([*TAU1, design_tau1]), label
    p = rows_of(res, f"P gain={GAIN:g}")
    assert p[TAU1[0]]["case"].endswith(f"_truth_tau1={TAU1[0]:g}") and p[TAU1[0]]["truth"] == {"tau1": TAU1[0]}
    assert p[design_tau1]["truth"] == {} and "truth" not in p[design_tau1]["case"]
    with open(out / "results.csv", newline="") as f:
        table = list(csv.DictReader(f))
    header = list(table[0])
    assert header[header.index("gust") + 1] == "truth_tau1"
    assert sorted({float(r["truth_tau1"]) for r in table}) == sorted([*TAU1, design_tau1])


def test_the_run_flies_the_truth_and_the_controller_is_designed_on_the_model(truth_run):
    study, res, out = truth_run
    plant = case_plant(GR)
    grid = time_grid(plant, STEPS)
    p, none = rows_of(res, f"P gain={GAIN:g}"), rows_of(res, "none")
    for tau1 in TAU1:
        truth = Plant(plant.params.replace(tau1=tau1), plant.gust)
        direct = simulate_closed_loop(plant, f"proportional:gain={GAIN}", grid, sensors=Sensors(sample_rate=RATE),
                                      truth=truth)
        assert p[tau1]["cost"] == pytest.approx(direct.cost, rel=1e-12)
        assert none[tau1]["cost"] == pytest.approx(simulate(truth, grid=TimeGrid.from_nodes(truth, grid.t)).cost,
                                                   rel=1e-12)
    design = simulate_closed_loop(plant, f"proportional:gain={GAIN}", grid, sensors=Sensors(sample_rate=RATE))
    assert p[plant.params.tau1]["cost"] == pytest.approx(design.cost, rel=1e-12)
    # The truth matters (else the comparisons above could not fail): another wing, another J and J0.
    assert len({round(r["cost"], 15) for r in p.values()}) == 3
    assert len({round(r["cost"], 12) for r in none.values()}) == 3
    # J* is the design model's optimum, the same trajectory for every truth.
    assert len({r["optimum"] for r in rows_of(res, "optimal").values()}) == 1


def test_the_matched_bound_is_on_the_truth(truth_run):
    study, res, out = truth_run
    for label in ("P gain=100", f"P gain={GAIN:g}", "LQR"):
        for tau1, row in rows_of(res, label).items():
            assert row["end_state_gap"] >= 1 - GAP_TOL, (label, tau1, row["end_state_gap"])
            assert row["gap"] >= 1 - GAP_TOL or not row["meets_requirement"], (label, tau1, row["gap"])
    # The requirement optimum too is the truth's: one per truth, each the wing that flew.
    yard = {tau1: r["requirement_bound"] for tau1, r in rows_of(res, "optimal").items()}
    assert len(set(yard.values())) == 3
    opt_row = rows_of(res, "optimal")[TAU1[1]]
    req = {k: v for k, v in store.read_trajectory(out, opt_row["trajectories"][0]).meta["task"].items() if k != "kind"}
    assert req["truth"] == {"tau1": TAU1[1]}
    assert execute_task("requirement", req)["trajectory"].cost == pytest.approx(yard[TAU1[1]], rel=1e-9)
    assert abs(execute_task("requirement", {**req, "truth": {}})["trajectory"].cost - yard[TAU1[1]]) > \
        1e-3 * yard[TAU1[1]]
    row = rows_of(res, f"P gain={GAIN:g}")[TAU1[1]]
    payload = store.read_trajectory(out, row["bounds"][0]).meta["task"]
    payload = {k: v for k, v in payload.items() if k != "kind"}
    assert payload["truth"] == {"tau1": TAU1[1]}
    again = execute_task("bound", payload)
    on_design = execute_task("bound", {**payload, "truth": {}})
    assert again["ok"] and on_design["ok"]
    assert again["trajectory"].cost == pytest.approx(row["end_state_bound"], rel=1e-9)
    # The same target on the design plant is another problem with another optimum.
    assert abs(on_design["trajectory"].cost - row["end_state_bound"]) > 1e-3 * row["end_state_bound"]


def test_versus_a_truth_parameter_and_a_swept_setting_build(truth_run):
    from gustctl.plotting import use_agg

    use_agg()
    from gustctl.report.figures import build_figures
    from gustctl.report.results import load_results

    study, res, out = truth_run
    blocks = {b.key: b for b in build_figures(load_results(out))}
    assert set(blocks) == {"versus-truth_tau1", "versus-gain"}
    assert all(b.figure is not None and not b.notes for b in blocks.values()), {k: b.notes for k, b in blocks.items()}
    design_tau1 = case_plant(GR).params.tau1
    gap_ax = blocks["versus-truth_tau1"].figure.axes[0]
    xs = [sorted(np.asarray(line.get_xdata(), float)) for line in gap_ax.get_lines() if len(line.get_xdata()) == 3]
    assert sorted([*TAU1, design_tau1]) in [list(x) for x in xs]
    # versus:gain: P's gains along x; LQR, which sweeps nothing, a horizontal line at its cost.
    fig = blocks["versus-gain"].figure
    cost_axes = [ax for ax in fig.axes if ax.get_title() == "cost"]
    assert len(cost_axes) == 3                       # one panel per truth, same hardware
    lqr = rows_of(res, "LQR")
    flat = {float(line.get_ydata()[0]) for ax in cost_axes for line in ax.get_lines()
            if len(set(np.asarray(line.get_ydata(), float))) == 1 and len(line.get_ydata()) == 2}
    assert all(any(np.isclose(r["cost"], y, rtol=1e-12) for y in flat) for r in lqr.values())
    swept = [sorted(np.asarray(line.get_xdata(), float)) for ax in cost_axes for line in ax.get_lines()
             if len(line.get_xdata()) == 2 and len(set(np.asarray(line.get_ydata(), float))) == 2]
    assert [100.0, GAIN] in [list(x) for x in swept]


def test_a_report_with_truth_figures_renders_html_and_pdf(truth_run, tmp_path):
    import shutil

    from gustctl.report import write_report

    study, res, out = truth_run
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    html, pdf = write_report(copy)
    text = html.read_text(encoding="utf-8")
    assert "fig-versus-truth_tau1" in text and "fig-versus-gain" in text
    assert pdf.stat().st_size > 10_000


def test_turbulence_realisations_come_from_the_seeds_and_reproduce(tmp_path):
    study = load_study(write(tmp_path, TURBULENT))
    a = run_study(study, tmp_path / "a", jobs=1)
    b = run_study(study, tmp_path / "b", jobs=1)
    assert a.ok and b.ok
    by = {(r["group"], r["gust"], r["controller"]): r for r in a.rows}
    drawn_p, drawn_opt = by[("drawn", "von-karman:intensity=0.1,length_scale=4", "P")], \
        by[("drawn", "von-karman:intensity=0.1,length_scale=4", "optimal")]
    assert drawn_p["n_seeds"] == 2 and drawn_p["cost_std"] > 0 and drawn_p["end_state_bound_std"] > 0
    assert drawn_p["requirement_bound_std"] > 0 and len(set(drawn_p["yardsticks"])) == 2   # one per realisation
    assert drawn_opt["n_seeds"] == 2 and drawn_opt["cost_std"] > 0 and len(set(drawn_opt["trajectories"])) == 2
    # An explicit seed fixes the realisation: noise-free seeds then change nothing.
    fixed_p = by[("fixed", "von-karman:intensity=0.1,length_scale=4,seed=3", "P")]
    fixed_opt = by[("fixed", "von-karman:intensity=0.1,length_scale=4,seed=3", "optimal")]
    assert fixed_p["n_seeds"] == 2 and fixed_p["cost_std"] == 0 and fixed_opt["n_seeds"] == 1
    assert not np.isclose(fixed_p["cost"], drawn_p["cost"])
    # Options of a discrete profile reach the plant: other edges, other costs.
    edge = {r["gust"]: r["cost"] for r in a.rows if r["group"] == "top-hat" and r["controller"] == "P"}
    assert not np.isclose(edge["top-hat:edge=0.3"], edge["top-hat:edge=0.1"], rtol=1e-6)
    # A re-run in a new folder gives the same numbers.
    key = lambda r: (r["group"], r["gust"], r["controller"])  # noqa: E731
    assert {key(r): r["cost"] for r in a.rows} == {key(r): r["cost"] for r in b.rows}
    assert {key(r): r["gap"] for r in a.rows if r["controller"] == "P"} == \
        {key(r): r["gap"] for r in b.rows if r["controller"] == "P"}


@pytest.mark.parametrize("truth, words", [
    ({"tau3": 0.3}, "cases[0].truth.tau3: not a model parameter a truth may change; expected one of "
                    + ", ".join(TRUTH_PARAMETERS)),
    ({"cl_ref": 0.4}, "cases[0].truth.cl_ref: not a model parameter a truth may change (the task"),
    ({"tau1": -0.1}, "cases[0].truth.tau1: tau1"),
    ({"tau1": [0.3, "slow"]}, "cases[0].truth.tau1[1]: expected a finite number, got 'slow'"),
    ({"tau2": []}, "cases[0].truth.tau2: expected a non-empty list of numbers"),
    (0.3, "cases[0].truth: expected a table, got 0.3"),
])
def test_bad_truth_is_a_study_error_naming_the_key(truth, words):
    with pytest.raises(StudyError, match=re.escape(words)):
        parse_study({"name": "x", "cases": [{"truth": truth}]}, source="mem.toml")


@pytest.mark.parametrize("figure, words", [
    ("versus:truth_tau9", "report.figures[0]: expected versus:truth_NAME with NAME one of "
                          + ", ".join(TRUTH_PARAMETERS)),
    ("versus:gain", "a swept controller setting (none in this study)"),
])
def test_bad_versus_axes_are_study_errors(figure, words):
    with pytest.raises(StudyError, match=re.escape(words)):
        parse_study({"name": "x", "cases": [{}], "report": {"figures": [figure]}}, source="mem.toml")
    ok = parse_study({"name": "x", "cases": [{}], "report": {"figures": ["versus:truth_tau2"]}}, source="mem.toml")
    assert ok.figures == ("versus:truth_tau2",) and ok.truth_parameters == ()


def test_the_shipped_robustness_study_sweeps_both_time_constants_and_turbulence():
    root = Path(__file__).resolve().parents[1]
    study = load_study(root / "studies" / "robustness.toml")
    preset = case_plant(1.25).params
    assert study.truth_parameters == ("tau1", "tau2")
    for name in study.truth_parameters:
        ratios = sorted({c.truth_overrides[name] / getattr(preset, name) for c in study.cases
                         if name in c.truth_overrides})
        assert ratios == pytest.approx([0.8, 1.0, 1.2], rel=1e-3)
    drawn = {c.realised_gust for c in study.cases if c.gust.startswith("von-karman")}
    assert len(drawn) == 5 and all("seed=" in g for g in drawn)
    assert {"versus:truth_tau1", "versus:truth_tau2"} <= set(study.figures)
    assert tomllib.loads(study.text)["name"] == "robustness"


def test_study_and_cli_accept_the_same_truth_parameters():
    """``truth`` in a study and ``gustctl simulate --truth`` take the same names: the physics, not the task."""
    from gustctl.cli.closed_loop import TRUTH_PARAMETERS as CLI

    assert set(TRUTH_PARAMETERS) == set(CLI)
    assert "cl_ref" not in TRUTH_PARAMETERS and "theta_ref" not in TRUTH_PARAMETERS and "tau1" in TRUTH_PARAMETERS
    # Every model field is either the task or a truth parameter (a new field must be classified).
    import dataclasses

    from gustctl.params import TASK_PARAMETERS, MGKParams
    assert set(TRUTH_PARAMETERS) | set(TASK_PARAMETERS) == \
        {f.name for f in dataclasses.fields(MGKParams)} - {"provenance"}
