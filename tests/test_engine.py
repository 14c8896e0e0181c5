"""The rollout engine: banks equal single rollouts, divergence is contained, accuracy vs a fine
continuous reference (the accuracy study that fixes the 5 ms step)."""

import numpy as np
import pytest

from dmp_drake.arm import load_model
from dmp_drake.config import DmpConfig
from dmp_drake.diagram import build_diagram
from dmp_drake.engine import Batch, ParallelEngine, RolloutEngine
from dmp_drake.tasks import static_f2

CFG = DmpConfig()
ARM = load_model("planar2")
GOALS = np.array([[0.25, -0.05], [0.5, 0.05], [0.37, 0.01]])
LOADS = np.array([0.6, 0.3, 0.45])


@pytest.fixture(scope="module")
def engine():
    return RolloutEngine(arm=ARM, hold_s=1.0)


def batch(arm, f1_scale=0.0):
    f2 = np.array([static_f2(arm, CFG, g, m) for g, m in zip(GOALS, LOADS)])
    f1 = np.random.default_rng(0).normal(0, 30 * f1_scale + 1e-12, (len(GOALS), 2, CFG.n_f1))
    return Batch(GOALS, LOADS, f1, f2)


def test_bank_equals_single_rollouts(engine, arm):
    b = batch(arm, f1_scale=1.0)
    banked = engine.run(b)  # one bank of 50 arms (47 padding)
    single = RolloutEngine(arm=ARM, bank_size=1, hold_s=1.0)
    for i in range(len(b)):
        one = single.run(b.take([i]))
        np.testing.assert_allclose(banked.final_position_m[i], one.final_position_m[0], atol=1e-12)
        np.testing.assert_allclose(banked.hold_error_m[i], one.hold_error_m[0], atol=1e-12)


def test_process_pool_equals_in_process(engine, arm):
    b = batch(arm)
    big = Batch(np.tile(b.goals_m, (40, 1)), np.tile(b.loads_kg, 40), np.tile(b.f1, (40, 1, 1)),
                np.tile(b.f2, (40, 1, 1)))
    with ParallelEngine(workers=2, arm=ARM, hold_s=1.0) as pe:
        par = pe.run(big)
    seq = engine.run(big)
    np.testing.assert_array_equal(par.final_position_m, seq.final_position_m)


def test_nan_weights_and_divergent_rollouts_are_contained(engine, arm):
    b = batch(arm)
    clean = engine.run(b)
    bad = Batch(np.concatenate([b.goals_m, b.goals_m[:2]]), np.concatenate([b.loads_kg, [0.4, 0.4]]),
                np.concatenate([b.f1, b.f1[:2]]), np.concatenate([b.f2, b.f2[:2]]))
    bad.f2[3, 0, 0] = np.nan  # NaN weights
    bad.f2[4] = 1e200  # absurd weights: the simulation blows up
    out = engine.run(bad)
    assert list(out.ok) == [True, True, True, False, False]
    assert np.isinf(out.error_m[3:]).all() and np.isinf(out.hold_error_m[3:]).all()
    np.testing.assert_allclose(out.final_position_m[:3], clean.final_position_m, atol=1e-12)


def test_zero_forcing_accuracy_is_first_order_in_step(arm):
    """Discrete engine vs continuous radau3 at 1e-8 (f1 = f2 = 0: the link still moves at T)."""
    goal, load = np.array([0.25, 0.05]), 0.6
    ref = build_diagram(ARM, 1, time_step=None)
    ref.set_accuracy(1e-8)
    q = arm.inverse_kinematics(goal)
    zero = dict(goals_rad=q[None], loads_kg=[load], f1_weights=np.zeros((1, 2, CFG.n_f1)),
                f2_weights=np.zeros((1, 2, CFG.n_f2)), duration_s=CFG.duration_s)
    p_ref = arm.forward_kinematics(ref.run(**zero).drive[-1, 0])
    dev = []
    for h in (0.01, 0.005):
        log = build_diagram(ARM, 1, time_step=h).run(**zero)
        dev.append(np.linalg.norm(arm.forward_kinematics(log.drive[log.index_at(2.0), 0]) - p_ref))
    assert 1.7 < dev[0] / dev[1] < 2.3  # first order
    assert dev[1] < 0.35e-3


def test_any_executor_works(engine, arm):
    from concurrent.futures import ThreadPoolExecutor
    b = batch(arm)
    big = Batch(np.tile(b.goals_m, (20, 1)), np.tile(b.loads_kg, 20), np.tile(b.f1, (20, 1, 1)),
                np.tile(b.f2, (20, 1, 1)))
    with ThreadPoolExecutor(2) as pool, ParallelEngine(executor=pool, arm=ARM, hold_s=1.0) as pe:
        out = pe.run(big)
    np.testing.assert_array_equal(out.final_position_m, engine.run(big).final_position_m)
