"""The paper's evaluation (section 3.2, Fig. 3) and ``dmp-drake reproduce``.

Goals resampled every 10 mm over the trained grid (26 x 11 = 286) x 5 loads = 1,430 rollouts,
each with the shared f1 plus the trilinear mixture (x, y, load) of the 8 surrounding nodes' f2.
Per rollout: error at T, hold error at T + 1 s, largest joint-limit violation.
"""

from __future__ import annotations

import csv
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .engine import Batch, Outcome, ParallelEngine
from .weights import TrainedWeights, display_path, load_weights

PAPER_CLAIM_M = 0.010
TARGET_M = 0.002
EVAL_LOADS_KG = (0.300, 0.375, 0.450, 0.525, 0.600)


@dataclass
class EvaluationGrid:
    goals_m: np.ndarray  # (n, 2)
    loads_kg: np.ndarray  # (n,)
    xs: np.ndarray
    ys: np.ndarray
    loads: np.ndarray

    def __len__(self):
        return len(self.goals_m)


def evaluation_grid(weights: TrainedWeights, step_m: float = 0.010,
                    loads_kg=EVAL_LOADS_KG) -> EvaluationGrid:
    """Goals every ``step_m`` over the trained grid (ends included) x ``loads_kg``."""
    g = weights.grid
    if step_m <= 0:
        raise ValueError(f"grid step must be > 0, got {step_m}")
    xs = np.linspace(g.xs[0], g.xs[-1], int(round((g.xs[-1] - g.xs[0]) / step_m)) + 1)
    ys = np.linspace(g.ys[0], g.ys[-1], int(round((g.ys[-1] - g.ys[0]) / step_m)) + 1)
    loads = np.asarray(loads_kg, dtype=float)
    for m in loads:
        if not g.loads_kg[0] - 1e-12 <= m <= g.loads_kg[-1] + 1e-12:
            raise ValueError(f"evaluation load {m} kg is outside the trained range "
                             f"[{g.loads_kg[0]}, {g.loads_kg[-1]}] kg")
    mx, my, ml = np.meshgrid(xs, ys, loads, indexing="ij")
    order = np.lexsort((mx.ravel(), my.ravel(), ml.ravel()))  # by load, then y, then x
    goals = np.stack([mx.ravel(), my.ravel()], axis=1)[order]
    return EvaluationGrid(goals, ml.ravel()[order], xs, ys, loads)


def mixture_batch(weights: TrainedWeights, goals_m, loads_kg) -> Batch:
    """f1 plus the trilinear f2 mixture for each (goal, load), eq. (8)."""
    f2 = np.array([weights.mixed_f2(g, m) for g, m in zip(goals_m, loads_kg)])
    return Batch(goals_m, loads_kg, weights.f1, f2)


def evaluate(weights: TrainedWeights, grid: EvaluationGrid, *, workers=None,
             hold_s: float = 1.0) -> Outcome:
    with ParallelEngine(workers=workers, config=weights.config, hold_s=hold_s) as engine:
        return engine.run(mixture_batch(weights, grid.goals_m, grid.loads_kg))


def summarise(weights: TrainedWeights, grid: EvaluationGrid, out: Outcome) -> dict:
    per_load = []
    for m in grid.loads:
        sel = np.isclose(grid.loads_kg, m)
        e, h = out.error_m[sel], out.hold_error_m[sel]
        per_load.append(dict(load_kg=float(m), rollouts=int(sel.sum()),
                             max_error_m=float(e.max()), mean_error_m=float(e.mean()),
                             p95_error_m=float(np.percentile(e, 95)),
                             max_hold_error_m=float(h.max()),
                             mean_hold_error_m=float(h.mean())))
    worst = int(np.argmax(out.error_m))
    worst_hold = int(np.argmax(out.hold_error_m))
    meta = weights.metadata
    return dict(
        rollouts=len(grid), max_error_m=float(out.error_m.max()),
        mean_error_m=float(out.error_m.mean()),
        max_hold_error_m=float(out.hold_error_m.max()),
        max_joint_limit_violation_rad=float(out.joint_limit_violation_rad.max()),
        diverged=int((~out.ok).sum()),
        worst_goal_m=grid.goals_m[worst].tolist(), worst_load_kg=float(grid.loads_kg[worst]),
        worst_hold_goal_m=grid.goals_m[worst_hold].tolist(),
        worst_hold_load_kg=float(grid.loads_kg[worst_hold]),
        paper_claim_m=PAPER_CLAIM_M, target_m=TARGET_M,
        meets_paper_claim=bool(out.error_m.max() <= PAPER_CLAIM_M),
        meets_target=bool(max(out.error_m.max(), out.hold_error_m.max()) <= TARGET_M
                          and out.joint_limit_violation_rad.max() <= 0.0),
        weights=display_path(weights.path) if weights.path else None,
        protocol=meta.get("protocol", {}).get("name"),
        seed=meta.get("seed"), training_command=meta.get("command"),
        grid_step_m=round(float(grid.xs[1] - grid.xs[0]), 9) if len(grid.xs) > 1 else None,
        loads_kg=grid.loads.tolist(), per_load=per_load)


def write_csv(path: Path, grid: EvaluationGrid, out: Outcome) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["goal_x_m", "goal_y_m", "load_kg", "final_x_m", "final_y_m", "error_m",
                    "hold_x_m", "hold_y_m", "hold_error_m", "joint_limit_violation_rad", "ok"])
        for i in range(len(grid)):
            w.writerow([f"{grid.goals_m[i, 0]:.4f}", f"{grid.goals_m[i, 1]:.4f}",
                        f"{grid.loads_kg[i]:.4f}",
                        *(f"{v:.7f}" for v in out.final_position_m[i]), f"{out.error_m[i]:.7e}",
                        *(f"{v:.7f}" for v in out.hold_position_m[i]),
                        f"{out.hold_error_m[i]:.7e}",
                        f"{out.joint_limit_violation_rad[i]:.3e}", int(out.ok[i])])


def table(summary: dict) -> str:
    lines = ["| load [kg] | rollouts | max error at T [mm] | mean [mm] | p95 [mm] | "
             "max error at T + 1 s [mm] |",
             "|---:|---:|---:|---:|---:|---:|"]
    for r in summary["per_load"]:
        lines.append(f"| {r['load_kg']:.3f} | {r['rollouts']} | {1e3 * r['max_error_m']:.3f} | "
                     f"{1e3 * r['mean_error_m']:.3f} | {1e3 * r['p95_error_m']:.3f} | "
                     f"{1e3 * r['max_hold_error_m']:.3f} |")
    lines.append(f"| **all** | {summary['rollouts']} | **{1e3 * summary['max_error_m']:.3f}** | "
                 f"{1e3 * summary['mean_error_m']:.3f} | | "
                 f"**{1e3 * summary['max_hold_error_m']:.3f}** |")
    return "\n".join(lines)


def report(summary: dict, seconds: float) -> str:
    ok = "meets" if summary["meets_target"] else "does NOT meet"
    return f"""# dmp_drake reproduction of Basa & Schneider, Fig. 3

Weights: `{summary['weights']}` (protocol `{summary['protocol']}`, seed {summary['seed']};
trained by `{summary['training_command']}`).

{summary['rollouts']} rollouts: goals every {1e3 * (summary['grid_step_m'] or 0):.0f} mm over the
trained grid, loads {', '.join(f'{m:.3f}' for m in summary['loads_kg'])} kg; each with f1 plus
the trilinear mixture of the 8 surrounding nodes' f2. Evaluation took {seconds:.1f} s.

{table(summary)}

- Largest error at T: **{1e3 * summary['max_error_m']:.3f} mm** (paper: never above 10 mm;
  target: <= 2 mm), at goal ({summary['worst_goal_m'][0]:.3f}, {summary['worst_goal_m'][1]:.3f}) m,
  load {summary['worst_load_kg']:.3f} kg.
- Largest error at T + 1 s (hold): **{1e3 * summary['max_hold_error_m']:.3f} mm**.
- Largest joint-limit violation: {summary['max_joint_limit_violation_rad']:.2e} rad;
  diverged rollouts: {summary['diverged']}.
- The result {ok} the 2 mm target at T and T + 1 s with no joint-limit violation.

Figures: `error_surfaces.png` (Fig. 3 a-e, one colour scale, training nodes marked),
`hold_error_surfaces.png`, `error_vs_load.png`, `learning_curves.png` (if the weights came with
learning curves).
"""


def reproduce(weights: TrainedWeights, out_dir: Path, *, step_m=0.010, loads_kg=EVAL_LOADS_KG,
              workers=None, quiet=False) -> dict:
    from .plots import plot_error_surfaces, plot_error_vs_load, plot_learning_curves
    out_dir.mkdir(parents=True, exist_ok=True)
    grid = evaluation_grid(weights, step_m, loads_kg)
    t0 = time.perf_counter()
    out = evaluate(weights, grid, workers=workers)
    seconds = time.perf_counter() - t0
    summary = summarise(weights, grid, out)
    summary["evaluation_seconds"] = round(seconds, 2)
    write_csv(out_dir / "rollouts.csv", grid, out)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    plot_error_surfaces(grid, out.error_m, weights.grid, out_dir / "error_surfaces.png",
                        title="distance to target at T")
    plot_error_surfaces(grid, out.hold_error_m, weights.grid, out_dir / "hold_error_surfaces.png",
                        title="distance to target at T + 1 s")
    plot_error_vs_load(grid, out, out_dir / "error_vs_load.png")
    curves_path = weights.path.with_name(weights.path.stem + "_curves.npz") if weights.path else None
    if curves_path is not None and curves_path.exists():
        with np.load(curves_path) as c:
            plot_learning_curves({k: c[k] for k in c.files}, out_dir / "learning_curves.png")
    (out_dir / "report.md").write_text(report(summary, seconds))
    if not quiet:
        print(table(summary))
        print(f"\nmax error at T {1e3 * summary['max_error_m']:.3f} mm, at T + 1 s "
              f"{1e3 * summary['max_hold_error_m']:.3f} mm, largest joint-limit violation "
              f"{summary['max_joint_limit_violation_rad']:.2e} rad ({len(grid)} rollouts in "
              f"{seconds:.1f} s); paper: <= 10 mm, target: <= 2 mm")
        print(f"wrote {out_dir}/: rollouts.csv, summary.json, report.md, error_surfaces.png, "
              f"hold_error_surfaces.png, error_vs_load.png")
    return summary


def add_arguments(p) -> None:
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.add_argument("--weights", metavar="PATH", help="weights .npz (default: shipped weights)")
    p.add_argument("--retrain", action="store_true", help="train first (see --protocol)")
    p.add_argument("--protocol", default="fast", help="training protocol for --retrain")
    p.add_argument("--seed", type=int, default=0, help="training seed for --retrain")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    p.add_argument("--step-mm", type=float, default=10.0, help="goal spacing (default 10 mm)")
    p.add_argument("--loads", type=float, nargs="+", default=list(EVAL_LOADS_KG),
                   metavar="KG", help="evaluation loads (default 0.3 0.375 0.45 0.525 0.6)")


def main(args) -> int:
    out_dir = Path(args.out)
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    if args.retrain:
        import shlex
        from .training import PROTOCOLS, Trainer
        if args.protocol not in PROTOCOLS:
            raise ValueError(f"unknown protocol {args.protocol!r}; choose from {sorted(PROTOCOLS)}")
        command = "dmp-drake " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        weights = Trainer(PROTOCOLS[args.protocol], out_dir / "weights", seed=args.seed,
                          workers=args.workers, command=command).train()
    else:
        weights = load_weights(args.weights)
    reproduce(weights, out_dir, step_m=args.step_mm / 1e3, loads_kg=args.loads,
              workers=args.workers)
    return 0
