"""A third-party-style gustctl controller plugin (used by tests/test_controllers.py).

Its package metadata would declare::

    [project.entry-points."gustctl.controllers"]
    saturated = "gustctl_demo_plugin:SaturatedProportional"
"""

import numpy as np

from gustctl.controllers import Controller


class SaturatedProportional(Controller):
    """Proportional lift feedback whose command saturates at +-limit (sampled only).

    Parameters
    ----------
    gain : float
        ``K`` [rad/s^2 per unit C_L], >= 0.
    limit : float
        Actuator bound on ``|u|`` [rad/s^2], > 0.
    """

    name = "saturated"
    description = "proportional lift feedback with actuator saturation (demo plugin)"

    def __init__(self, *, gain=200.0, limit=50.0):
        if not limit > 0:
            raise ValueError(f"limit must be > 0 rad/s^2, got {limit!r}")
        self.gain = gain
        self.limit = limit

    def _setup(self, plant, grid, sensors):
        self.cl_ref_ = plant.cl_ref

    def _reset(self, n_runs):
        self.u_prev_ = np.zeros(n_runs)

    def _command(self, t, y):
        K, D = self.gain, self.added_mass_gain_
        u = -K * (y[:, 0] - D * self.u_prev_ - self.cl_ref_) / (1.0 + K * D)
        self.u_prev_ = np.clip(u, -self.limit, self.limit)
        return self.u_prev_


not_a_controller = object()
