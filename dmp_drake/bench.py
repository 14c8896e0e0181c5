"""``dmp-drake bench``: rollout throughput of the naive way against the rollout engine.

The naive way is what a pydrake user writes first: the full Diagram (continuous plant,
continuous DMP), a fresh ``Simulator`` per rollout with Drake's default integrator and
accuracy, one rollout at a time. The engine runs the same candidates in banks on a discrete
plant over worker processes. Both are timed in the same run; their terminal end-effector
positions are compared.
"""

from __future__ import annotations

import time

import numpy as np

AGREEMENT_M = 0.25e-3


def candidates(weights, n: int, seed: int):
    """``n`` random goals and loads inside the trained grid, with their f1 + mixed f2."""
    from .evaluation import mixture_batch
    rng = np.random.default_rng(seed)
    g = weights.grid
    goals = np.column_stack([rng.uniform(a[0], a[-1], n) for a in g.goal_axes])
    loads = rng.uniform(g.loads_kg[0], g.loads_kg[-1], n)
    return mixture_batch(weights, goals, loads)


def run_naive(batch, config, arm) -> tuple[np.ndarray, float]:
    """Terminal end-effector positions (n, d) and seconds, one fresh Simulator per rollout."""
    from pydrake.systems.analysis import Simulator
    from .diagram import build_diagram
    rd = build_diagram(arm, 1, config=config, time_step=None)
    final = np.empty((len(batch), arm.goal_dims))
    t0 = time.perf_counter()
    for i in range(len(batch)):
        simulator = Simulator(rd.diagram)  # Drake's defaults: RK3, error-controlled
        log = rd.run(goals_rad=rd.arm.inverse_kinematics(batch.goals_m[i])[None],
                     loads_kg=batch.loads_kg[i:i + 1], f1_weights=batch.f1[i:i + 1],
                     f2_weights=batch.f2[i:i + 1], duration_s=config.duration_s,
                     simulator=simulator)
        final[i] = rd.arm.forward_kinematics(log.drive[-1, 0])
    return final, time.perf_counter() - t0


def bench(arm, *, n_naive: int = 8, n_engine: int = 2000, workers=None, seed: int = 0,
          weights_path=None, executor=None) -> dict:
    from .engine import ParallelEngine
    from .weights import display_path, load_weights
    weights = load_weights(weights_path, arm)
    config = weights.config
    naive_batch = candidates(weights, n_naive, seed)
    naive_final, naive_s = run_naive(naive_batch, config, arm)
    # the engine: the naive candidates, then enough more for a steady rate
    big = candidates(weights, n_engine, seed)
    with ParallelEngine(workers=workers, executor=executor, arm=arm, config=config,
                        hold_s=0.0) as engine:
        same = engine.run(naive_batch)
        engine.run(big.take(slice(0, engine.bank_size * engine.workers)))  # warm the workers
        t0 = time.perf_counter()
        out = engine.run(big)
        engine_s = time.perf_counter() - t0
        workers_used = engine.workers
        bank = engine.bank_size
        step = engine.local.time_step
    diff = np.linalg.norm(same.final_position_m - naive_final, axis=1)
    naive_rate = n_naive / naive_s
    engine_rate = n_engine / engine_s
    return dict(
        naive_rollouts_per_s=naive_rate, engine_rollouts_per_s=engine_rate,
        ratio=engine_rate / naive_rate, max_abs_difference_m=float(diff.max()),
        agree_within_m=AGREEMENT_M, agree=bool(diff.max() <= AGREEMENT_M),
        workers=workers_used, bank_size=bank, engine_time_step_s=step,
        rollout_duration_s=config.duration_s, naive_rollouts=n_naive,
        engine_rollouts=n_engine, engine_all_ok=bool(out.ok.all()), seed=seed, model=arm.name,
        engine_s_per_rollout_per_worker=engine_s * workers_used / n_engine,
        weights=display_path(weights.path))
