"""The rollout engine: banks equal single rollouts, divergence is contained, accuracy vs a fine
continuous reference (the accuracy study that fixes the 5 ms step)."""

import numpy as np
import pytest

from dmp_drake.arm.loading import load_model
from dmp_drake.core.config import DmpConfig
from dmp_drake.sim.banks import build_dmp_bank, build_open_loop_bank
from dmp_drake.sim.engine import Batch, RolloutEngine
from dmp_drake.sim.parallel import ParallelEngine
from dmp_drake.learning.tasks import static_f2

#: Drake rollouts, subprocesses, notebooks or a browser: the slow tier.
pytestmark = pytest.mark.slow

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


def test_an_error_mid_batch_kills_the_workers_and_joins_the_pools_threads(arm):
    """Leaving the ``with`` on an exception kills the workers and waits for the pool's manager
    thread: one left running closes its wake-up pipe while the interpreter's exit hook writes
    to it, a stray traceback after the error's one line."""
    b = batch(arm)
    big = Batch(np.tile(b.goals_m, (200, 1)), np.tile(b.loads_kg, 200),
                np.tile(b.f1, (200, 1, 1)), np.tile(b.f2, (200, 1, 1)))
    with pytest.raises(RuntimeError, match="stop here"):
        with ParallelEngine(workers=2, arm=ARM, hold_s=1.0) as pe:
            pool = pe.executor
            chunks = pe.submit(big)
            procs = list(pool._processes.values())
            raise RuntimeError("stop here")
    assert pe.executor is None and len(procs) == 2
    assert not any(p.is_alive() for p in procs)
    assert [p.exitcode for p in procs] == [-9, -9]  # killed, not left to finish the batch
    assert not any(t.name.startswith(("ExecutorManagerThread", "QueueFeederThread"))
                   and t.is_alive() for t in __import__("threading").enumerate())
    assert not all(f.done() and not f.cancelled() and f.exception() is None
                   for _, _, f in chunks)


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
    ref = build_dmp_bank(ARM, 1, time_step=None)
    ref.set_accuracy(1e-8)
    q = arm.inverse_kinematics(goal)
    zero = dict(goals_rad=q[None], loads_kg=[load], f1_weights=np.zeros((1, 2, CFG.n_f1)),
                f2_weights=np.zeros((1, 2, CFG.n_f2)), duration_s=CFG.duration_s)
    p_ref = arm.forward_kinematics(ref.run(**zero).drive[-1, 0])
    dev = []
    for h in (0.01, 0.005):
        log = build_dmp_bank(ARM, 1, time_step=h).run(**zero)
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


def test_open_loop_gear_table_is_the_dmp_systems_bit_for_bit(arm):
    """The engine plays the DMP from a GearTable (no DMP systems in the loop): every logged
    gear and drive sample equals the CanonicalSystem -> DmpSystem -> Mixer Diagram's, at both
    steps of the Richardson pair, with random f1 and the goals' f2."""
    b = batch(arm, f1_scale=1.0)
    goals = np.array([ARM.inverse_kinematics(g) for g in b.goals_m])
    for h in (0.01, 0.02):
        logs = []
        for build in (build_open_loop_bank, build_dmp_bank):
            rd = build(ARM, len(b), config=CFG, time_step=h)
            logs.append(rd.run(goals_rad=goals, loads_kg=b.loads_kg, f1_weights=b.f1,
                               f2_weights=b.f2, duration_s=3.0))
        table, systems = logs
        assert table.t.size == systems.t.size == int(round(3.0 / h)) + 1
        for name in ("gear", "gear_velocity", "drive", "drive_velocity"):
            np.testing.assert_array_equal(getattr(table, name), getattr(systems, name))
        assert np.ptp(table.drive) > 0.5  # the arms really moved
    ol, loop = RolloutEngine(arm=ARM), RolloutEngine(arm=ARM, open_loop=False)
    np.testing.assert_array_equal(ol.run(b).final_position_m, loop.run(b).final_position_m)


def test_a_gear_table_of_the_wrong_shape_is_refused():
    from dmp_drake.core.gear_table import GearTable
    table = GearTable(ndof=4, time_step=0.01)
    with pytest.raises(ValueError, match="rows of 8"):
        table.set_table(table.CreateDefaultContext(), np.zeros((10, 6)))


def test_lagged_and_sap_approximations_step_the_contact_free_arms_identically(arm, monkeypatch):
    """Without contact SAP's "lagged" approximation steps the arms exactly as "sap" (so
    ``diagram.DISCRETE_APPROXIMATION`` is free to be either)."""
    import dmp_drake.arm.plant as diagram
    b = batch(arm, f1_scale=1.0)
    goals = np.array([ARM.inverse_kinematics(g) for g in b.goals_m])
    drives = []
    for approx in ("lagged", "sap"):
        monkeypatch.setattr(diagram, "DISCRETE_APPROXIMATION", approx)
        rd = build_open_loop_bank(ARM, len(b), config=CFG, time_step=0.01)
        assert approx in str(rd.plant.get_discrete_contact_approximation()).lower()
        drives.append(rd.run(goals_rad=goals, loads_kg=b.loads_kg, f1_weights=b.f1,
                             f2_weights=b.f2, duration_s=2.0).drive)
    np.testing.assert_array_equal(drives[0], drives[1])
