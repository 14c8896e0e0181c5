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


def plot_learning_curves(curves: dict, path) -> None:
    """PI2 learning curves: noise-free error at T per update, f1 trials and f2 nodes."""
    panels = [k for k in ("f1", "f2") if k in curves]
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), squeeze=False)
    for ax, key in zip(axes[0], panels):
        c = np.asarray(curves[key])  # (runs, updates + 1, 3): cost, error_T, hold_error
        # f1: its cost (mean over the training cases, mm-equivalent); f2: the node's error at T
        values = c[:, :, 0] if key == "f1" else 1e3 * c[:, :, 1]
        for run in values:
            ax.semilogy(run, lw=0.8, alpha=0.6)
        ax.semilogy(np.median(values, axis=0), "k", lw=2, label="median")
        if key == "f2":
            ax.axhline(2.0, color="r", ls="--", lw=1, label="2 mm target")
        ax.set_xlabel("PI2 update")
        ax.set_ylabel("cost: mean over training cases [mm]" if key == "f1" else "error at T [mm]")
        ax.set_title("f1 trials (noise-free cost)" if key == "f1"
                     else "f2 grid nodes (best trial each)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_error_surfaces(grid, error_m, node_grid, path, *, title: str) -> None:
    """Paper Fig. 3 a-e: one panel per load, one shared colour scale, training nodes marked."""
    loads = grid.loads
    fig, axes = plt.subplots(1, len(loads), figsize=(3.3 * len(loads) + 1.2, 3.4),
                             squeeze=False, constrained_layout=True)
    e_mm = 1e3 * np.asarray(error_m)
    vmax = max(float(np.nanmax(e_mm)), 1e-6)
    extent = (grid.xs[0] - 0.005, grid.xs[-1] + 0.005, grid.ys[0] - 0.005, grid.ys[-1] + 0.005)
    im = None
    for ax, m in zip(axes[0], loads):
        sel = np.isclose(grid.loads_kg, m)
        g, e = grid.goals_m[sel], e_mm[sel]
        surface = np.full((len(grid.ys), len(grid.xs)), np.nan)
        ix = np.rint((g[:, 0] - grid.xs[0]) / max(grid.xs[1] - grid.xs[0], 1e-12)).astype(int) \
            if len(grid.xs) > 1 else np.zeros(len(g), int)
        iy = np.rint((g[:, 1] - grid.ys[0]) / max(grid.ys[1] - grid.ys[0], 1e-12)).astype(int) \
            if len(grid.ys) > 1 else np.zeros(len(g), int)
        surface[iy, ix] = e
        im = ax.imshow(surface, origin="lower", extent=extent, vmin=0, vmax=vmax,
                       cmap="viridis", aspect="auto")
        nodes = node_grid.nodes()
        trained = np.isclose(nodes[:, 2], m)
        if trained.any():
            ax.plot(nodes[trained, 0], nodes[trained, 1], "w+", ms=7, mew=1.4)
        else:
            ax.plot(nodes[:, 0], nodes[:, 1], "w.", ms=4)
        ax.set_title(f"{m:.3f} kg{' (trained)' if trained.any() else ''}: max {e.max():.2f} mm",
                     fontsize=9)
        ax.set_xlabel("goal x [m]")
    axes[0][0].set_ylabel("goal y [m]")
    fig.colorbar(im, ax=axes[0].tolist(), label=f"{title} [mm]", shrink=0.9)
    fig.suptitle(f"{title}, one colour scale; + trained nodes, . nodes of the other loads",
                 fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_error_vs_load(grid, out, path) -> None:
    """Max, p95 and mean error at T and at T + 1 s against the load."""
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    loads = grid.loads
    for values, style, label in ((out.error_m, "-", "at T"), (out.hold_error_m, "--", "at T + 1 s")):
        mx = [1e3 * values[np.isclose(grid.loads_kg, m)].max() for m in loads]
        mean = [1e3 * values[np.isclose(grid.loads_kg, m)].mean() for m in loads]
        ax.plot(loads, mx, "o" + style, color="tab:red", label=f"max {label}")
        ax.plot(loads, mean, "s" + style, color="tab:blue", label=f"mean {label}")
    ax.axhline(10.0, color="grey", ls=":", label="paper: never above 10 mm")
    ax.axhline(2.0, color="k", ls=":", label="target 2 mm")
    ax.set_yscale("log")
    ax.set_xlabel("load [kg]")
    ax.set_ylabel("distance to target [mm]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
