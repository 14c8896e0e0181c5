"""Training f1 and the f2 grid with PI2 over the rollout engine; ``dmp-drake train``.

Every run of a stage advances in lockstep (:mod:`dmp_drake.learning.lockstep`). Protocols:

* ``paper``: f1 from 20 trials x 100 updates (keep the best); then every f2 node the same.
* ``fast`` (default): fewer trials. The f2 warm start (gravity held statically, from Drake's
  gravity forces at the goal) and one shared exploration noise per trial make a single f2 trial
  enough; docs/results.md shows both protocols' accuracy.

Rollouts per update: 10 (5 new + the best 5 of the previous update); one more, noise-free,
rollout per optimiser and update measures the learning curve and keeps the best weights seen.

The weights record how they mix f2 between the nodes (``mixing``, default ``"residual"``: the
static compensation exact at every goal and load plus the mixed node residuals, never worse than
the paper's multilinear mixture of the node f2 on held-out draws and better with few nodes,
docs/grid.md). Training is the same for both: each node learns its f2 from the static warm
start, i.e. its residual from 0.

Checkpoints: ``NAME.checkpoint.npz`` is written atomically (arrays as npz members, the rest as a
JSON member; no pickle, see :mod:`dmp_drake.io.files`) every 30 s of a stage (``checkpoint_every_s``;
0: after every update), at the end of f1, when a run stops early and when it is interrupted
(Ctrl-C) or fails -- always the state after the last finished update (the fit stage,
:mod:`dmp_drake.learning.fit`, after each of its iterations), so no finished update is
lost unless the process is killed outright (then at most the last 30 s are). It records every
input that shapes the result (protocol and budgets, seed, DMP configuration, grid, cost
constants, the f1 it started from), and ``resume=True`` refuses a checkpoint whose inputs differ.
A resumed run ends with the same weights, bit for bit, as an uninterrupted one. A training
holds an exclusive lock on its output folder for its whole run.
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from . import tasks
from ..core.config import DmpConfig
from ..sim.parallel import ParallelEngine
from ..errors import CheckpointError, OutputError, TrainingError, WriteError
from ..io.files import NpzError, atomic_write, load_tree, save_tree
from ..arm.model import ArmModel
from ..core.grid import NodeGrid
from .fit import FitSettings, MixtureFit
from .lockstep import CHECKPOINT_EVERY_S, Job, run_lockstep
from .optimizers import Optimizer, make_optimizer
from .tasks import CostSampling, F1Task, F2Task, f1_training_cases, static_f2
from .weights import TrainedWeights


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
    episodic: bool = False  # PI^BB: the same as optimizer="pibb"
    optimizer: str = "pi2"  # pi2 | pibb | cmaes (dmp_drake.optimizers)


PROTOCOLS = {
    "paper": Protocol("paper", f1_trials=20, f1_updates=100, f2_trials=20, f2_updates=100),
    "fast": Protocol("fast", f1_trials=2, f1_updates=100, f2_trials=1, f2_updates=150),
}


__all__ = ["PROTOCOLS", "Protocol", "Trainer", "TrainingError", "CheckpointError", "run_lockstep",
           "weights_stem", "Job"]


def weights_stem(protocol_name: str) -> str:
    """File stem of a protocol's weights: ``paper_grid``, ``fast_grid``, ``fast-custom_grid``."""
    safe = "".join(c if c.isalnum() else "-" for c in protocol_name)
    return f"{safe}_grid"


@dataclass
class Trainer:
    """Trains f1 (stage 1), the f2 grid (stage 2) and, with ``fit.iterations``, fits the grid's
    nodes together (stage 3), with checkpoints."""

    protocol: Protocol
    out_dir: Path
    arm: ArmModel = field(kw_only=True)
    name: str | None = None  # file stem; default: weights_stem(protocol.name)
    seed: int = 0
    workers: int | None = None
    grid: NodeGrid | None = None  # default: the arm's trained grid
    mixing: str | None = "residual"  # how the weights mix f2 (NodeGrid.mixing); None: grid's
    config: DmpConfig = field(default_factory=DmpConfig)
    command: str = ""
    executor: object = None
    force: bool = False  # overwrite finished weights / write into the package's models/
    f1_start: np.ndarray | None = None  # f1's starting point (e.g. fitted to a demonstration)
    checkpoint_every_s: float = CHECKPOINT_EVERY_S  # 0: after every update
    overlap: bool = True  # see run_lockstep; False: one engine.run per update, then the jobs
    fit: FitSettings = field(default_factory=FitSettings)  # the Gauss-Newton stage after f2
    source_metadata: dict | None = None  # only="fit": the metadata of the weights fitted

    def __post_init__(self):
        self.out_dir = Path(self.out_dir)
        if self.grid is None:
            self.grid = self.arm.grid
        if self.mixing is not None:
            self.grid = self.grid.with_mixing(self.mixing)
        if self.grid.goal_dims != self.arm.goal_dims:
            raise TrainingError(f"a grid of {self.grid.goal_dims} goal axes does not fit "
                                f"{self.arm.name} ({self.arm.goal_dims} task dimensions)")
        if self.name is None:
            self.name = weights_stem(self.protocol.name)
        self.checkpoint_path = self.out_dir / f"{self.name}.checkpoint.npz"
        self.weights_path = self.out_dir / f"{self.name}.npz"

    # -- phases ------------------------------------------------------------------------------
    @property
    def _stages(self) -> int:
        return 3 if self.fit.iterations else 2

    def _sampling(self, engine) -> CostSampling:
        return CostSampling(engine.local.sample_period_s, engine.local.simulated_s,
                            self.protocol.cost_stride)

    def _optimizer_name(self) -> str:
        p = self.protocol
        return "pibb" if p.episodic and p.optimizer == "pi2" else p.optimizer

    def _pi2(self, theta0, features, noise, time_weighting, seed) -> Optimizer:
        p = self.protocol
        return make_optimizer(self._optimizer_name(), theta0, features, noise_std=noise,
                              noise_decay=p.noise_decay,
                              n_rollouts=p.rollouts_per_update, n_reuse=p.reuse, h=p.h,
                              time_weighting=time_weighting, seed=seed)

    def f1_jobs(self, engine) -> list[Job]:
        arm = engine.local.arm
        task = F1Task(f1_training_cases(arm, self.config, self.grid), self._sampling(engine),
                      self.config)
        theta0 = np.zeros((self.arm.n_joints, self.config.n_f1))
        if self.f1_start is not None:
            theta0 = np.asarray(self.f1_start, dtype=float)
            if theta0.shape != (self.arm.n_joints, self.config.n_f1):
                raise TrainingError(f"f1 starting weights must have shape "
                                    f"{(self.arm.n_joints, self.config.n_f1)}, got {theta0.shape}")
        return [Job(("f1", t), task, self._pi2(theta0, task.features(), self.protocol.f1_noise,
                                               "remaining", seed=self.seed * 1000 + t))
                for t in range(self.protocol.f1_trials)]

    def f2_jobs(self, engine, f1: np.ndarray, nodes=None) -> list[Job]:
        arm = engine.local.arm
        jobs = []
        nodes = self.grid.nodes() if nodes is None else nodes
        for k, node in enumerate(nodes):
            goal, m = np.array(node[:-1]), float(node[-1])
            task = F2Task(goal, m, f1, self._sampling(engine), self.config)
            theta0 = static_f2(arm, self.config, goal, m)
            for t in range(self.protocol.f2_trials):
                # one seed per trial, shared by all nodes: neighbouring nodes explore alike,
                # meant to keep their f2 functions alike and their mixtures smooth
                jobs.append(Job(("f2", k, t), task, self._pi2(
                    theta0, task.features(), self.protocol.f2_noise, "uniform",
                    seed=self.seed * 1000 + 500 + t)))
        return jobs

    def rollouts(self, only: str = "all") -> int:
        """Rollouts the protocol runs: per optimiser run (rollouts_per_update - reuse) new
        ones in the first update, rollouts_per_update - reuse + 1 (the new ones and the
        noise-free one) in each of the others, and one noise-free pass at the end; an f1 run's
        every rollout is one per training case."""
        p = self.protocol
        new = p.rollouts_per_update - p.reuse

        def per_run(updates: int) -> int:
            return p.rollouts_per_update + 1 + (updates - 1) * (new + 1) + 1
        f1 = p.f1_trials * per_run(p.f1_updates) * (2 ** self.grid.goal_dims + 1) * 2
        f2 = self.grid.n_nodes * p.f2_trials * per_run(p.f2_updates)
        return {"all": f1 + f2, "f1": f1, "f2": f2}[only]

    def _loop_options(self) -> dict:
        return dict(checkpoint_every_s=self.checkpoint_every_s, overlap=self.overlap)

    # -- checkpoints -------------------------------------------------------------------------
    def inputs(self, only: str, f1_init: np.ndarray | None, nodes_init=None) -> dict:
        """Everything that shapes the result; a checkpoint resumes only under equal inputs."""
        def sha(a):
            if a is None:
                return None
            a = np.ascontiguousarray(a, dtype=float)
            return hashlib.sha256(a.tobytes() + str(a.shape).encode()).hexdigest()
        f1_source = sha(f1_init)
        return dict(protocol=asdict(self.protocol), seed=self.seed, config=self.config.to_dict(),
                    model=self.arm.name, model_fingerprint=self.arm.fingerprint(),
                    grid=dict(goal_axes=[list(a) for a in self.grid.goal_axes],
                              loads_kg=list(self.grid.loads_kg),
                              extent=[list(e) for e in self.grid.extent],
                              # the fit's state is residuals: the mixing they are residuals of
                              **(dict(mixing=self.grid.mixing) if self.fit.iterations else {})),
                    cost=tasks.cost_constants(), only=only, f1_source_sha256=f1_source,
                    f1_start_sha256=sha(self.f1_start), name=self.name,
                    **(dict(fit=self.fit.record(), nodes_source_sha256=sha(nodes_init))
                       if self.fit.iterations else {}))

    def _save_checkpoint(self, state: dict) -> None:
        """Write the checkpoint; on a full disk stop the run, the previous checkpoint intact."""
        try:
            save_tree(self.checkpoint_path, state)
        except WriteError as e:
            then = ("the checkpoint keeps the last update written before: free space, then "
                    "rerun with --resume") if self.checkpoint_path.exists() else \
                "no checkpoint was written: free space, then rerun"
            raise WriteError(f"training stopped: {e}; {then}", e.errno) from None

    def _load_checkpoint(self, inputs: dict) -> dict:
        try:
            state = load_tree(self.checkpoint_path)
        except NpzError as e:
            raise CheckpointError(f"checkpoint {e}; move it away or pass --restart") from None
        if not isinstance(state, dict) or not isinstance(state.get("inputs"), dict):
            raise CheckpointError(f"checkpoint {self.checkpoint_path} is corrupt (no inputs "
                                  "record); move it away or pass --restart")
        have = state["inputs"]
        if have != _jsonable(inputs):
            diff = sorted(k for k in set(have) | set(inputs)
                          if have.get(k) != _jsonable(inputs).get(k))
            raise CheckpointError(f"checkpoint {self.checkpoint_path} was made with different "
                                  f"settings ({', '.join(diff)}); use another --out or the "
                                  "original settings")
        return state

    def _check_output(self, resume: bool, restart: bool) -> None:
        from ..arm.parsing import models_dir
        out = self.out_dir.resolve()
        package = models_dir().resolve()
        if not self.force and (out == package or package in out.parents):
            raise OutputError(f"--out {self.out_dir} lies in the package's models/ folder (the "
                              "shipped weights); pass --force to write there")
        if self.weights_path.exists() and not self.force:
            raise OutputError(f"{self.weights_path} exists; choose another --out or pass --force "
                              "to overwrite it")
        if resume and restart:
            raise TrainingError("--resume and --restart exclude each other")
        if resume and not self.checkpoint_path.exists():
            raise CheckpointError(f"--resume: no checkpoint {self.checkpoint_path} to continue")
        if not resume and self.checkpoint_path.exists() and not restart:
            raise CheckpointError(f"{self.checkpoint_path} holds an unfinished training; pass "
                                  "--resume to continue it or --restart to discard it")

    @staticmethod
    def _restore_jobs(jobs: list[Job], states) -> None:
        if not isinstance(states, list) or [list(j.key) for j in jobs] != [
                s.get("key") if isinstance(s, dict) else None for s in states]:
            raise CheckpointError("checkpoint holds other PI2 runs (another grid or trial "
                                  "count); use another --out or pass --restart")
        try:
            for j, s in zip(jobs, states):
                j.optimizer.load_state_dict(s["optimizer"])
                j.best_theta = None if s["best_theta"] is None else np.array(s["best_theta"])
                j.best_cost = float(s["best_cost"])
                j.curve = [tuple(float(v) for v in c) for c in s["curve"]]
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"checkpoint is corrupt ({e}); pass --restart") from None

    # -- main ----------------------------------------------------------------------------------
    def train(self, *, resume: bool = False, restart: bool = False, only: str = "all",
              f1_init: np.ndarray | None = None, nodes_init: np.ndarray | None = None,
              stop_after_updates: int | None = None) -> TrainedWeights | None:
        """Run the protocol. Returns the weights, or None if stopped early (checkpointed).

        ``only``: "all" (f1, then the f2 grid), "f1", "f2" (from ``f1_init``) or "fit" (only
        the Gauss-Newton stage, from ``f1_init`` and the node f2 ``nodes_init``); with
        ``fit.iterations`` the stage follows "all" and "f2" too. Holds an exclusive lock on
        ``out_dir`` while it runs. ``resume`` continues from the checkpoint (which must exist
        and match the inputs); without it an existing checkpoint is refused unless
        ``restart`` discards it.
        """
        from ..io.files import OutputLock
        if only not in ("all", "f1", "f2", "fit"):
            raise TrainingError(f"only must be 'all', 'f1', 'f2' or 'fit', got {only!r}")
        if only == "fit" and (nodes_init is None or f1_init is None or not self.fit.iterations):
            raise TrainingError("only='fit' needs f1_init, nodes_init and fit iterations")
        with OutputLock(self.out_dir, what="train"):
            self._check_output(resume, restart)
            self.out_dir.mkdir(parents=True, exist_ok=True)
            return self._train(resume, only, f1_init, stop_after_updates, nodes_init)

    def _train(self, resume, only, f1_init, stop_after_updates, nodes_init=None):
        inputs = self.inputs(only, f1_init, nodes_init)
        state = self._load_checkpoint(inputs) if resume else None
        t_start = time.perf_counter()
        with ParallelEngine(workers=self.workers, executor=self.executor, arm=self.arm,
                            config=self.config) as engine:
            f1, f1_curves = f1_init, state.get("f1_curves") if state else None
            if f1 is None and state is not None and state.get("f1") is not None:
                f1 = np.array(state["f1"])
            if f1 is None and only in ("all", "f1"):
                stage = self._train_f1(engine, inputs, state, stop_after_updates)
                if stage is None:
                    return None
                f1, f1_curves = stage
            if f1 is None:
                f1 = np.zeros((self.arm.n_joints, self.config.n_f1))
            if only == "f1":
                f2 = np.array([static_f2(self.arm, self.config, n[:-1], n[-1])
                               for n in self.grid.nodes()])
                return self._finish(f1, f2, f1_curves, None, only, time.perf_counter() - t_start,
                                    engine=_engine_settings(engine))
            if only == "fit" or (state is not None and state.get("phase") == "fit"):
                nodes = dict(f2=nodes_init) if only == "fit" else state.get("nodes")
                if not isinstance(nodes, dict) or nodes.get("f2") is None:
                    raise CheckpointError(f"checkpoint {self.checkpoint_path} is corrupt (no "
                                          "nodes for the fit); pass --restart")
            else:
                jobs = self._train_f2(engine, inputs, state, f1, f1_curves, stop_after_updates)
                if jobs is None:
                    return None
                nodes = self._nodes(jobs)
            if self.fit.iterations:
                nodes = self._fit(engine, inputs, state, f1, f1_curves, nodes)
            return self._finish(f1, np.asarray(nodes["f2"]), f1_curves, nodes.get("curves"),
                                only, time.perf_counter() - t_start, node_costs=nodes.get(
                                    "costs"), node_errors=nodes.get("errors"),
                                engine=_engine_settings(engine), fit=nodes.get("fit"))

    def _train_f1(self, engine, inputs, state, stop_after_updates):
        """Stage 1: f1's trials; (the best f1, the curves), or None when stopped early."""
        jobs = self.f1_jobs(engine)
        start = 0
        if state is not None and state.get("phase") == "f1":
            self._restore_jobs(jobs, state["jobs"])
            start = state["update"]

        def save(done, states):
            self._save_checkpoint(dict(inputs=inputs, phase="f1", update=done, jobs=states))

        done = run_lockstep(jobs, engine, self.protocol.f1_updates,
                            desc=f"stage 1 of {self._stages}, f1 ({self._optimizer_name()})",
                            start_update=start, on_checkpoint=save,
                            stop_after=stop_after_updates, **self._loop_options())
        if done < self.protocol.f1_updates:
            return None
        f1 = min(jobs, key=lambda j: j.best_cost).best_theta
        f1_curves = np.array([j.curve for j in jobs])
        self._save_checkpoint(dict(inputs=inputs, phase="f2", update=0, f1=f1,
                                   f1_curves=f1_curves, jobs=None))
        return f1, f1_curves

    def _train_f2(self, engine, inputs, state, f1, f1_curves, stop_after_updates):
        """Stage 2: every node's f2 runs; the jobs, or None when stopped early."""
        jobs = self.f2_jobs(engine, f1)
        start = 0
        if state is not None and state.get("phase") == "f2" and state.get("jobs"):
            self._restore_jobs(jobs, state["jobs"])
            start = state["update"]

        def save(done, states):
            self._save_checkpoint(dict(inputs=inputs, phase="f2", update=done, f1=f1,
                                       f1_curves=f1_curves, jobs=states))

        done = run_lockstep(jobs, engine, self.protocol.f2_updates,
                            desc=f"stage 2 of {self._stages}, f2 grid ({self._optimizer_name()})",
                            start_update=start, on_checkpoint=save,
                            stop_after=stop_after_updates, **self._loop_options())
        return jobs if done >= self.protocol.f2_updates else None

    def _nodes(self, jobs) -> dict:
        """Each node's best trial's best update, its curve, cost and errors."""
        n_nodes = self.grid.n_nodes
        f2 = np.empty((n_nodes, self.arm.n_joints, self.config.n_f2))
        node_curves = []
        for k in range(n_nodes):
            best = min((j for j in jobs if j.key[1] == k), key=lambda j: j.best_cost)
            f2[k] = best.best_theta
            node_curves.append(best.curve)
        return dict(f2=f2, curves=np.array(node_curves),
                    costs=[min(j.best_cost for j in jobs if j.key[1] == k)
                           for k in range(n_nodes)],
                    errors=[list(_best_record(jobs, k)) for k in range(n_nodes)])

    def _fit(self, engine, inputs, state, f1, f1_curves, nodes) -> dict:
        """Stage 3: the Gauss-Newton fit of the node residuals over the contexts
        (:mod:`dmp_drake.learning.fit`), checkpointed after every iteration."""
        weights = TrainedWeights(f1=f1, f2=np.asarray(nodes["f2"]), grid=self.grid,
                                 config=self.config, arm=self.arm)
        fit = MixtureFit(weights, self.fit)
        if state is not None and state.get("phase") == "fit" and state.get("fit"):
            fit.load_state_dict(state["fit"])
        pre = {k: v for k, v in nodes.items() if k != "fit"}

        def save(f):
            self._save_checkpoint(dict(inputs=inputs, phase="fit", f1=f1, f1_curves=f1_curves,
                                       nodes=pre, fit=f.state_dict()))
        save(fit)
        fit.run(engine, on_iteration=save)
        return dict(pre, f2=fit.node_f2(), fit=fit.record())

    def _finish(self, f1, f2, f1_curves, f2_curves, only, seconds, node_costs=None,
                node_errors=None, engine=None, fit=None) -> TrainedWeights:
        source = self.source_metadata if only == "fit" else None
        meta = dict(model=self.arm.record(), command=self.command, package_version=__version__,
                    trained=only, fit=fit, engine=engine,
                    **self._cost_record(only, seconds, fit, source),
                    **_node_record(node_costs, node_errors, prefit=fit is not None),
                    created_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        weights = TrainedWeights(f1=f1, f2=f2, grid=self.grid, config=self.config, metadata=meta,
                                 arm=self.arm)
        try:  # the weights last: they mark the training done, the checkpoint goes after them
            self._write_curves(f1_curves, f2_curves)
            weights.save(self.weights_path)
        except (WriteError, OSError) as e:
            message = e if isinstance(e, WriteError) else f"{e.strerror or e}"
            then = (f"the checkpoint {self.checkpoint_path} is kept: free space, then rerun with "
                    "--resume") if self.checkpoint_path.exists() else "free space, then rerun"
            raise WriteError(f"training finished but its results cannot be written: {message}; "
                             f"{then}", e.errno) from None
        if self.checkpoint_path.exists():
            self.checkpoint_path.unlink()
        return weights

    def _cost_record(self, only, seconds, fit, source) -> dict:
        """Protocol, seed, rollouts and seconds of these weights: this training's, or for a fit
        of existing weights (``source``, their metadata) theirs plus the fit's (None where the
        source does not record them)."""
        if source is None:
            return dict(protocol=asdict(self.protocol), seed=self.seed,
                        training_rollouts=self.rollouts(only) + (fit or {}).get("rollouts", 0),
                        training_seconds=round(seconds, 1))
        def plus(key, value):
            return None if source.get(key) is None else round(source[key] + value, 1)
        return dict(protocol=source.get("protocol"), seed=source.get("seed"),
                    training_rollouts=plus("training_rollouts", fit["rollouts"]),
                    training_seconds=plus("training_seconds", seconds),
                    fitted_from={k: source.get(k) for k in (
                        "path", "mixing", "command", "training_rollouts", "training_seconds",
                        "node_error_m", "node_hold_error_m")})

    def _write_curves(self, f1_curves, f2_curves) -> None:
        """``NAME_curves.npz`` and ``NAME_learning_curves.png``, each replaced whole or not."""
        curves = {}
        if f1_curves is not None:
            curves["f1"] = np.asarray(f1_curves)
        if f2_curves is not None:
            curves["f2"] = np.asarray(f2_curves)
        if not curves:
            return
        atomic_write(self.out_dir / f"{self.name}_curves.npz", lambda f: np.savez(f, **curves))
        from ..viz.plots import plot_learning_curves
        plot_learning_curves(curves, self.out_dir / f"{self.name}_learning_curves.png",
                             loads_kg=self.grid.loads_kg)


def _node_record(node_costs, node_errors, *, prefit: bool) -> dict:
    """Each node's best PI2 cost and errors at T and T + hold; after a fit these are the
    nodes' before it (``prefit_...``), not the fitted weights'."""
    pre = "prefit_" if prefit else ""
    return {f"{pre}node_best_cost": node_costs,
            f"{pre}node_error_m": None if node_errors is None else [e[0] for e in node_errors],
            f"{pre}node_hold_error_m": None if node_errors is None else
            [e[1] for e in node_errors]}


def _engine_settings(engine) -> dict:
    e = engine.local
    return dict(time_step_s=e.time_step, richardson=e.richardson, bank_size=e.bank_size,
                hold_s=e.hold_s, workers=engine.workers)


def _best_record(jobs, k):
    trials = [j for j in jobs if j.key[1] == k]
    best = min(trials, key=lambda j: j.best_cost)
    i = int(np.argmin([c[0] for c in best.curve]))
    return best.curve[i][1], best.curve[i][2]


def _jsonable(value):
    """``value`` as it reads back from a checkpoint's JSON (tuples become lists)."""
    import json
    return json.loads(json.dumps(value))
