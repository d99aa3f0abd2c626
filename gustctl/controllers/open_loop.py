"""Controllers that do not feed back: ``none`` (no pitching) and the ``optimal`` planner."""

from __future__ import annotations

import numpy as np

from ..errors import NotConverged
from ..validation import check_choice, check_range
from .base import Controller

__all__ = ["NoControl", "OptimalController"]


class NoControl(Controller):
    """The uncontrolled wing: ``u = 0`` (held at the reference pitch)."""

    name = "none"
    description = "no pitching: the uncontrolled wing (u = 0)"
    supports_continuous = True

    @classmethod
    def reads_sensors(cls) -> bool:
        return False

    def __init__(self) -> None:
        pass

    def _command(self, t, y):
        return np.zeros(y.shape[0])

    def _command_continuous(self, t, cl_free, theta, theta_dot):
        return 0.0

    def closed_loop_rate(self):
        return 0.0


class OptimalController(Controller):
    """The optimal pitching manoeuvre of the case, played open loop (``docs/problem.md``, Section IV).

    This is the declared exception to "feedback from measurements only": ``setup`` solves the
    optimal-control problem with the true gust (perfect foreknowledge, as in the paper) for a
    command held over each step of the setup grid (``u_interpolation="previous"``: the plan is
    played with a zero-order hold on that grid, which reproduces this optimum exactly; the
    piecewise-linear optimum of :func:`gustctl.optimal.solve_optimal` is a little lower).
    Measurements are ignored. It is the yardstick the feedback controllers are compared with.
    The plan meets the actuator's constraints (``actuator_``: the bound ``u_max``, the rate limit
    ``u_rate_max`` between successive steps) and is made through its lag (``actuator_tau``), so
    the actuator applies it unchanged; a plan is a schedule, so the delay does not move it.

    Parameters
    ----------
    method : str
        Solver of :func:`gustctl.optimal.solve_optimal`: ``"newton"`` or ``"bryson-ho"``
        (default ``"auto"``: the solver's own default).
    tol : float
        Stopping tolerance, > 0 (default 5e-8, the paper's).
    terminal : {"fixed", "free"}
        Terminal condition (default the paper's fixed one).

    Raises
    ------
    gustctl.errors.NotConverged
        From ``setup``, when the solve does not converge.

    Attributes
    ----------
    result_ : gustctl.optimal.OptimalResult
        The solution found by ``setup``.
    """

    name = "optimal"
    description = "optimal pitching (solved with perfect gust foreknowledge), played open loop"
    open_loop = True
    uses_gust_foreknowledge = True

    def __init__(self, *, method: str = "auto", tol: float = 5e-8, terminal: str = "fixed") -> None:
        self.method = str(method)
        self.tol = check_range("tol", tol, gt=0)
        self.terminal = check_choice("terminal", terminal, ("fixed", "free"))

    def _setup(self, plant, grid, sensors):
        from ..optimal import solve_optimal       # lazy: the OCP machinery is heavy

        act = self.actuator_                       # the one owner of the actuator's constraints
        kwargs = {"tol": self.tol, "u_interpolation": "previous", "terminal": self.terminal,
                  "u_max": act.u_max, "u_rate_max": act.u_rate_max, "actuator_tau": act.actuator_tau}
        if self.method != "auto":
            kwargs["method"] = self.method
        self.result_ = solve_optimal(plant, grid, **kwargs)
        if not self.result_.converged:
            # An unconverged "optimum" is no yardstick: refuse it, as `gustctl optimize` does (exit 3).
            raise NotConverged(f"optimal controller: {self.result_.method} did not converge "
                               f"({self.result_.message}; J = {self.result_.cost:.4g} s)", self.result_)
        self.u_steps_ = np.asarray(self.result_.u, dtype=float)   # one held value per step of ``grid``

    def _plan(self):
        return self.u_steps_

    def _command(self, t, y):
        # The held plan value of the step containing t (so the law also works when sampled).
        g = self.grid_
        k = int(np.clip(np.searchsorted(g.t, t + 1e-12 * (g.t[-1] - g.t[0]), side="right") - 1,
                        0, g.n_steps - 1))
        return np.full(y.shape[0], self.u_steps_[k])
