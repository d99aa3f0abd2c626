"""Extreme and hostile inputs: every one ends with exit 2 (bad input) or 3 (numerical failure),
one line on stderr, no traceback, and nothing that looks like a result."""

import pytest

from gustctl.cli import main

CASES = [
    # (argv, allowed exit statuses)
    (["simulate", "--gust-width", "300", "--steps", "200"], {2, 3}),
    (["simulate", "--gust-width", "3000", "--steps", "200"], {2, 3}),
    (["simulate", "--gust-ratio", "1e300", "--steps", "200"], {2, 3}),
    (["simulate", "--gust-ratio", "-1e12", "--steps", "200"], {2, 3}),
    (["simulate", "--steps", "1000000000"], {2}),
    (["simulate", "--controller", "proportional:gain=1e6", "--pitch-axis", "0.5", "--steps", "200"], {2, 3}),
    (["simulate", "--controller", "proportional:gain=-1e6", "--steps", "200"], {2, 3}),
    (["simulate", "--controller", "proportional:gain=10", "--sample-rate", "1e-12", "--steps", "200"], {2}),
    (["simulate", "--controller", "proportional:gain=10", "--sample-rate", "1e12", "--steps", "200"], {2}),
    (["simulate", "--controller", "lqr:r=0", "--steps", "200"], {2}),
    (["simulate", "--controller", "lqr:q_cl=1e300", "--steps", "200"], {2, 3}),
    (["simulate", "--controller", "lqr", "--noise-cl", "1e300", "--steps", "200"], {2, 3}),
    (["simulate", "--controller", "optimal", "--gust-ratio", "1e6", "--steps", "200"], {3}),
    (["simulate", "--seed", "1e30"], {2}),
    (["optimize", "--gust-ratio", "1e6", "--steps", "200"], {3}),
    (["optimize", "--max-iter", "0", "--steps", "200"], {2}),
]


@pytest.mark.parametrize("argv, statuses", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_extreme_input_is_refused_or_reported_in_one_line(argv, statuses, capsys):
    status = main(argv)
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert status in statuses, (status, captured.err, captured.out[-300:])
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert "internal error" not in lines[0]
