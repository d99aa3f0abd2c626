"""Tests of gustctl.controllers: the Controller contract, the registry and plugins, the built-ins."""

import json
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import gustctl as g
from gustctl import cli
from gustctl.closedloop import ClosedLoopDiverged, Sensors, simulate_batch, simulate_closed_loop
from gustctl.study.sweeps import gain_sweep
from gustctl.controllers import (BUILTINS, DISABLE_ENV, Controller, ControllerError, LQRController,
                                 PluginLoadWarning, ProportionalController, available_controllers,
                                 get_controller, load_errors, make_controller, parse_controller_spec,
                                 reload_plugins)
from gustctl.simulation import simulate, time_grid
from gustctl.testing import check_controller, controller_checks

PLUGIN_SRC = Path(__file__).parent / "plugin_pkg"


def plant(gust_ratio=0.5, width_chords=3.0, pitch_axis=0.25):
    p = g.xu2022(pitch_axis=pitch_axis)
    return g.Plant(p, g.make_gust("sine-squared", gust_ratio=gust_ratio, width=width_chords * p.chord))


# ---- conformance -----------------------------------------------------------------------
@pytest.mark.parametrize("name", list(BUILTINS))
def test_check_controller_passes_on_every_builtin(name):
    report = check_controller(get_controller(name))
    assert len(report) > 10 and all(result == "ok" for _, result in report)


@pytest.mark.parametrize("name, check", list(controller_checks(ProportionalController, settings={"gain": 50.0})))
def test_controller_checks_run_one_at_a_time(name, check):
    check()


def test_check_controller_catches_a_bad_controller():
    class Sloppy(Controller):
        name = "sloppy"
        description = "stores its settings under other names"

        def __init__(self, *, gain=1.0):
            self.k = gain                       # violates the settings contract

        def _command(self, t, y):
            return np.zeros(y.shape[0])

    with pytest.raises(AssertionError, match=r"check_controller\(Sloppy\): check 'settings are stored "
                       r"unchanged as attributes' failed: .*missing: gain") as info:
        check_controller(Sloppy)
    assert "AttributeError" not in str(info.value)
    # Run one at a time, the checks that do not read the settings back still pass.
    failed = []
    for name, check in controller_checks(Sloppy):
        try:
            check()
        except AssertionError as exc:
            assert f"check {name!r} failed" in str(exc)
            failed.append(name)
    assert failed == ["settings are stored unchanged as attributes", "settings are JSON-ready",
                      "clone round-trips settings", "setup returns self and keeps settings",
                      "sampled closed loop is finite and names the controller",
                      "noisy closed loop is reproducible for a seed"]

    class WrongShape(Controller):
        name = "wrongshape"
        description = "returns a scalar"

        def __init__(self):
            pass

        def _command(self, t, y):
            return np.zeros(2)

    with pytest.raises(AssertionError, match=r"check 'command returns \(n_runs,\) finite values' failed: "
                       r"ControllerError: .*returned shape \(2,\)"):
        check_controller(WrongShape)


def test_controller_must_be_set_up_first():
    c = ProportionalController(gain=10)
    with pytest.raises(ControllerError, match="set up"):
        c.command(0.0, np.zeros(3))


# ---- specs and settings ----------------------------------------------------------------
@pytest.mark.parametrize("spec, expected", [
    ("proportional:gain=500,mode=naive", ("proportional", {"gain": 500, "mode": "naive"})),
    ("lqr:q_cl=100,r=1e-2", ("lqr", {"q_cl": 100, "r": 0.01})),
    (" LQR ", ("lqr", {})),
    ("x:a=true,b=none,c=-1.5", ("x", {"a": True, "b": None, "c": -1.5})),
])
def test_parse_controller_spec(spec, expected):
    assert parse_controller_spec(spec) == expected


@pytest.mark.parametrize("spec", ["", ":gain=1", "proportional:gain", "proportional:gain=1,gain=2",
                                  "proportional:=3"])
def test_parse_controller_spec_rejects_malformed(spec):
    with pytest.raises(ValueError):
        parse_controller_spec(spec)


def test_make_controller_errors_list_the_valid_choices():
    with pytest.raises(ValueError, match=r"unknown controller 'pid'.*valid: none, optimal, proportional, lqr"):
        make_controller("pid")
    with pytest.raises(ValueError, match=r"unknown setting\(s\) 'gian'.*valid: gain, mode"):
        make_controller("proportional:gian=5")
    with pytest.raises(ValueError, match="gain must be >= 0"):
        make_controller("proportional", gain=-1)
    with pytest.raises(ValueError, match="mode must be one of solved, naive"):
        make_controller("proportional:mode=fast")


@pytest.mark.parametrize("spec, words", [
    ("proportional:gain=true", "gain must be a finite number, got True"),
    ("proportional:gain=yes", "gain must be a finite number, got 'yes'"),
    ("lqr:q_cl=on", "q_cl must be a finite number, got 'on'"),
    ("saturated:gain=false", "gain must be a finite number, got False"),
])
def test_numeric_settings_refuse_booleans_and_words(spec, words, plugin_installed):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reload_plugins()
    with pytest.raises(ValueError, match=words):
        make_controller(spec)


@pytest.mark.parametrize("name", list(BUILTINS))
def test_every_builtin_describes_its_settings(name):
    cls = get_controller(name)
    rows = cls.describe_settings()
    assert [r.name for r in rows] == list(cls.setting_names())
    assert {r.name: r.default for r in rows} == cls.default_settings()
    for r in rows:
        assert r.allowed and r.description, r
    if name == "proportional":
        assert [tuple(r[:4]) for r in rows] == [("gain", 500.0, "rad/s^2 per unit C_L", ">= 0"),
                                                ("mode", "solved", "", "solved, naive")]
    if name == "lqr":
        units = {r.name: r.unit for r in rows}
        assert units["disturbance_timescale"] == "s" and units["q_theta"] == "1/rad^2"


def test_settings_roundtrip_through_spec_and_json():
    c = make_controller("lqr:q_cl=100,r=0.5", disturbance="walk")
    assert c.get_settings()["q_cl"] == 100 and c.get_settings()["disturbance"] == "walk"
    again = make_controller(c.spec())
    assert again.get_settings() == c.get_settings()
    json.dumps(c.get_settings())
    assert make_controller(c) is c
    assert isinstance(make_controller(ProportionalController, gain=3.0), ProportionalController)


def test_cli_unknown_controller_or_setting_exits_2(capsys):
    assert cli.main(["simulate", "--steps", "50", "--controller", "pid"]) == 2
    err = capsys.readouterr().err
    assert "unknown controller 'pid'" in err and "proportional" in err
    assert cli.main(["simulate", "--steps", "50", "--controller", "lqr:qcl=3"]) == 2
    assert "valid: q_cl, q_theta" in capsys.readouterr().err


def test_cli_controllers_lists_descriptions(capsys):
    assert cli.main(["controllers"]) == 0
    out = capsys.readouterr().out
    for name, cls in BUILTINS.items():
        assert f"{name}" in out and cls.description in out


# ---- plugins ---------------------------------------------------------------------------
ENTRY_POINTS = """\
[gustctl.controllers]
saturated = gustctl_demo_plugin:SaturatedProportional
broken = gustctl_demo_plugin.broken:Law
notctl = gustctl_demo_plugin:not_a_controller
lqr = gustctl_demo_plugin:SaturatedProportional
"""


@pytest.fixture
def plugin_installed(tmp_path, monkeypatch):
    """The demo plugin 'installed': its source and a dist-info with entry points on sys.path."""
    dist = tmp_path / "gustctl_demo_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: gustctl-demo-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(ENTRY_POINTS)
    monkeypatch.delenv(DISABLE_ENV, raising=False)
    monkeypatch.syspath_prepend(str(PLUGIN_SRC))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield
    monkeypatch.undo()
    for mod in [m for m in sys.modules if m.startswith("gustctl_demo_plugin")]:
        del sys.modules[mod]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reload_plugins()


def test_plugin_is_found_and_broken_ones_are_reported_by_name(plugin_installed):
    with pytest.warns(PluginLoadWarning) as record:
        errors = reload_plugins()
    messages = " ".join(str(w.message) for w in record)
    assert {"broken", "notctl", "lqr"} <= set(errors)
    assert "warp_core" in errors["broken"] and "'broken'" in messages
    assert "not a gustctl Controller" in errors["notctl"]
    assert "built-in" in errors["lqr"]
    table = available_controllers()
    assert table["saturated"].__name__ == "SaturatedProportional"
    assert table["lqr"] is LQRController                      # a plugin cannot shadow a built-in
    assert set(BUILTINS) <= set(table)
    with pytest.raises(ValueError, match="plugin 'broken' failed to load"):
        get_controller("broken")
    # The plugin passes the public conformance suite and runs through the CLI.
    check_controller(table["saturated"], settings={"gain": 100.0, "limit": 20.0})
    tr = simulate_closed_loop(plant(), "saturated:gain=300,limit=5", n_steps=200)
    assert np.max(np.abs(tr.u)) <= 5.0 + 1e-12
    assert tr.meta["controller"]["settings"] == {"gain": 300, "limit": 5}


def test_cli_lists_plugin_and_its_load_errors(plugin_installed, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reload_plugins()
    assert cli.main(["controllers"]) == 0
    cap = capsys.readouterr()
    assert "saturated" in cap.out and "demo plugin" in cap.out
    assert "broken" in cap.err and "warp_core" in cap.err


def test_env_var_disables_autoload(plugin_installed, monkeypatch):
    monkeypatch.setenv(DISABLE_ENV, "1")
    assert reload_plugins() == {}
    assert "saturated" not in available_controllers()
    assert set(available_controllers()) == set(BUILTINS)


# ---- proportional feedback -------------------------------------------------------------
def test_continuous_proportional_solves_the_added_mass_loop_exactly():
    pl = plant()
    K = 500.0
    tr = simulate_closed_loop(pl, ProportionalController(gain=K), n_steps=400,
                              sensors=Sensors(sample_rate="continuous"))
    assert tr.meta["sensors"]["mode"] == "continuous"
    # u = -K (C_L - C_L,ref) holds with the C_L that contains D u (no lag of one step).
    np.testing.assert_allclose(tr.u, -K * (tr.cl - pl.cl_ref), rtol=1e-10, atol=1e-10)


def test_naive_sampled_law_diverges_and_solved_law_does_not():
    pl = plant()
    K = 20.0                                                  # K D = 1.96 > 1
    sensors = Sensors(sample_rate=200.0)
    with pytest.warns(RuntimeWarning, match="K D = 1.96"):
        naive = ProportionalController(gain=K, mode="naive")
        with pytest.raises(ClosedLoopDiverged, match="diverged at t ="):
            simulate_closed_loop(pl, naive, n_steps=400, sensors=sensors)
    solved = simulate_closed_loop(pl, ProportionalController(gain=K), n_steps=400, sensors=sensors)
    cont = simulate_closed_loop(pl, ProportionalController(gain=K), n_steps=400,
                                sensors=Sensors(sample_rate="continuous"))
    assert np.max(np.abs(solved.cl - cont.cl)) < 5e-3
    # Batch: flagged, not NaN-by-surprise.
    with pytest.warns(RuntimeWarning):
        b = simulate_batch(pl, ProportionalController(gain=K, mode="naive"), 2, n_steps=200,
                           sensors=sensors, on_divergence="flag")
    assert b.diverged.all() and np.isnan(b.cost).all()


@pytest.fixture(scope="module")
def fig8():
    """Paper Fig. 8 case (GR = 0.5, W = 3c): optimum and a gain sweep on one grid."""
    from gustctl.optimal import solve_optimal

    pl = plant(0.5, 3.0)
    grid = time_grid(pl, 600)
    opt = solve_optimal(pl, grid, u_interpolation="previous")   # the held optimum the controller plays
    sweep = gain_sweep(pl, [5, 10, 20, 50, 100, 200, 500, 1000], grid, u_ref=opt.u_steps)
    return pl, grid, opt, sweep


def test_proportional_converges_to_the_optimum_as_gain_grows(fig8):
    pl, grid, opt, sweep = fig8
    assert opt.converged
    assert np.all(np.diff(sweep.lift_rms) < 0)                # lift error shrinks with K
    assert np.all(np.diff(sweep.u_distance) < 0)              # u_K -> u*
    assert sweep.u_distance[0] > 0.2 and sweep.u_distance[-1] < 0.05
    k5 = sweep.converged_gain(0.05)
    assert k5 is not None and k5 <= 500                       # paper: converged for K >= 500
    uncontrolled = simulate(pl, grid=grid)
    assert sweep.lift_rms[-1] < 0.01 * np.sqrt(np.mean(uncontrolled.lift_error ** 2))


def test_optimal_controller_replays_the_optimum_exactly(fig8):
    pl, grid, opt, _ = fig8
    c = make_controller("optimal")
    tr = simulate_closed_loop(pl, c, grid)
    assert tr.meta["sensors"]["mode"] == "open-loop" and tr.meta["controller"]["uses_gust_foreknowledge"]
    assert tr.cost == pytest.approx(opt.trajectory.cost, rel=1e-12)
    np.testing.assert_allclose(tr.u[:-1], opt.u_steps, rtol=0, atol=1e-9)


# ---- LQR with a Kalman estimator -------------------------------------------------------
def test_lqr_regulates_lift_and_rejects_noise_better_than_high_gain_proportional():
    pl = plant(0.5, 3.0)
    n = 3910                                                   # 1 ms steps on the 3.91 s horizon
    grid = time_grid(pl, n, spacing="uniform")
    sensors = Sensors(noise_cl=0.01, noise_theta=1e-4, noise_theta_dot=1e-3, sample_rate=n / pl.horizon[1])
    seeds = 8
    rms = {spec: simulate_batch(pl, spec, seeds, grid, sensors=sensors).lift_rms().mean()
           for spec in ("none", "proportional:gain=500", "lqr")}
    assert rms["lqr"] < rms["none"] / 50
    # Proportional feedback passes the lift-sensor noise on at about its own level ...
    assert 0.7 * 0.01 < rms["proportional:gain=500"] < 1.5 * 0.01
    # ... the Kalman filter with a gust state removes most of it.
    assert rms["lqr"] < rms["proportional:gain=500"] / 3


def test_lqr_design_is_stable_and_its_settings_shape_the_estimator():
    pl = plant()
    grid = time_grid(pl, 200)
    sensors = Sensors(sample_rate=100.0)
    c = LQRController().setup(pl, grid, sensors)
    assert np.all(np.abs(c.closed_loop_poles_) < 1)
    assert c.gain_.shape == (5,) and c.estimator_.x.size == 5            # ramp: [dx, G, G_dot]
    walk = LQRController(disturbance="walk").setup(pl, grid, sensors)
    assert walk.gain_.shape == (4,) and walk.estimator_.x.size == 4      # walk: [dx, G]
    assert np.all(np.abs(walk.closed_loop_poles_) < 1)

    def lift_gain(ctrl):
        """Steady Kalman gain from the lift measurement to the disturbance estimate."""
        ctrl.reset(1)
        for i in range(400):
            ctrl.command(0.01 * i, [[pl.cl_ref, pl.params.theta_ref, 0.0]])
        return abs(ctrl.estimator_.K[-1, 0])

    # A larger gust intensity trusts the lift sensor more: the estimate follows it faster.
    slow, fast = (lift_gain(LQRController(gust_intensity=v).setup(pl, grid, sensors)) for v in (0.01, 1.0))
    assert fast > 1.5 * slow > 0
    # Larger lift weight: a stiffer regulator, larger gain on the pitch error.
    soft, stiff = (abs(LQRController(q_cl=v).setup(pl, grid, sensors).gain_[0]) for v in (1e3, 1e6))
    assert stiff > soft
    with pytest.raises(ValueError, match="sampled"):
        LQRController().setup(pl, time_grid(pl, 200), Sensors(sample_rate="continuous"))
