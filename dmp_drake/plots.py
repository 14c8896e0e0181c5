"""Figures. Plotting lives here, never inside the core classes."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def plot_rollout(log, arm, goal_m, config, path) -> None:
    """Gear vs drive angles over time and the end-effector path of one rollout."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for j, colour in enumerate(("tab:blue", "tab:green")):
        ax1.plot(log.t, log.gear[:, 0, j], "--", color=colour, label=f"gear q{j + 1}")
        ax1.plot(log.t, log.drive[:, 0, j], "-", color=colour, label=f"drive θ{j + 1}")
    ax1.axvline(config.duration_s, color="k", lw=0.8, ls=":")
    ax1.set_xlabel("t [s]")
    ax1.set_ylabel("angle [rad]")
    ax1.legend(fontsize=8)
    ax1.set_title("gear side (DMP) and drive side (links)")
    ee = arm.forward_kinematics(log.drive[:, 0])
    ax2.plot(ee[:, 0], ee[:, 1], "-", label="drive-side end effector")
    ax2.plot(*goal_m, "r+", ms=12, label="target")
    ax2.plot(0, 0, "ko", ms=4)
    ax2.set_aspect("equal")
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.legend(fontsize=8)
    ax2.set_title("end-effector path")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
