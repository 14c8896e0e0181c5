"""The Gauss-Newton fit of the node residuals, against a rollout engine whose errors are an
affine function of each context's f2 (known exactly, so the fitted residuals have an
independent oracle: the ridge least-squares solution written out here)."""

import numpy as np
import pytest

from dmp_drake.arm.loading import load_model
from dmp_drake.core.grid import NodeGrid
from dmp_drake.errors import CheckpointError, TrainingError
from dmp_drake.learning.fit import FitSettings, MixtureFit, fit_contexts, fit_rollouts
from dmp_drake.learning.weights import TrainedWeights
from dmp_drake.sim.engine import Outcome

ARM = load_model("planar2")
GRID = NodeGrid(((0.25, 0.5), (-0.05, 0.05)), (0.3, 0.6), mixing="residual")


class AffineEngine:
    """p(T) - g = A_j f2 + c_j and p(T + hold) - g = A'_j f2 + c'_j per context j (goal and
    load), f2 flattened; the matrices are drawn once per context from its coordinates."""

    def __init__(self, n_weights, scale_m=1e-5, offset_m=3e-4, violation=None):
        self.n_weights, self.scale, self.offset = n_weights, scale_m, offset_m
        self.violation = violation
        self.runs = 0

    def model(self, goal, load):
        seed = int(abs(hash((round(goal[0], 9), round(goal[1], 9), round(load, 9)))) % 2**32)
        rng = np.random.default_rng(seed)
        return (self.scale * rng.normal(size=(4, self.n_weights)),
                self.offset * rng.normal(size=4))

    def run(self, batch):
        rows = []
        for g, m, f2 in zip(batch.goals_m, batch.loads_kg, batch.f2):
            a, c = self.model(g, m)
            rows.append(a @ f2.ravel() + c)
        rows = np.array(rows)
        self.runs += len(rows)
        n = len(rows)
        viol = np.zeros(n) if self.violation is None else self.violation(batch)
        return Outcome(final_position_m=batch.goals_m + rows[:, :2],
                       hold_position_m=batch.goals_m + rows[:, 2:],
                       error_m=np.linalg.norm(rows[:, :2], axis=1),
                       hold_error_m=np.linalg.norm(rows[:, 2:], axis=1),
                       settle_error_m=np.zeros(n), joint_limit_violation_rad=viol,
                       ok=np.ones(n, dtype=bool))


def _weights(mixing="residual"):
    rng = np.random.default_rng(1)
    grid = GRID.with_mixing(mixing)
    f2 = 40.0 + rng.normal(0.0, 3.0, (grid.n_nodes, 2, 12))
    return TrainedWeights(f1=rng.normal(size=(2, 10)), f2=f2, grid=grid, arm=ARM)


def _oracle(weights, fit, engine):
    """The ridge least-squares residuals: min sum_j |A_j f2_j + c_j|^2 (mm) + ridge |dR|^2."""
    rows, rhs = [], []
    k = weights.grid.n_nodes
    for j, (g, m) in enumerate(zip(fit.goals_m, fit.loads_kg)):
        a, c = engine.model(g, m)
        a, c = 1e3 * a, 1e3 * c
        base = fit.base[j].ravel() + np.tensordot(fit.b[j], fit.start_residuals, axes=1).ravel()
        rows.append(np.kron(fit.b[j][None, :], a))
        rhs.append(-(a @ base + c))
    a = np.vstack(rows)
    lhs = a.T @ a + fit.settings.ridge * np.eye(a.shape[1])
    step = np.linalg.solve(lhs, a.T @ np.concatenate(rhs))
    return fit.start_residuals + step.reshape(k, 2, 12)


def _objective(fit, engine, residuals):
    f2 = fit.base + np.tensordot(fit.b, residuals, axes=1)
    total = 0.0
    for g, m, f in zip(fit.goals_m, fit.loads_kg, f2):
        a, c = engine.model(g, m)
        total += float(np.sum((1e3 * (a @ f.ravel() + c)) ** 2))
    return total


def test_contexts_are_the_lattice_over_the_extent_with_2n_plus_1_points_per_axis():
    goals, loads = fit_contexts(GRID, FitSettings(iterations=1))
    assert len(goals) == 5 * 5 * 3
    assert sorted(set(goals[:, 0])) == pytest.approx([0.25, 0.3125, 0.375, 0.4375, 0.5])
    assert sorted(set(loads)) == pytest.approx([0.3, 0.45, 0.6])
    goals, loads = fit_contexts(GRID, FitSettings(iterations=1, points=3, loads=2))
    assert len(goals) == 18 and sorted(set(goals[:, 1])) == pytest.approx([-0.05, 0.0, 0.05])
    wide = NodeGrid(((0.25, 0.375, 0.5), (0.0,)), (0.3, 0.6),
                    extent=((0.25, 0.5), (-0.05, 0.05), (0.3, 0.6)))
    goals, _ = fit_contexts(wide, FitSettings(iterations=1))
    assert len(set(goals[:, 0])) == 7 and len(set(goals[:, 1])) == 3  # a 1-node axis: 3


@pytest.mark.parametrize("mixing", ["residual", "multilinear"])
def test_one_step_on_an_affine_model_is_the_ridge_least_squares_solution(mixing):
    w = _weights(mixing)
    settings = FitSettings(iterations=1, points=3, loads=2, step=0.7)
    engine = AffineEngine(24, scale_m=1e-4)
    fit = MixtureFit(w, settings)
    fit.run(engine)
    expect = _oracle(w, fit, engine)
    assert np.abs(fit.residuals - expect).max() < 1e-6 * np.abs(expect).max()
    # the objective kept is the sum of squared errors (mm) the oracle's residuals give
    start, end = _objective(fit, engine, fit.start_residuals), _objective(fit, engine, expect)
    assert fit.history[0]["kept"] and end < 0.5 * start
    assert fit.history[0]["objective_mm2"] == pytest.approx(end, rel=1e-9)
    assert engine.runs == fit.rollouts == fit_rollouts(w.grid, 24, settings)
    # the node f2 the weights keep give the fitted residuals back under the same mixing
    back = TrainedWeights(w.f1, fit.node_f2(), w.grid, w.config, arm=ARM)
    got = back.residuals() if mixing == "residual" else back.f2
    assert np.allclose(got, fit.residuals, atol=1e-9)


def test_the_fit_reaches_the_contexts_and_stops_when_no_step_lowers_the_objective():
    w = _weights()
    engine = AffineEngine(24, offset_m=1e-3)
    fit = MixtureFit(w, FitSettings(iterations=6, points=3, loads=2, ridge=1e-6))
    fit.run(engine)
    errors = [h["max_error_mm"] for h in fit.history if h["kept"]]
    # 18 contexts x 4 equations, 8 nodes x 24 unknowns: an exact fit exists; reached to 1 um
    assert errors == sorted(errors, reverse=True) and errors[-1] < 1e-3


def _violating(fit, limit=2.0):
    """Any f2 more than ``limit`` units from its context's start violates a joint limit."""
    start = fit.base + np.tensordot(fit.b, fit.start_residuals, axes=1)

    def violation(batch):
        reps = len(batch.f2) // len(start)
        far = np.abs(batch.f2 - np.repeat(start, reps, axis=0)).max(axis=(1, 2)) > limit
        return np.where(far, 0.01, 0.0)
    return start, violation


def test_a_step_that_violates_a_joint_limit_is_refused_and_the_ridge_grows():
    w = _weights()
    fit = MixtureFit(w, FitSettings(iterations=1, points=3, loads=2, ridge=1e-6))
    start, violation = _violating(fit)
    fit.run(AffineEngine(24, offset_m=1e-3, violation=violation))
    h = fit.history[0]
    moved = np.abs(fit.base + np.tensordot(fit.b, fit.residuals, axes=1) - start).max()
    # the undamped step (tens of units) was refused; each try tenfold the ridge, until one
    # small enough stayed inside the limit and lowered the objective
    tries = int(round(np.log10(h["ridge"] / 1e-6))) + 1
    assert h["kept"] and tries >= 2 and 0.0 < moved <= 2.0
    assert h["next_ridge"] == pytest.approx(h["ridge"] / 10)
    assert fit.rollouts == 18 * 25 + 18 * tries  # the Jacobians, then one pass per try
    free = MixtureFit(w, FitSettings(iterations=1, points=3, loads=2, ridge=1e-6))
    free.run(AffineEngine(24, offset_m=1e-3))
    assert free.history[0]["ridge"] == 1e-6 and free.rollouts == 18 * 26  # kept at once


def test_the_contexts_get_the_mixture_of_the_weights():
    """What the fit rolls out at a context is the f2 the weights mix there (an independent
    path: TrainedWeights.mixed_f2), for both mixings."""
    for mixing in ("residual", "multilinear"):
        w = _weights(mixing)
        fit = MixtureFit(w, FitSettings(iterations=1, points=3, loads=3))
        f2 = fit.base + np.tensordot(fit.b, fit.start_residuals, axes=1)
        for j, (g, m) in enumerate(zip(fit.goals_m, fit.loads_kg)):
            assert np.allclose(f2[j], w.mixed_f2(g, m), atol=1e-9)


def test_a_diverged_context_stops_the_fit_and_a_foreign_checkpoint_is_refused():
    w = _weights()

    class Diverging(AffineEngine):
        def run(self, batch):
            out = super().run(batch)
            out.ok[0] = False
            return out
    with pytest.raises(TrainingError, match="diverged"):
        MixtureFit(w, FitSettings(iterations=1, points=2, loads=2)).run(Diverging(24))
    fit = MixtureFit(w, FitSettings(iterations=1, points=2, loads=2))
    state = fit.state_dict()
    with pytest.raises(CheckpointError, match="another grid"):
        fit.load_state_dict(dict(state, residuals=np.zeros((3, 2, 12))))
    with pytest.raises(CheckpointError, match="corrupt"):
        fit.load_state_dict({k: v for k, v in state.items() if k != "history"})


def test_bad_settings_and_a_fit_without_iterations_are_refused():
    for bad in (dict(iterations=-1), dict(iterations=101), dict(points=1), dict(loads=1),
                dict(step=0.0), dict(ridge=float("nan"))):
        with pytest.raises(TrainingError):
            FitSettings(**bad)
    with pytest.raises(TrainingError, match="at least one iteration"):
        MixtureFit(_weights(), FitSettings())


def test_a_checkpointed_fit_resumes_to_the_same_residuals_ridge_and_counts():
    w = _weights()
    settings = FitSettings(iterations=3, points=3, loads=2, ridge=1e-6)

    def engine(fit):
        return AffineEngine(24, offset_m=1e-3, violation=_violating(fit)[1])
    whole = MixtureFit(w, settings)
    whole.run(engine(whole))
    assert whole.history[0]["ridge"] > settings.ridge  # a refused step: the ridge carries over
    states = []
    part = MixtureFit(w, settings)
    part.run(engine(part), on_iteration=lambda f: states.append(f.state_dict()))
    resumed = MixtureFit(w, settings)
    resumed.load_state_dict(states[0])
    resumed.run(engine(resumed))
    assert np.array_equal(resumed.residuals, whole.residuals)
    assert resumed.history == whole.history and resumed.rollouts == whole.rollouts
    record = resumed.record()
    assert record["start_max_error_mm"] > record["history"][-1]["max_error_mm"]
    # a finished fit resumed runs nothing more
    done = MixtureFit(w, settings)
    done.load_state_dict(states[-1])
    counting = engine(done)
    done.run(counting)
    assert counting.runs == 0 and np.array_equal(done.residuals, whole.residuals)
