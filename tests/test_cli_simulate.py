import json
import subprocess
import sys

import numpy as np
import pytest

from gustctl.cli import main


def test_simulate_prints_summary(capsys):
    assert main(["simulate", "--steps", "200"]) == 0
    out = capsys.readouterr().out
    assert "C_L peak" in out and "J " in out and "theta(tf)" in out


def test_simulate_writes_json(tmp_path):
    path = tmp_path / "out.json"
    assert main(["simulate", "--gust-ratio", "0.5", "--gust-width", "1", "--pitch-axis", "0",
                 "--steps", "300", "--json", str(path)]) == 0
    d = json.loads(path.read_text())
    for key in ("t", "t_star", "u", "theta", "theta_dot", "q", "cl", "alpha_eff"):
        assert len(d[key]) == 301, key
    assert d["cl_ref"] == 0.39 and len(d["terminal_error"]) == 2 and d["cost"] > 0
    assert d["meta"]["params"]["pitch_axis"] == 0.0
    assert d["meta"]["gust"]["gust_ratio"] == 0.5
    assert d["meta"]["gust"]["width_m"] == pytest.approx(0.1)
    assert d["meta"]["case"]["gust_width_chords"] == 1.0
    assert np.isclose(d["t_star"][-1], d["t"][-1] * 0.2 / 0.1)


@pytest.mark.parametrize("argv, words", [
    (["--gust-width", "-1"], "--gust-width must be > 0 chords, got -1"),
    (["--gust-width", "nan"], "--gust-width"),
    (["--steps", "1"], "--steps"),
    (["--steps", "99999999999999999999999"], "--steps"),
    (["--steps", "2.5"], "--steps"),
    (["--gust-ratio", "abc"], "--gust-ratio"),
    (["--pitch-axis", "5"], "--pitch-axis must be >= 0 and <= 1"),
    (["--pitch-axis", "-3"], "--pitch-axis"),
    (["--gust", "square"], "--gust"),
    (["--controller", "warp-drive"], "warp-drive"),
    (["--controller", "proportional:gain=true"], "gain"),
    (["--controller", "proportional:gain=yes"], "gain"),
    (["--noise-cl", "0.01"], "--noise-cl: controller 'none' reads no sensors"),
    (["--controller", "optimal", "--sample-rate", "100"], "--sample-rate: controller 'optimal' reads no"),
    (["--json", "/dev/full"], "--json: cannot write '/dev/full': it is not a regular file"),
    (["--controller", "proportional", "--sample-rate", "fast"], "--sample-rate: must be a number > 0 Hz or 'continuous', got 'fast'"),
    (["--controller", "proportional", "--sample-rate", "0"], "--sample-rate: must be > 0 Hz"),
    (["--controller", "lqr", "--sample-rate", "continuous"], "controller 'lqr' has no continuous mode"),
    (["--controller", "proportional", "--u-max", "0"], "--u-max: must be > 0 rad/s^2, got '0'"),
    (["--controller", "proportional", "--delay-samples", "-1"], "--delay-samples: must be an integer >= 0"),
    (["--controller", "proportional", "--truth", "tau9=1"], "--truth: unknown parameter 'tau9'; valid: tau1, tau2, a1"),
    (["--controller", "proportional", "--truth", "tau1"], "--truth: expected NAME=VALUE"),
    (["--controller", "proportional", "--truth", "tau1=-2"], "--truth: tau1 must be > 0 s"),
    (["--controller", "optimal", "--delay-samples", "2"], "--delay-samples: controller 'optimal' reads no sensors"),
])
def test_bad_values_exit_2_with_one_line(argv, words, capsys):
    assert main(["simulate", *argv]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert words in lines[0]


def test_usage_errors_from_a_subprocess_have_no_traceback():
    proc = subprocess.run([sys.executable, "-m", "gustctl", "simulate", "--gust-width", "-1"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == ["gustctl simulate: error: --gust-width must be > 0 chords, got -1"]


@pytest.mark.parametrize("make", ["folder", "fifo", "under_a_file"])
def test_json_target_that_is_not_a_regular_file_is_refused_and_left_alone(tmp_path, make, capsys):
    import os
    import stat
    target = tmp_path / "out.json"
    if make == "folder":
        target.mkdir()
    elif make == "fifo":
        os.mkfifo(target)
    else:
        (tmp_path / "file").write_text("x")
        target = tmp_path / "file" / "out.json"
    assert main(["simulate", "--steps", "200", "--json", str(target)]) == 2
    assert "--json: cannot write" in capsys.readouterr().err
    if make == "fifo":
        assert stat.S_ISFIFO(os.stat(target).st_mode)
    if make == "folder":
        assert target.is_dir()


def test_json_through_a_symlink_keeps_the_link(tmp_path):
    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    assert main(["simulate", "--steps", "200", "--json", str(link)]) == 0
    assert link.is_symlink()
    assert json.loads(real.read_text())["cost"] > 0


def test_every_help_states_the_exit_codes():
    from gustctl.cli import EXIT_CODES, build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, command in sub.choices.items():
        text = " ".join(command.format_help().split())
        for status in EXIT_CODES:
            assert f"{status} " in text.split("exit status:")[1], (name, status)


def test_help_on_every_command(capsys):
    from gustctl.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert {"simulate", "optimize", "controllers", "run", "report"} <= set(sub.choices)
    for name in sub.choices:
        assert main([name, "--help"]) == 0, name
        out = capsys.readouterr().out
        assert out.startswith(f"usage: gustctl {name}") and "(default: None)" not in out, name
    proc = subprocess.run([sys.executable, "-m", "gustctl", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "usage: gustctl" in proc.stdout       # the console entry point itself
