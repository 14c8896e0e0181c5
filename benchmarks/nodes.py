"""Node count against accuracy: subsets of a trained grid's nodes, mixed plain and residual.

    python benchmarks/nodes.py [--model planar2] [--weights W] [--held-out 1000] [--seed 11]
        [--workers N] [--cases NAME ...] [--extra NAME=PATH ...] [--fit-iterations N]
        --out docs/grid/M_nodes.json

Every node of a grid is trained alone from its warm start (PI2 at that goal and load, the
exploration seeds shared by all nodes, f1 fixed), so a subset of a trained grid's nodes is what
training only that subset gives, at that subset's rollouts: the f1 training plus the per-node
rollouts times the nodes (from the weights' protocol; seconds scaled from the full training's).
Each case is evaluated mixed ``multilinear`` (the paper's eq. 8) and ``residual`` (the static
compensation exact plus the mixed node residuals) on the weights' evaluation grid and on
``--held-out`` goals and loads drawn uniformly over the extent (``--seed``); subsets keep the
full grid's extent, so interior subsets extend linearly to its edges. ``--fit-iterations N``
adds each case's residual nodes fitted together over the contexts between them
(:mod:`dmp_drake.learning.fit`; "residual+fit", its rollouts counted). ``--extra NAME=PATH``
adds separately trained weights (their own mixing and rollouts). Writes the JSON (strict, with
provenance), a Markdown table and a figure beside it (same stem, .md and .png): max error at T
and at T + 1 s against the number of trained nodes.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

from dmp_drake.arm.loading import load_model
from dmp_drake.core.grid import NodeGrid
from dmp_drake.io.files import atomic_write, atomic_write_text, dumps_strict
from dmp_drake.io.provenance import provenance
from dmp_drake.learning.fit import FitSettings, MixtureFit
from dmp_drake.learning.training import PROTOCOLS, Protocol, Trainer
from dmp_drake.learning.weights import TrainedWeights, display_path, load_weights
from dmp_drake.sim.parallel import ParallelEngine
from dmp_drake.studies.reproduce import evaluation_grid, held_out_draws, mixture_batch

#: Subsets per model: node indices per axis (goal axes..., load); None: every node.
CASES = {
    "planar2": {
        "all": None, "x4 y2 L2": [[0, 2, 3, 5], [0, 2], [0, 1]],
        "x3 y3 L2": [[0, 3, 5], [0, 1, 2], [0, 1]], "x3 y2 L2": [[0, 3, 5], [0, 2], [0, 1]],
        "x2 y3 L2": [[0, 5], [0, 1, 2], [0, 1]], "corners (x2 y2 L2)": [[0, 5], [0, 2], [0, 1]],
        "x2 y2 L2, x inside {0.30, 0.45}": [[1, 4], [0, 2], [0, 1]],
        "x6 y1 L2 (y = 0)": [[0, 1, 2, 3, 4, 5], [1], [0, 1]],
        "x3 y1 L2 (y = 0)": [[0, 3, 5], [1], [0, 1]],
        "x2 y2 L1 (0.6 kg)": [[0, 5], [0, 2], [1]],
    },
    "articulated3": {
        "all": None, "x3 y2 z2 L2": [[0, 3, 5], [0, 2], [0, 2], [0, 1]],
        "corners (x2 y2 z2 L2)": [[0, 5], [0, 2], [0, 2], [0, 1]],
        "x2 y2 z2 L2, x inside {0.30, 0.45}": [[1, 4], [0, 2], [0, 2], [0, 1]],
        "x3 y2 z1 L2 (z = 0)": [[0, 3, 5], [0, 2], [1], [0, 1]],
    },
}


#: Figure colour per mixing.
COLOURS = {"multilinear": "C0", "residual": "C3", "residual+fit": "C2"}


def subset(weights: TrainedWeights, idx, mixing: str) -> TrainedWeights:
    """The weights of the nodes ``idx`` (per axis), the full grid's extent kept."""
    g = weights.grid
    idx = [list(range(n)) for n in g.shape] if idx is None else idx
    axes = [tuple(np.asarray(a)[i]) for a, i in zip(g.axes, idx)]
    flat = [int(np.ravel_multi_index(ix, g.shape)) for ix in itertools.product(*idx)]
    grid = NodeGrid(tuple(axes[:-1]), axes[-1], extent=g.extent, mixing=mixing)
    return TrainedWeights(weights.f1, weights.f2[flat], grid, weights.config,
                          dict(weights.metadata), weights.path, weights.arm)


def rollouts_of(weights: TrainedWeights, n_nodes: int) -> tuple[int | None, float | None]:
    """(rollouts, seconds) of training ``n_nodes`` nodes by the weights' protocol: its f1
    stage and n_nodes f2 runs; seconds scaled from the full training by rollouts."""
    meta = weights.metadata
    proto = meta.get("protocol")
    if not isinstance(proto, dict):
        return None, None
    known = {k: v for k, v in proto.items() if k in Protocol.__dataclass_fields__}
    protocol = Protocol(**known) if "name" in known else PROTOCOLS["paper"]
    full = Trainer(protocol, Path("."), arm=weights.arm, grid=weights.grid)
    f1 = full.rollouts("f1")
    per_node = full.rollouts("f2") // weights.grid.n_nodes
    total = f1 + per_node * n_nodes
    seconds = meta.get("training_seconds")
    scale = total / (f1 + per_node * weights.grid.n_nodes)
    return total, None if seconds is None else round(seconds * scale, 1)


def measure(arm, weights, points, workers) -> dict:
    goals, loads, n_grid = points
    with ParallelEngine(workers=workers, arm=arm, config=weights.config, hold_s=1.0) as e:
        out = e.run(mixture_batch(weights, goals, loads))
    part = {"grid": slice(0, n_grid), "held_out": slice(n_grid, None)}
    return {k: dict(max_error_m=float(out.error_m[s].max()),
                    max_hold_error_m=float(out.hold_error_m[s].max()),
                    max_joint_limit_violation_rad=float(out.joint_limit_violation_rad[s].max()),
                    diverged=int((~out.ok[s]).sum()))
            for k, s in part.items()}


def fitted_row(arm, weights, name, idx, points, args) -> dict:
    """The case's residual nodes fitted together over the contexts, measured like the others;
    its rollouts are the case's (estimated) and the fit's (counted)."""
    w = subset(weights, idx, "residual")
    fit = MixtureFit(w, FitSettings(iterations=args.fit_iterations, points=args.fit_points))
    t0 = time.perf_counter()
    with ParallelEngine(workers=args.workers, arm=arm, config=w.config, hold_s=1.0) as e:
        fit.run(e)
    seconds = time.perf_counter() - t0
    fitted = TrainedWeights(w.f1, fit.node_f2(), w.grid, w.config, dict(w.metadata), w.path,
                            arm)
    rollouts, trained_s = rollouts_of(weights, w.grid.n_nodes)
    return dict(case=name, source=display_path(weights.path), nodes=w.grid.n_nodes,
                mixing="residual+fit", training_rollouts=None if rollouts is None else
                rollouts + fit.rollouts, training_seconds=None if trained_s is None else
                trained_s + seconds, estimated=True, fit=fit.record(),
                **measure(arm, fitted, points, args.workers))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="planar2")
    p.add_argument("--weights", default=None, help="the dense grid (default: the shipped)")
    p.add_argument("--held-out", type=int, default=1000)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--cases", nargs="*", default=None, help="names of CASES (default: all)")
    p.add_argument("--mixings", nargs="+", default=["multilinear", "residual"])
    p.add_argument("--extra", nargs="*", default=(), metavar="NAME=PATH")
    p.add_argument("--fit-iterations", type=int, default=0,
                   help="also each case's residual nodes fitted together (learning.fit) with "
                        "this many iterations, mixing 'residual+fit' (default 0: not)")
    p.add_argument("--fit-points", type=int, default=0, help="fit contexts per goal axis")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    arm = load_model(args.model)
    weights = load_weights(args.weights, arm)
    grid = evaluation_grid(weights, arm.evaluation_step_m, arm.evaluation_loads_kg)
    hg, hl = held_out_draws(weights, args.held_out, args.seed)
    points = (np.vstack([grid.goals_m, hg]), np.concatenate([grid.loads_kg, hl]), len(grid))
    rows = []
    for name, idx in CASES[args.model].items():
        if args.cases and name not in args.cases:
            continue
        for mixing in args.mixings:
            w = subset(weights, idx, mixing)
            t0 = time.perf_counter()
            rollouts, seconds = rollouts_of(weights, w.grid.n_nodes)
            rows.append(dict(case=name, source=display_path(weights.path), nodes=w.grid.n_nodes,
                             mixing=mixing, training_rollouts=rollouts,
                             training_seconds=seconds, estimated=True,
                             **measure(arm, w, points, args.workers)))
            print(_line(rows[-1], time.perf_counter() - t0), flush=True)
        if args.fit_iterations:
            rows.append(fitted_row(arm, weights, name, idx, points, args))
            print(_line(rows[-1], 0.0), flush=True)
    for text in args.extra:
        name, _, path = text.partition("=")
        w = load_weights(path, arm)
        rows.append(dict(case=name, source=display_path(w.path), nodes=w.grid.n_nodes,
                         mixing=w.mixing, training_rollouts=w.metadata.get("training_rollouts"),
                         training_seconds=w.metadata.get("training_seconds"), estimated=False,
                         command=w.metadata.get("command"),
                         **measure(arm, w, points, args.workers)))
        print(_line(rows[-1], 0.0), flush=True)
    doc = dict(model=arm.name, weights=display_path(weights.path), evaluation_rollouts=len(grid),
               held_out=args.held_out, seed=args.seed, rows=rows, provenance=provenance())
    out = Path(args.out)
    atomic_write_text(out, dumps_strict(doc, indent=1) + "\n")
    atomic_write_text(out.with_suffix(".md"), table(doc))
    figure(doc, out.with_suffix(".png"))
    return 0


def table(doc: dict) -> str:
    """The rows as a Markdown table (mm; training rollouts and seconds, ~ where estimated)."""
    lines = [f"`{doc['model']}`: max error at T / T + 1 s over the {doc['evaluation_rollouts']:,} "
             f"evaluation rollouts and over {doc['held_out']:,} held-out draws (seed "
             f"{doc['seed']})", "",
             "| nodes used | trained nodes | mixing | grid, mm | held-out, mm | training "
             "rollouts | training s |", "|---|---:|---|---|---|---:|---:|"]
    for r in doc["rows"]:
        g, h = r["grid"], r["held_out"]
        mark = "~" if r["estimated"] else ""
        rollouts = "" if r["training_rollouts"] is None else f"{mark}{r['training_rollouts']:,}"
        seconds = "" if r["training_seconds"] is None else f"{mark}{r['training_seconds']:.0f}"
        lines.append(f"| {r['case']} | {r['nodes']} | {r['mixing']} | "
                     f"{1e3 * g['max_error_m']:.3f} / {1e3 * g['max_hold_error_m']:.3f} | "
                     f"{1e3 * h['max_error_m']:.3f} / {1e3 * h['max_hold_error_m']:.3f} | "
                     f"{rollouts} | {seconds} |")
    return "\n".join(lines) + "\n"


def _line(r, seconds) -> str:
    g, h = r["grid"], r["held_out"]
    return (f"{r['case']:36s} {r['nodes']:4d} {r['mixing']:11s} grid "
            f"{1e3 * g['max_error_m']:.3f}/{1e3 * g['max_hold_error_m']:.3f}  held-out "
            f"{1e3 * h['max_error_m']:.3f}/{1e3 * h['max_hold_error_m']:.3f} mm  rollouts "
            f"{r['training_rollouts']} ({seconds:.0f} s)")


def _scheme(row: dict) -> str:
    """A row's mixing for the figure: "residual+fit" also for separately trained weights
    whose training command fitted them."""
    fitted = row.get("fit") or "--fit-iterations" in (row.get("command") or "")
    return "residual+fit" if fitted and row["mixing"] == "residual" else row["mixing"]


def figure(doc: dict, path: Path) -> None:
    """Max error (over the evaluation grid and the held-out draws) against trained nodes."""
    import matplotlib
    import matplotlib.ticker
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True, constrained_layout=True)
    for ax, (key, label) in zip(axes, (("max_error_m", "at T"),
                                       ("max_hold_error_m", "at T + 1 s"))):
        for mixing, marker in (("multilinear", "o"), ("residual", "s"), ("residual+fit", "^")):
            for part, fill in (("grid", "full"), ("held_out", "none")):
                rows = [r for r in doc["rows"] if _scheme(r) == mixing]
                if not rows:
                    continue
                x = [r["nodes"] for r in rows]
                y = [1e3 * max(r[part][key], 1e-6) for r in rows]
                ax.scatter(x, y, marker=marker, facecolors=None if fill == "full" else "none",
                           edgecolors=COLOURS[mixing], color=COLOURS[mixing],
                           label=f"{mixing}, {part.replace('_', '-')}")
        ax.axhline(0.5, color="k", ls=":", lw=1, label="0.5 mm")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ticks = sorted({r["nodes"] for r in doc["rows"]})
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_xlabel("trained f2 nodes")
        ax.set_title(f"{doc['model']}: max error {label}")
        ax.grid(alpha=0.3, which="both", lw=0.5)
    axes[0].set_ylabel("max error [mm]")
    axes[1].legend(fontsize=7.5, loc="upper right")
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=120))
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
