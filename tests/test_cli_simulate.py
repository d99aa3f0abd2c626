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
    (["--gust-ratio", "abc"], "--gust-ratio"),
    (["--gust", "square"], "--gust"),
    (["--controller", "warp-drive"], "warp-drive"),
])
def test_bad_values_exit_2_with_one_line(argv, words):
    proc = subprocess.run([sys.executable, "-m", "gustctl", "simulate", *argv], capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert words in lines[0]
    assert "Traceback" not in proc.stderr


def test_help_on_every_command():
    from gustctl.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert "simulate" in sub.choices
    for name in sub.choices:
        proc = subprocess.run([sys.executable, "-m", "gustctl", name, "--help"], capture_output=True, text=True)
        assert proc.returncode == 0 and "usage:" in proc.stdout, name
