"""``dmp-drake``'s commands and their options (the parser as a table, one function a command)."""

from __future__ import annotations

from .args import (MAX_BENCH_ROLLOUTS, MAX_HOLD_S, MAX_NAIVE_ROLLOUTS, MAX_SEED, MAX_TRIALS,
                   MAX_UPDATES, Parser, add_encoders, add_json, add_model, add_online,
                   add_plant_scales, add_scheduler, add_weights, add_workers, bounded_float,
                   bounded_int, command, finite)

DESCRIPTION = ("Dynamic movement primitives with a second, gravity-compensating forcing term f2 "
               "on a passive compliant (series-elastic) arm, simulated in Drake.")


def build_parser() -> Parser:
    from .. import __version__
    p = Parser(prog="dmp-drake", description=DESCRIPTION)
    p.add_argument("--version", action="version", version=f"dmp-drake {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in (_reproduce, _evaluate, _train, _bench, _robustness, _compliance):
        add(sub)
    return p


def add_mixing(p, help_text: str, default=None) -> None:
    from ..core.grid import MIXINGS
    p.add_argument("--mixing", choices=MIXINGS, default=default, help=help_text)


def add_grid(p) -> None:
    p.add_argument("--grid", action="append", default=None, metavar="AXIS=V,V,...",
                   help="train these nodes on an axis instead of the model's (AXIS: a task "
                        "axis x, y, z or loads; values in m or kg, strictly increasing, inside "
                        "the extent; repeat per axis)")
    p.add_argument("--extent", action="append", default=None, metavar="AXIS=LO,HI",
                   help="the interval an axis' nodes serve (default: the model's grid extent); "
                        "beyond the outer nodes f2 extends linearly")


def _reproduce(sub) -> None:
    rp = command(sub, "reproduce", "the paper's evaluation on the model's evaluation grid (for "
                 "planar2 1,430 rollouts): error surfaces, every rollout, summary, report")
    add_model(rp)
    rp.add_argument("--out", default="results",
                    help="output folder, replaced whole at the end, never mixed with an older set")
    add_weights(rp)
    rp.add_argument("--retrain", action="store_true",
                    help="train first (into OUT/weights), see --protocol, --seed, --optimizer")
    rp.add_argument("--protocol", choices=("fast", "paper"), default=None,
                    help="training protocol, with --retrain only (default there: fast)")
    rp.add_argument("--seed", type=bounded_int(0, MAX_SEED), default=None,
                    help="training seed, with --retrain only (default there: 0)")
    rp.add_argument("--optimizer", choices=("pi2", "pibb", "cmaes"), default=None,
                    help="training optimiser, with --retrain only (default there: pi2)")
    add_workers(rp)
    add_scheduler(rp)
    rp.add_argument("--verify", type=bounded_int(0, 1000), default=None, metavar="K",
                    help="re-run the worst K rollouts (by error at T and at T + 1 s) on the "
                         "continuous, tight-tolerance reference and report both (0: skip; "
                         "default 20; not with --unknown-load or --adapt)")
    rp.add_argument("--step-mm", type=bounded_float(0.0, 1e6, lo_open=True), default=None,
                    help="goal spacing in mm, dividing the node spacing (default: the model's)")
    rp.add_argument("--loads", type=bounded_float(0.0, 100.0, lo_open=True), nargs="+",
                    default=None, metavar="KG",
                    help="evaluation loads, distinct, inside the trained range (default: the "
                         "model's)")
    rp.add_argument("--held-out", type=bounded_int(0, 100_000), default=0, metavar="N",
                    help="also run N goals and loads drawn uniformly over the grid's extent "
                         "(held_out.csv; their worst verified too)")
    rp.add_argument("--held-out-seed", type=bounded_int(0, MAX_SEED), default=7, metavar="S",
                    help="seed of the held-out draws")
    add_mixing(rp, "evaluate the weights mixed by this scheme instead of their own "
                   "(multilinear: the node f2, eq. 8; residual: the static compensation exact "
                   "plus the mixed node residuals)")
    add_plant_scales(rp)
    add_online(rp)


def _evaluate(sub) -> None:
    ev = command(sub, "evaluate", "one rollout to an end-effector goal with a load",
                 required=[("--goal", "goal"), ("--load", "load")])
    add_model(ev)
    ev.add_argument("--goal", nargs="+", type=finite, metavar="X",
                    help="end-effector target in m, one number per task axis of the model "
                         "(planar2: X Y; articulated3: X Y Z); required")
    ev.add_argument("--load", type=bounded_float(0.0, 100.0, lo_open=True), metavar="KG",
                    help="point load, kg (> 0); required")
    add_weights(ev)
    ev.add_argument("--no-f2", action="store_true",
                    help="f2 = 0: the uncompensated sag (runs without trained weights too)")
    ev.add_argument("--hold", type=bounded_float(0.0, MAX_HOLD_S), default=1.0, metavar="S",
                    help=f"seconds after T at which the hold error is measured, 0..{MAX_HOLD_S:g}")
    ev.add_argument("--extrapolate", action="store_true",
                    help="allow goals and loads outside the trained grid (f2 extrapolated)")
    add_plant_scales(ev)
    add_online(ev)
    ev.add_argument("--load-prior", type=bounded_float(0.0, 100.0, lo_open=True), metavar="KG",
                    help="the estimator's prior (default: the middle of the trained loads)")
    ev.add_argument("--switch-goal", nargs="+", type=finite, metavar="X",
                    help="change the goal to this one while the arm moves (errors are then "
                         "measured to it); needs --switch-at")
    ev.add_argument("--switch-at", type=bounded_float(0.0, 3600.0), metavar="S",
                    help="time of the goal switch, s")
    ev.add_argument("--seed", type=bounded_int(0, MAX_SEED), default=0,
                    help="seed of the encoder noise")
    add_json(ev)
    ev.add_argument("--plot", metavar="PNG", help="also save the trajectories as a figure")
    ev.add_argument("--meshcat", action="store_true",
                    help="also replay the rollout in Meshcat on 127.0.0.1 (prints the URL; waits "
                         "for Enter on a terminal, else serves for --meshcat-seconds)")
    ev.add_argument("--meshcat-seconds", type=bounded_float(0.0, 3600.0), default=None,
                    metavar="S", help="with --meshcat and no terminal, keep the Meshcat server "
                                      "up this long (default 60)")
    ev.add_argument("--html", metavar="FILE",
                    help="write the Meshcat recording as a standalone HTML file (opens without "
                         "a server)")
    ev.add_argument("--still", action="store_true",
                    help="with --html: the file opens on the last frame instead of playing")


def _train(sub) -> None:
    tr = command(sub, "train", "learn f1 and the f2 grid with PI2 (or PI^BB, CMA-ES)")
    add_model(tr)
    tr.add_argument("--protocol", choices=("fast", "paper"), default="fast",
                    help="fast (2 f1 trials, 1 f2 trial per node), or paper: 20 trials x 100 "
                         "updates for f1 and each f2")
    tr.add_argument("--only", choices=("all", "f1", "f2", "fit"), default="all",
                    help="train f1, the f2 grid (needs --f1-from), both, or only fit the nodes "
                         "of --f2-from over the contexts (needs --fit-iterations)")
    tr.add_argument("--f1-from", metavar="PATH", help="take f1 from these weights (for --only f2)")
    tr.add_argument("--f1-from-demo", metavar="CSV",
                    help="start f1 from weights fitted to a demonstration: a CSV with header "
                         "t_s,<joint names> of drive-side joint angles (Ijspeert et al. 2013)")
    tr.add_argument("--seed", type=bounded_int(0, MAX_SEED), default=0,
                    help="seed of all exploration noise")
    add_workers(tr)
    add_scheduler(tr)
    tr.add_argument("--out", default="weights",
                    help="output folder (one training at a time; never the package's models/ "
                         "unless --force)")
    tr.add_argument("--name", help="weights file stem (default: PROTOCOL_grid)")
    tr.add_argument("--resume", action="store_true",
                    help="continue from the checkpoint in --out (must exist and match)")
    tr.add_argument("--restart", action="store_true",
                    help="discard an unfinished checkpoint in --out and start over")
    tr.add_argument("--checkpoint-every", type=bounded_float(0.0, 3600.0), default=30.0,
                    metavar="S", help="seconds between checkpoints within a stage (also at the "
                                      "end of each stage and on Ctrl-C; 0: after every update)")
    tr.add_argument("--force", action="store_true",
                    help="overwrite finished weights in --out, or write into models/weights")
    for what, hi in (("f1-trials", MAX_TRIALS), ("f1-updates", MAX_UPDATES),
                     ("f2-trials", MAX_TRIALS), ("f2-updates", MAX_UPDATES)):
        tr.add_argument(f"--{what}", type=bounded_int(1, hi), metavar="N",
                        help=f"override the protocol's {what.replace('-', ' ')} (1..{hi})")
    tr.add_argument("--fit-iterations", type=bounded_int(0, 100), default=0, metavar="N",
                    help="after the f2 grid, N Gauss-Newton iterations fitting every node's "
                         "residual together so that the mixture reaches the target at contexts "
                         "between the nodes (docs/grid.md; default 0: no fit)")
    tr.add_argument("--fit-points", type=bounded_int(2, 41), metavar="N",
                    help="contexts per goal axis, evenly over the extent (default: 2 n + 1 "
                         "for an axis of n nodes)")
    tr.add_argument("--fit-loads", type=bounded_int(2, 41), metavar="N",
                    help="contexts over the load range (default 3)")
    tr.add_argument("--f2-from", metavar="PATH",
                    help="with --only fit: the weights whose f1, grid, DMP configuration and "
                         "nodes are fitted (default --name: their stem + _fit)")
    tr.add_argument("--optimizer", choices=("pi2", "pibb", "cmaes"), default="pi2",
                    help="the black-box optimiser of every run (pibb: total cost only; cmaes: "
                         "the cma package, ask/tell over the engine's batches)")
    tr.add_argument("--episodic", action="store_true", help="the same as --optimizer pibb")
    add_mixing(tr, "how the weights mix f2 between nodes (recorded in them): residual, the "
                   "static compensation exact plus the mixed node residuals (default; with "
                   "--only fit: the mixing of --f2-from), or multilinear, the paper's mixture "
                   "of the node f2")
    add_grid(tr)
    add_json(tr, "print one strict JSON object (the weights file, protocol, seed, errors) "
                 "instead of the text")


def _bench(sub) -> None:
    be = command(sub, "bench", "rollout throughput: the naive pydrake way against the engine")
    add_model(be)
    add_json(be)
    add_workers(be)
    add_scheduler(be)
    add_weights(be)
    be.add_argument("--naive", type=bounded_int(1, MAX_NAIVE_ROLLOUTS), default=8,
                    help="rollouts for the naive way")
    be.add_argument("--engine", type=bounded_int(1, MAX_BENCH_ROLLOUTS), default=2000,
                    help="rollouts for the engine")
    be.add_argument("--seed", type=bounded_int(0, MAX_SEED), default=0,
                    help="seed of the random goals and loads")
    be.add_argument("--rounds", type=bounded_int(1, 20), default=3,
                    help="timed rounds of the engines, interleaved (best of them, and each "
                         "round's ratios)")
    be.add_argument("--pairs", type=bounded_int(1, 100), default=15,
                    help="rounds of the paired timing of the online estimator against the "
                         "DMP systems in the loop (one bank each, back to back per worker)")
    be.add_argument("--training", action="store_true",
                    help="instead: training against the engine on the same rollouts")
    be.add_argument("--updates", type=bounded_int(1, 100), default=None,
                    help="with --training: updates per stage (default 3)")
    be.add_argument("--protocol", choices=("paper", "fast"), default=None,
                    help="with --training: the protocol trained (default paper)")


def _robustness(sub) -> None:
    ro = command(sub, "robustness", "error against spring, damper and load errors of the plant")
    add_model(ro)
    add_weights(ro)
    add_json(ro, "print the sweep as strict JSON")
    ro.add_argument("--out", default="results/robustness",
                    help="folder for robustness.json and robustness.png")
    ro.add_argument("--goals", type=bounded_int(1, 100), default=5,
                    help="goals (the grid's corners first, then random interior ones)")
    ro.add_argument("--seed", type=bounded_int(0, MAX_SEED), default=0,
                    help="seed of the interior goals")
    ro.add_argument("--unknown-load", action="store_true",
                    help="the online controller, the load hidden and estimated (a load error is "
                         "then the estimator's prior against the true load)")
    ro.add_argument("--adapt", action="store_true",
                    help="the online controller with self-calibration (the plant identified)")
    add_encoders(ro, "--unknown-load or --adapt")
    add_workers(ro)


def _compliance(sub) -> None:
    co = command(sub, "compliance", "collision study: the passive springs against a stiff servo "
                 "and active compliance at 100 Hz - 1 kHz (Drake contact): stability map, "
                 "ISO/TS 15066 safe speed, contact-model checks")
    add_model(co)
    add_weights(co)
    add_json(co, "print compliance.json to stdout")
    co.add_argument("--out", default=None,
                    help="folder for compliance.json, the figures, the passive arm's weights "
                         "per movement duration (weights/) and the finished runs (.runs/, "
                         "a rerun resumes from them); unset: results/compliance/MODEL")
    from ..studies.compliance import PARTS
    co.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS),
                    help="what to run besides the controller table (always run)")
    co.add_argument("--no-convergence", action="store_true",
                    help="skip the refined-step and hydroelastic re-runs (the convergence and "
                         "hydroelastic parts)")
    add_workers(co)
