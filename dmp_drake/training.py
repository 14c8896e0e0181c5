"""Training f1 and the f2 grid with PI2 over the rollout engine; ``dmp-drake train``.

All PI2 runs of a phase -- every (node, trial) pair -- advance in lockstep: one update asks
each optimiser for its candidates, runs them all as one big batch through the engine (banks of
50 arms, spread over the worker processes), and hands each optimiser its costs. That keeps the
banks full, which is where the engine's speed comes from.

Protocols (SPEC section 3):

* ``paper``: f1 from 20 trials x 100 updates (keep the best); then every f2 node the same.
* ``fast`` (default): fewer trials. The f2 warm start (gravity held statically, from Drake's
  gravity forces at the goal) and one shared exploration noise per trial make a single f2 trial
  enough; the README shows both protocols' accuracy.

Rollouts per update: 10 (5 new + the best 5 of the previous update); one more, noise-free,
rollout per optimiser and update measures the learning curve and keeps the best weights seen.
A checkpoint is written atomically after every update; ``--resume`` continues from it and ends
with the same weights as an uninterrupted run with the same seed.
"""

from __future__ import annotations

import json
import pickle
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from . import __version__
from .config import DmpConfig
from .engine import Batch, Outcome, ParallelEngine
from .mixing import PAPER_GRID, NodeGrid
from .pi2 import Pi2
from .tasks import CostSampling, F1Task, F2Task, f1_training_cases, static_f2, terminal_cost_mm
from .weights import DEFAULT_WEIGHTS_NAME, TrainedWeights, atomic_write


@dataclass(frozen=True)
class Protocol:
    name: str
    f1_trials: int
    f1_updates: int
    f2_trials: int
    f2_updates: int
    rollouts_per_update: int = 10
    reuse: int = 5
    f1_noise: float = 50.0
    f2_noise: float = 10.0
    noise_decay: float = 0.98
    h: float = 10.0
    cost_stride: int = 2  # PI2 time steps every 2 engine samples: 40 ms
    episodic: bool = False


PROTOCOLS = {
    "paper": Protocol("paper", f1_trials=20, f1_updates=100, f2_trials=20, f2_updates=100),
    "fast": Protocol("fast", f1_trials=2, f1_updates=100, f2_trials=1, f2_updates=150),
}


class TrainingError(RuntimeError):
    pass


@dataclass
class Job:
    """One PI2 run: a task, its optimiser, the best noise-free weights seen, its curve."""

    key: tuple
    task: object
    pi2: Pi2
    best_theta: np.ndarray = None
    best_cost: float = np.inf
    curve: list = field(default_factory=list)  # per update: (cost, error_T_m, hold_error_m)

    def record(self, theta: np.ndarray, cost: float, error: float, hold: float) -> None:
        self.curve.append((cost, error, hold))
        if cost < self.best_cost:
            self.best_cost, self.best_theta = cost, theta.copy()


def run_lockstep(jobs: list[Job], engine, updates: int, *, desc: str, start_update: int = 0,
                 on_update=None, stop_after: int | None = None) -> int:
    """Advance all jobs from ``start_update`` to ``updates``; returns the updates completed."""
    from tqdm import tqdm

    done = start_update
    bar = tqdm(total=updates, initial=start_update, desc=desc, unit="update", file=sys.stderr,
               disable=None, dynamic_ncols=True)
    try:
        for u in range(start_update, updates + 1):
            final = u == updates  # last pass only evaluates the final weights
            cands = [np.empty((0,) + j.pi2.theta.shape) if final else j.pi2.sample() for j in jobs]
            thetas = [np.concatenate([c, j.pi2.theta[None]]) for c, j in zip(cands, jobs)]
            batches = [j.task.batch(t) for j, t in zip(jobs, thetas)]
            sizes = [len(b) for b in batches]
            outcome = engine.run(_concat_batches(batches), with_violations=True)
            offset = 0
            for j, c, t, size in zip(jobs, cands, thetas, sizes):
                part = _slice_outcome(outcome, offset, offset + size)
                offset += size
                s = j.task.cost_to_go(part)
                r = j.task.rollouts_per_candidate()
                j.record(t[-1], float(s[-1, 0]), float(part.error_m[-r:].max()),
                         float(part.hold_error_m[-r:].max()))
                if not final:
                    j.pi2.update(c, s[:-1])
            if final:
                break
            done = u + 1
            bar.update(1)
            best = np.array([j.curve[-1][1] for j in jobs])
            bar.set_postfix(max_err_mm=f"{1e3 * best.max():.2f}",
                            median_err_mm=f"{1e3 * np.median(best):.2f}")
            if on_update is not None:
                on_update(done)
            if stop_after is not None and done >= stop_after and done < updates:
                return done
    finally:
        bar.close()
    return updates


def _concat_batches(batches: list[Batch]) -> Batch:
    return Batch(np.concatenate([b.goals_m for b in batches]),
                 np.concatenate([b.loads_kg for b in batches]),
                 np.concatenate([b.f1 for b in batches]), np.concatenate([b.f2 for b in batches]))


def _slice_outcome(o: Outcome, a: int, b: int) -> Outcome:
    return Outcome(**{k: (None if getattr(o, k) is None else getattr(o, k)[a:b])
                      for k in Outcome.__dataclass_fields__})


@dataclass
class Trainer:
    """Trains f1 (phase 1) and the f2 grid (phase 2) with checkpoints."""

    protocol: Protocol
    out_dir: Path
    name: str = DEFAULT_WEIGHTS_NAME
    seed: int = 0
    workers: int | None = None
    grid: NodeGrid = PAPER_GRID
    config: DmpConfig = field(default_factory=DmpConfig)
    command: str = ""
    executor: object = None

    def __post_init__(self):
        self.out_dir = Path(self.out_dir)
        self.checkpoint_path = self.out_dir / f"{self.name}.checkpoint.pkl"

    # -- phases ------------------------------------------------------------------------------
    def _sampling(self, engine) -> CostSampling:
        return CostSampling(engine.local.sample_period_s, engine.local.simulated_s,
                            self.protocol.cost_stride)

    def _pi2(self, theta0, features, noise, time_weighting, seed) -> Pi2:
        p = self.protocol
        return Pi2(theta0, features, noise_std=noise, noise_decay=p.noise_decay,
                   n_rollouts=p.rollouts_per_update, n_reuse=p.reuse, h=p.h,
                   time_weighting=time_weighting, episodic=p.episodic, seed=seed)

    def f1_jobs(self, engine) -> list[Job]:
        arm = engine.local.arm
        task = F1Task(f1_training_cases(arm, self.config, self.grid), self._sampling(engine),
                      self.config)
        theta0 = np.zeros((2, self.config.n_f1))
        return [Job(("f1", t), task, self._pi2(theta0, task.features(), self.protocol.f1_noise,
                                               "remaining", seed=self.seed * 1000 + t))
                for t in range(self.protocol.f1_trials)]

    def f2_jobs(self, engine, f1: np.ndarray, nodes=None) -> list[Job]:
        arm = engine.local.arm
        jobs = []
        nodes = self.grid.nodes() if nodes is None else nodes
        for k, (x, y, m) in enumerate(nodes):
            task = F2Task(np.array([x, y]), float(m), f1, self._sampling(engine), self.config)
            theta0 = static_f2(arm, self.config, (x, y), m)
            for t in range(self.protocol.f2_trials):
                # one seed per trial, shared by all nodes: neighbouring nodes explore alike,
                # meant to keep their f2 functions alike and their mixtures smooth
                jobs.append(Job(("f2", k, t), task, self._pi2(
                    theta0, task.features(), self.protocol.f2_noise, "uniform",
                    seed=self.seed * 1000 + 500 + t)))
        return jobs

    # -- checkpoints -------------------------------------------------------------------------
    def _save_checkpoint(self, state: dict) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        atomic_write(self.checkpoint_path, lambda f: pickle.dump(state, f))

    def _load_checkpoint(self) -> dict | None:
        if not self.checkpoint_path.exists():
            return None
        try:
            with open(self.checkpoint_path, "rb") as f:
                state = pickle.load(f)
        except Exception as e:  # noqa: BLE001 - any unpickling failure means a corrupt file
            raise TrainingError(f"checkpoint {self.checkpoint_path} is corrupt: {e}") from None
        want = dict(protocol=asdict(self.protocol), seed=self.seed, config=self.config.to_dict())
        have = {k: state.get(k) for k in want}
        if have != want:
            raise TrainingError(f"checkpoint {self.checkpoint_path} was made with different "
                                f"settings {have}; use another --out or drop --resume")
        return state

    @staticmethod
    def _jobs_state(jobs: list[Job]) -> list[dict]:
        return [dict(key=j.key, pi2=j.pi2.state_dict(), best_theta=j.best_theta,
                     best_cost=j.best_cost, curve=list(j.curve)) for j in jobs]

    @staticmethod
    def _restore_jobs(jobs: list[Job], states: list[dict]) -> None:
        if [j.key for j in jobs] != [tuple(s["key"]) for s in states]:
            raise TrainingError("checkpoint holds other PI2 runs (another grid or trial count); "
                                "use another --out or drop --resume")
        for j, s in zip(jobs, states):
            j.pi2.load_state_dict(s["pi2"])
            j.best_theta, j.best_cost, j.curve = s["best_theta"], s["best_cost"], list(s["curve"])

    # -- main ----------------------------------------------------------------------------------
    def train(self, *, resume: bool = False, only: str = "all", f1_init: np.ndarray | None = None,
              stop_after_updates: int | None = None) -> TrainedWeights | None:
        """Run the protocol. Returns the weights, or None if stopped early (checkpointed)."""
        state = self._load_checkpoint() if resume else None
        base = dict(protocol=asdict(self.protocol), seed=self.seed, config=self.config.to_dict())
        t_start = time.perf_counter()
        with ParallelEngine(workers=self.workers, executor=self.executor,
                            config=self.config) as engine:
            # phase 1: f1
            f1 = f1_init
            f1_curves = state.get("f1_curves") if state else None
            if f1 is None and state is not None and state.get("f1") is not None:
                f1 = np.array(state["f1"])
            if f1 is None and only in ("all", "f1"):
                jobs = self.f1_jobs(engine)
                start = 0
                if state is not None and state.get("phase") == "f1":
                    self._restore_jobs(jobs, state["jobs"])
                    start = state["update"]

                def save_f1(done):
                    self._save_checkpoint({**base, "phase": "f1", "update": done,
                                           "jobs": self._jobs_state(jobs)})

                done = run_lockstep(jobs, engine, self.protocol.f1_updates, desc="f1 (PI2)",
                                    start_update=start, on_update=save_f1,
                                    stop_after=stop_after_updates)
                if done < self.protocol.f1_updates:
                    return None
                best = min(jobs, key=lambda j: j.best_cost)
                f1 = best.best_theta
                f1_curves = np.array([j.curve for j in jobs])
                self._save_checkpoint({**base, "phase": "f2", "update": 0, "f1": f1,
                                       "f1_curves": f1_curves, "jobs": None})
            if f1 is None:
                f1 = np.zeros((2, self.config.n_f1))
            if only == "f1":
                f2 = np.array([static_f2(engine.local.arm, self.config, n[:2], n[2])
                               for n in self.grid.nodes()])
                return self._finish(f1, f2, f1_curves, None, only, time.perf_counter() - t_start,
                                engine=_engine_settings(engine))

            # phase 2: the f2 grid
            jobs = self.f2_jobs(engine, f1)
            start = 0
            if state is not None and state.get("phase") == "f2" and state.get("jobs"):
                self._restore_jobs(jobs, state["jobs"])
                start = state["update"]

            def save_f2(done):
                self._save_checkpoint({**base, "phase": "f2", "update": done, "f1": f1,
                                       "f1_curves": f1_curves, "jobs": self._jobs_state(jobs)})

            done = run_lockstep(jobs, engine, self.protocol.f2_updates, desc="f2 grid (PI2)",
                                start_update=start, on_update=save_f2,
                                stop_after=stop_after_updates)
            if done < self.protocol.f2_updates:
                return None
            n_nodes = self.grid.n_nodes
            f2 = np.empty((n_nodes, 2, self.config.n_f2))
            node_curves = []
            for k in range(n_nodes):
                trials = [j for j in jobs if j.key[1] == k]
                best = min(trials, key=lambda j: j.best_cost)
                f2[k] = best.best_theta
                node_curves.append(best.curve)
            return self._finish(f1, f2, f1_curves, np.array(node_curves), only,
                                time.perf_counter() - t_start,
                                node_costs=[min(j.best_cost for j in jobs if j.key[1] == k)
                                            for k in range(n_nodes)],
                                node_errors=[_best_record(jobs, k) for k in range(n_nodes)],
                                engine=_engine_settings(engine))

    def _finish(self, f1, f2, f1_curves, f2_curves, only, seconds, node_costs=None,
                node_errors=None, engine=None) -> TrainedWeights:
        meta = dict(
            protocol=asdict(self.protocol), seed=self.seed, command=self.command,
            package_version=__version__, trained=only, training_seconds=round(seconds, 1),
            engine=engine, node_best_cost=node_costs,
            node_error_m=None if node_errors is None else [e[0] for e in node_errors],
            node_hold_error_m=None if node_errors is None else [e[1] for e in node_errors],
            created_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        weights = TrainedWeights(f1=f1, f2=f2, grid=self.grid, config=self.config, metadata=meta)
        weights.save(self.out_dir / f"{self.name}.npz")
        curves = {}
        if f1_curves is not None:
            curves["f1"] = np.asarray(f1_curves)
        if f2_curves is not None:
            curves["f2"] = np.asarray(f2_curves)
        if curves:
            atomic_write(self.out_dir / f"{self.name}_curves.npz",
                         lambda f: np.savez(f, **curves))
            from .plots import plot_learning_curves
            plot_learning_curves(curves, self.out_dir / f"{self.name}_learning_curves.png")
        if self.checkpoint_path.exists():
            self.checkpoint_path.unlink()
        return weights


def _engine_settings(engine) -> dict:
    e = engine.local
    return dict(time_step_s=e.time_step, richardson=e.richardson, bank_size=e.bank_size,
                hold_s=e.hold_s, workers=engine.workers)


def _best_record(jobs, k):
    trials = [j for j in jobs if j.key[1] == k]
    best = min(trials, key=lambda j: j.best_cost)
    i = int(np.argmin([c[0] for c in best.curve]))
    return best.curve[i][1], best.curve[i][2]


# -- CLI ----------------------------------------------------------------------------------------
def add_arguments(p) -> None:
    p.add_argument("--protocol", choices=sorted(PROTOCOLS), default="fast",
                   help="fast (default) or paper: 20 trials x 100 PI2 updates for f1 and each f2")
    p.add_argument("--only", choices=("all", "f1", "f2"), default="all",
                   help="train f1, the f2 grid (needs --f1-from), or both (default)")
    p.add_argument("--f1-from", metavar="PATH", help="take f1 from these weights (for --only f2)")
    p.add_argument("--seed", type=int, default=0, help="seed of all exploration noise (default 0)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    p.add_argument("--out", default="models/weights", help="output folder (default models/weights)")
    p.add_argument("--name", default=DEFAULT_WEIGHTS_NAME, help="weights file stem")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    p.add_argument("--f1-trials", type=int, help="override the protocol's f1 trials")
    p.add_argument("--f1-updates", type=int, help="override the protocol's f1 updates")
    p.add_argument("--f2-trials", type=int, help="override the protocol's f2 trials")
    p.add_argument("--f2-updates", type=int, help="override the protocol's f2 updates")
    p.add_argument("--episodic", action="store_true", help="PI^BB (total cost only) instead of PI2")


def protocol_from_args(args) -> Protocol:
    proto = PROTOCOLS[args.protocol]
    overrides = {k: getattr(args, k) for k in ("f1_trials", "f1_updates", "f2_trials", "f2_updates")
                 if getattr(args, k) is not None}
    for k, v in overrides.items():
        if v < 1:
            raise ValueError(f"--{k.replace('_', '-')} must be >= 1, got {v}")
    if args.episodic:
        overrides["episodic"] = True
    if overrides:
        proto = replace(proto, name=f"{proto.name}+custom", **overrides)
    return proto


def main(args) -> int:
    from .weights import load_weights
    proto = protocol_from_args(args)
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    f1_init = None
    if args.f1_from:
        f1_init = load_weights(args.f1_from).f1
    elif args.only == "f2":
        raise ValueError("--only f2 needs --f1-from PATH (the f1 to train the grid with)")
    command = "dmp-drake " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    trainer = Trainer(proto, Path(args.out), name=args.name, seed=args.seed,
                      workers=args.workers, command=command)
    t0 = time.perf_counter()
    weights = trainer.train(resume=args.resume, only=args.only, f1_init=f1_init)
    meta = weights.metadata
    print(f"wrote {weights.path} ({proto.name} protocol, seed {args.seed}, "
          f"{time.perf_counter() - t0:.0f} s)")
    if meta.get("node_error_m"):
        e = np.array(meta["node_error_m"]) * 1e3
        hold = np.array(meta["node_hold_error_m"]) * 1e3
        print(f"per-node error at T: max {e.max():.3f} mm, median {np.median(e):.3f} mm; "
              f"at T + 1 s: max {hold.max():.3f} mm")
    print(json.dumps({"weights": str(weights.path), "protocol": proto.name, "seed": args.seed}))
    return 0
