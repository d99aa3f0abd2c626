"""Sensor noise: LQR with a Kalman estimator against high-gain proportional feedback and no control.

GR = 0.5, W = 3c, x_C = c/4. Lift sampled at 1 kHz on a uniform 1 ms grid, Gaussian noise on C_L
(levels below) and on the encoders (1e-4 rad, 1e-3 rad/s); 50 seeds per level, run as one
vectorised batch per controller. Proportional feedback passes lift-sensor noise on to the lift at
about its own level (through the added-mass term, whatever K); the Kalman filter with a
gust-disturbance state filters it. Run from the repository root:
``python studies/noise_lqr_vs_proportional.py``; writes
``reports/figures/noise_lqr_vs_proportional.png``.
"""

from __future__ import annotations

import numpy as np
from _optimal_common import case_plant, decorate, plt, save, time_grid

from gustctl.closedloop import Sensors, simulate_batch

NOISE_LEVELS = (0.0, 0.0025, 0.005, 0.01, 0.02, 0.04)
CONTROLLERS = {"none": "uncontrolled", "proportional:gain=500": "proportional K = 500",
               "lqr": "LQR + Kalman (gust state)"}
COLORS = {"none": "0.5", "proportional:gain=500": "C0", "lqr": "C1"}
SEEDS = 50
STEPS = 3910                     # 1 ms steps on the 3.91 s horizon


def main() -> None:
    pl = case_plant(0.5, 3.0)
    grid = time_grid(pl, STEPS, spacing="uniform")
    rate = STEPS / pl.horizon[1]
    rms = {spec: [] for spec in CONTROLLERS}
    examples = {}
    for sigma in NOISE_LEVELS:
        sensors = Sensors(noise_cl=sigma, noise_theta=1e-4, noise_theta_dot=1e-3, sample_rate=rate)
        for spec in CONTROLLERS:
            b = simulate_batch(pl, spec, SEEDS, grid, sensors=sensors)
            rms[spec].append(b.lift_rms())
            if sigma == 0.01:
                examples[spec] = b
    print(f"lift-error RMS, mean over {SEEDS} seeds, sample rate {rate:.0f} Hz")
    print(f"{'sigma_CL':>9} " + " ".join(f"{CONTROLLERS[s]:>28}" for s in CONTROLLERS) + "  P/LQR")
    for i, sigma in enumerate(NOISE_LEVELS):
        vals = [float(np.mean(rms[s][i])) for s in CONTROLLERS]
        print(f"{sigma:9.4f} " + " ".join(f"{v:28.4e}" for v in vals) + f"  {vals[1] / vals[2]:5.2f}")

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.6))
    for spec, label in CONTROLLERS.items():
        if spec == "none":
            continue
        b = examples[spec]
        ax1.plot(b.t_star, b.cl[0], lw=0.8, color=COLORS[spec], label=label)
    ax1.plot(examples["none"].t_star, examples["none"].cl[0], color="0.5", lw=1.0, label="uncontrolled")
    decorate(ax1, 3.0, "C_L [-]")
    ax1.set_ylim(pl.cl_ref - 0.08, pl.cl_ref + 0.08)
    ax1.set_title("one run, sigma_CL = 0.01 (uncontrolled peak is off scale)", fontsize=10)
    ax1.legend(fontsize=8)
    for spec, label in CONTROLLERS.items():
        m = np.array([np.mean(r) for r in rms[spec]])
        s = np.array([np.std(r) for r in rms[spec]])
        ax2.errorbar(np.array(NOISE_LEVELS) + 1e-4, m, yerr=s, marker="o", capsize=3, color=COLORS[spec],
                     label=label)
    ax2.plot(NOISE_LEVELS[1:], NOISE_LEVELS[1:], "k:", lw=0.8, label="RMS = sigma_CL")
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel("lift-sensor noise sigma_CL [-] (0 plotted at 1e-4)")
    ax2.set_ylabel("RMS of C_L - C_L,ref over the horizon [-]")
    ax2.grid(alpha=0.3, which="both")
    ax2.legend(fontsize=8)
    ax2.set_title(f"GR 0.5, W 3c, {rate:.0f} Hz sampling, {SEEDS} seeds", fontsize=10)
    save(fig, "noise_lqr_vs_proportional.png")


if __name__ == "__main__":
    main()
