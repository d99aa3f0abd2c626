"""Proportional output feedback of lift, ``u = -K (C_L - C_L,ref)`` (paper Eq. 28)."""

from __future__ import annotations

import warnings

import numpy as np

from ..validation import check_choice, check_range
from .base import Controller

__all__ = ["ProportionalController"]

_MODES = ("solved", "naive")


class ProportionalController(Controller):
    """Proportional output feedback of the lift coefficient (paper Eq. 28).

    ``u = -K (C_L - C_L,ref)``, with ``C_L`` measured. Wherever the pitch axis is off mid-chord
    the lift contains the added-mass term ``D u`` (``D = -pi a b^2/U^2``, docs/problem.md, last section),
    so the law is an algebraic loop in ``u``:

    * continuous, noise-free mode: solved exactly, ``u = -K (C_L,free - C_L,ref) / (1 + K D)``
      with ``C_L,free = C_L - D u`` (the lift is affine in ``u`` at a given state, and
      ``alpha_eff`` does not depend on ``u``);
    * sampled, ``mode="solved"`` (default): the measurement is taken while the previous command
      ``u_{k-1}`` is held, so ``u_k = -K (C_L,meas,k - D u_{k-1} - C_L,ref) / (1 + K D)``,
      which behaves like the continuous law. ``u_{k-1}`` is the command the actuator *applied*
      (``u_applied_``: delayed by ``delay_samples``, rate-limited, saturated at ``u_max``), the one
      whose added mass is in the measured lift. With an actuator lag the added mass feels the
      lag's output ``a_k`` (``a_applied_``) in its place: ``u_k = -K (C_L,meas,k - D a_k -
      C_L,ref) / (1 + K D)``, the same law, which tends to the lag-free one as the lag vanishes;
    * sampled, ``mode="naive"``: ``u_k = -K (C_L,meas,k - C_L,ref)``, what a naive experiment
      does. It feeds back ``-K D u_{k-1}`` and diverges once ``K D > 1`` (K above ~10 for the
      preset at quarter chord); ``setup`` warns and the simulator raises
      :class:`~gustctl.controllers.base.ClosedLoopDiverged` when it happens.

    Parameters
    ----------
    gain : float
        ``K`` [rad/s^2 per unit C_L], >= 0. Default 500 (the paper's Fig. 8 converges from
        about there).
    mode : {"solved", "naive"}
        Sampled law (the continuous law is always the exact solution).

    Attributes
    ----------
    effective_gain_ : float
        ``K / (1 + K D)`` [rad/s^2], the gain on ``C_L,free`` of the solved law.
    """

    name = "proportional"
    description = "proportional lift feedback u = -K (C_L - C_L,ref) (paper Eq. 28), added-mass loop solved"
    supports_continuous = True

    def __init__(self, *, gain: float = 500.0, mode: str = "solved") -> None:
        self.gain = check_range("gain", gain, ge=0, unit="rad/s^2")
        self.mode = check_choice("mode", mode, _MODES)

    def _setup(self, plant, grid, sensors):
        K, D = self.gain, self.added_mass_gain_
        if 1.0 + K * D <= 0.0:
            raise ValueError(f"gain {K:g} makes 1 + K D = {1 + K * D:g} <= 0 (D = {D:g} s^2/rad)")
        self.cl_ref_ = float(plant.cl_ref)
        self.effective_gain_ = K / (1.0 + K * D)
        self.loop_gain_ = K * D
        if self.mode == "naive" and not sensors.continuous and abs(K * D) > 1.0:
            warnings.warn(f"proportional:mode=naive with K D = {K * D:.3g} > 1: the sampled "
                          "added-mass loop diverges (use mode=solved)", RuntimeWarning, stacklevel=3)

    def _command(self, t, y):
        K, D, ref = self.gain, self.added_mass_gain_, self.cl_ref_
        if self.mode == "naive":
            return -K * (y[:, 0] - ref)
        # The lift was measured with the applied acceleration a_applied_ (the actuator line's).
        return -K * (y[:, 0] - D * self.a_applied_ - ref) / (1.0 + K * D)

    def _command_continuous(self, t, cl_free, theta, theta_dot):
        return -self.effective_gain_ * (cl_free - self.cl_ref_)

    def closed_loop_rate(self) -> float:
        """Largest |eigenvalue| [1/s] of the linearised continuous closed loop, times 1.5.

        The factor covers the variation of the lift slope along a gust encounter.
        """
        A, B, C, _ = self.plant_.linear_matrices()
        A_cl = A - self.effective_gain_ * np.outer(B[:, 0], C[0])
        return 1.5 * float(np.max(np.abs(np.linalg.eigvals(A_cl))))
