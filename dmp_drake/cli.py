"""``dmp-drake``: reproduce, train, evaluate, bench (SPEC section 4)."""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np


class UsageError(Exception):
    """Bad input from the command line: printed as one line, exit status 2."""


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dmp-drake",
        description="DMPs with a gravity-compensating f2 on a passive compliant arm (Drake).")
    sub = p.add_subparsers(dest="command", required=True)

    ev = sub.add_parser("evaluate", help="one rollout to a Cartesian goal with a load")
    ev.add_argument("--goal", nargs=2, type=_finite, metavar=("X", "Y"), required=True,
                    help="end-effector target in m (x forward, y up, origin at joint 1)")
    ev.add_argument("--load", type=_finite, metavar="KG", required=True, help="point load, kg")
    ev.add_argument("--weights", metavar="PATH", help="weights .npz (default: shipped weights)")
    ev.add_argument("--no-f2", action="store_true", help="f2 = 0: shows the uncompensated sag")
    ev.add_argument("--hold", type=_finite, default=1.0, metavar="S",
                    help="seconds after T at which the hold error is measured (default 1)")
    ev.add_argument("--extrapolate", action="store_true",
                    help="allow goals/loads outside the trained grid (f2 extrapolated)")
    ev.add_argument("--json", action="store_true", help="print one JSON object")
    ev.add_argument("--plot", metavar="PNG", help="also save the trajectories as a figure")
    ev.add_argument("--meshcat", action="store_true",
                    help="also animate the rollout in Meshcat (prints the URL; waits for Enter "
                         "when run from a terminal)")

    from . import training, evaluation, bench  # noqa: F401  (their parsers)
    training.add_arguments(sub.add_parser("train", help="learn f1 and the f2 grid with PI2"))
    evaluation.add_arguments(sub.add_parser(
        "reproduce", help="the paper's evaluation: 1,430 rollouts, Fig. 3, summary"))
    bench.add_arguments(sub.add_parser("bench", help="rollout throughput: naive vs engine"))
    return p


def cmd_evaluate(args) -> int:
    from .arm import load_arm_model
    from .engine import Batch, RolloutEngine
    from .config import DmpConfig
    from .mixing import PAPER_GRID
    from .weights import default_weights_path, display_path, load_weights

    arm = load_arm_model()
    goal = np.array(args.goal)
    if args.load <= 0:
        raise UsageError(f"load must be > 0 kg, got {args.load}")
    if args.hold < 0:
        raise UsageError(f"hold must be >= 0 s, got {args.hold}")
    arm.inverse_kinematics(goal)  # unreachable or past a limit: a clear error
    weights = None
    if args.weights or default_weights_path().exists():
        weights = load_weights(args.weights)
    grid = weights.grid if weights is not None else PAPER_GRID
    if not args.extrapolate:
        grid.coefficients(goal[0], goal[1], args.load)  # outside the grid: a clear error
    if weights is None:
        config = DmpConfig()
        f1 = np.zeros((2, config.n_f1))
        f2 = np.zeros((2, config.n_f2))
        source = "none (f1 = f2 = 0: no trained weights shipped yet)"
    else:
        config = weights.config
        f1 = weights.f1
        f2 = weights.mixed_f2(goal, args.load, extrapolate=True)
        source = display_path(weights.path)
    if args.no_f2:
        f2 = np.zeros_like(f2)
    engine = RolloutEngine(bank_size=1, config=config, hold_s=args.hold)
    batch = Batch(goal[None], args.load, f1, f2)
    out = engine.run(batch)
    result = dict(
        goal_m=goal.tolist(), load_kg=args.load, weights=source, f2=not args.no_f2,
        final_position_m=out.final_position_m[0].tolist(), error_m=float(out.error_m[0]),
        hold_s=args.hold, hold_position_m=out.hold_position_m[0].tolist(),
        hold_error_m=float(out.hold_error_m[0]),
        joint_limit_violation_rad=float(out.joint_limit_violation_rad[0]),
        ok=bool(out.ok[0]), time_step_s=engine.time_step)
    if args.plot:
        from .plots import plot_rollout
        plot_rollout(engine.run_log(batch), engine.arm, goal, config, args.plot)
        result["plot"] = args.plot
    if args.meshcat:
        result["meshcat_url"] = _animate(engine, batch, config)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"goal ({goal[0]:.4f}, {goal[1]:.4f}) m, load {args.load:.3f} kg, "
              f"f2 {'on' if not args.no_f2 else 'off'}, weights: {source}")
        print(f"  at T = {config.duration_s:g} s:     end effector ({result['final_position_m'][0]:.5f}, "
              f"{result['final_position_m'][1]:.5f}) m, error {1e3 * result['error_m']:.3f} mm")
        print(f"  at T + {args.hold:g} s: end effector ({result['hold_position_m'][0]:.5f}, "
              f"{result['hold_position_m'][1]:.5f}) m, error {1e3 * result['hold_error_m']:.3f} mm")
        print(f"  largest joint-limit violation {result['joint_limit_violation_rad']:.2e} rad")
    return 0


def _animate(engine, batch, config) -> str:
    """Replay one rollout (single 10 ms run, the engine's finer half) as a Meshcat recording."""
    from pydrake.geometry import StartMeshcat
    from .diagram import build_diagram
    meshcat = StartMeshcat()
    rd = build_diagram(1, config=config, time_step=engine.time_step, meshcat=meshcat)
    meshcat.StartRecording()
    rd.run(goals_rad=engine.goal_angles(batch.goals_m), loads_kg=batch.loads_kg,
           f1_weights=batch.f1, f2_weights=batch.f2, duration_s=engine.simulated_s)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    url = meshcat.web_url()
    if sys.stdin is not None and sys.stdin.isatty():
        input(f"Meshcat: {url} (press Enter to quit) ")
    return url


def main(argv=None) -> int:
    from .arm import UnreachableGoalError
    from .mixing import OutsideGridError
    from .weights import WeightsError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "evaluate":
            return cmd_evaluate(args)
        from . import training, evaluation, bench
        handlers = {"train": training.main, "reproduce": evaluation.main, "bench": bench.main}
        return handlers[args.command](args)
    except OutsideGridError as e:
        print(f"dmp-drake: error: {e} (pass --extrapolate to allow it)", file=sys.stderr)
    except (UsageError, UnreachableGoalError, WeightsError, ValueError) as e:
        print(f"dmp-drake: error: {e}", file=sys.stderr)
    except KeyboardInterrupt:
        print("dmp-drake: interrupted (training checkpoints after every update: rerun with "
              "--resume to continue)", file=sys.stderr)
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
