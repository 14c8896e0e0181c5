"""Fitting the node residuals where the mixture is used: a Gauss-Newton stage after PI2.

PI2 trains every node alone, at its own goal and load; between the nodes the mixture
f2(g, m) = S(g, m) + sum_k b_k(g, m) R_k (residual mixing; plain mixing has S = 0 and R_k the
node f2) is then only as good as linear interpolation of what the nodes learnt. A node's f2
has far more freedom (n_joints x n_f2 weights) than its two errors at T and T + hold pin down,
and PI2 leaves that freedom where its exploration noise put it, so neighbouring nodes need not
agree on it. This stage uses the freedom: it moves all node residuals together so that the
mixture reaches the target at a lattice of **contexts** (goals and loads over the grid's
extent, between and on the nodes).

The model is the rollout itself (Drake, through the rollout engine). At a context j the
task-space errors e_j = (p(T) - g, p(T + hold) - g) are a smooth function of that context's
f2 weights; their Jacobian J_j (2 d x n_joints n_f2) is taken by forward differences of
``step`` in each weight (n_joints n_f2 + 1 rollouts per context). The f2 at context j is
linear in the residuals, df2_j = sum_k b_jk dR_k, so one Gauss-Newton step solves

    min over dR   sum_j | e_j + J_j sum_k b_jk dR_k |^2  +  ridge |dR|^2      (errors in mm)

by least squares (the ridge keeps the nodes near what PI2 found where the contexts leave a
direction free). A step is kept only if the objective -- the sum of squared errors in mm plus
(``VIOLATION_COST_PER_RAD`` x the drive side's largest joint-limit violation)^2 per context --
falls; otherwise the ridge grows tenfold and the step is solved again from the same Jacobians
(Levenberg-Marquardt). The stage is deterministic: no noise, so a resumed fit is the same fit.
"""

from __future__ import annotations

import itertools
import sys
import time
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import CheckpointError, TrainingError
from ..sim.engine import Batch
from .tasks import MM, VIOLATION_COST_PER_RAD

#: The ridge beyond which no step is tried: the objective does not fall, the fit stops.
MAX_RIDGE = 1e12


@dataclass(frozen=True)
class FitSettings:
    """The Gauss-Newton stage: ``iterations`` linearisations (0: no stage); contexts on a
    lattice over the grid's extent with ``points`` per goal axis (0: 2 n + 1 for an axis of n
    nodes, the nodes' cells halved twice over) and ``loads`` over the load range; the
    finite-difference ``step`` in f2 weight units and the ``ridge`` in mm^2 per (weight unit)^2
    (a unit change of one weight costs as much as sqrt(ridge) mm of error at one context)."""

    iterations: int = 0
    points: int = 0
    loads: int = 3
    step: float = 0.5
    ridge: float = 0.01

    def __post_init__(self):
        if not 0 <= self.iterations <= 100:
            raise TrainingError(f"fit iterations must lie in [0, 100], got {self.iterations}")
        if self.points != 0 and not 2 <= self.points <= 41:
            raise TrainingError(f"fit points per axis must be 0 (default) or lie in [2, 41], "
                                f"got {self.points}")
        if not 2 <= self.loads <= 41:
            raise TrainingError(f"fit loads must lie in [2, 41], got {self.loads}")
        if not (self.step > 0 and self.ridge > 0 and np.isfinite(self.step)
                and np.isfinite(self.ridge)):
            raise TrainingError("fit step and ridge must be finite and > 0")

    def record(self) -> dict:
        return asdict(self)


def fit_contexts(grid, settings: FitSettings) -> tuple[np.ndarray, np.ndarray]:
    """(goals (J, d) m, loads (J,) kg): the lattice over ``grid``'s extent (ends included; a
    grid's extent is never of zero width)."""
    axes = [np.linspace(lo, hi, settings.points or 2 * len(nodes) + 1)
            for (lo, hi), nodes in zip(grid.goal_extent, grid.goal_axes)]
    points = np.array(list(itertools.product(*axes, np.linspace(*grid.load_range_kg,
                                                                  settings.loads))))
    return points[:, :-1].copy(), points[:, -1].copy()


def fit_rollouts(grid, n_weights: int, settings: FitSettings) -> int:
    """Rollouts of a fit whose every first step is kept and which runs all its iterations: per
    iteration the contexts' base and perturbed rollouts (n_weights + 1 each) and the step's
    evaluation (one each). Each refused step adds one evaluation per context; a fit that stops
    early (no step lowers the objective) runs fewer."""
    goals, _ = fit_contexts(grid, settings)
    return settings.iterations * len(goals) * (n_weights + 2)


class MixtureFit:
    """The Gauss-Newton fit of the node residuals ``residuals`` (K, n, M) of ``weights``'s
    grid (see the module docstring); ``base`` (J, n, M) is what the mixture adds at each
    context (the static compensation for residual mixing, zero for plain mixing)."""

    def __init__(self, weights, settings: FitSettings):
        if settings.iterations < 1:
            raise TrainingError("a fit needs at least one iteration")
        self.weights, self.settings = weights, settings
        self.goals_m, self.loads_kg = fit_contexts(weights.grid, settings)
        self.b = weights.grid.coefficients_many(self.goals_m, self.loads_kg)  # (J, K)
        if weights.mixing == "residual":
            self.base = np.array([weights.static.f2(g, m) for g, m in zip(self.goals_m,
                                                                           self.loads_kg)])
            self.residuals = weights.residuals().copy()
        else:
            self.base = np.zeros((len(self.loads_kg),) + weights.f2.shape[1:])
            self.residuals = weights.f2.copy()
        self.start_residuals = self.residuals.copy()
        self.rollouts = 0
        self.seconds = 0.0
        self.start: dict | None = None  # the largest errors before the first step
        self.history: list[dict] = []

    # -- one context batch ----------------------------------------------------------------------
    def _f2(self, residuals) -> np.ndarray:
        return self.base + np.tensordot(self.b, residuals, axes=1)

    def _run(self, engine, f2) -> tuple[np.ndarray, np.ndarray]:
        """(errors (J', 2 d) m, objective terms (J',) mm^2) of the rollouts of ``f2`` (J', n, M),
        the contexts repeated as often as ``f2`` has rows per context."""
        reps = len(f2) // len(self.loads_kg)
        goals = np.repeat(self.goals_m, reps, axis=0)
        out = engine.run(Batch(goals, np.repeat(self.loads_kg, reps), self.weights.f1, f2))
        self.rollouts += len(f2)
        errors = np.concatenate([out.final_position_m - goals, out.hold_position_m - goals],
                                axis=1)
        bad = ~np.isfinite(errors).all(axis=1) | ~out.ok
        terms = (MM * errors) ** 2
        terms = terms.sum(axis=1) + (VIOLATION_COST_PER_RAD * out.joint_limit_violation_rad) ** 2
        return np.where(bad[:, None], np.nan, errors), np.where(bad, np.inf, terms)

    def _jacobians(self, engine) -> tuple[np.ndarray, np.ndarray, float]:
        """(errors (J, 2 d) mm, Jacobians (J, 2 d, P) mm per unit, objective) at the current
        residuals."""
        f2 = self._f2(self.residuals)
        j, n, m = f2.shape
        p = n * m
        pert = np.repeat(f2[:, None], p + 1, axis=1).reshape(j, p + 1, p)
        pert[:, 1:] += self.settings.step * np.eye(p)[None]
        errors, terms = self._run(engine, pert.reshape(-1, n, m))
        if not np.all(np.isfinite(terms)):
            raise TrainingError("a fit rollout diverged at the contexts; fit from weights "
                                "whose nodes hold (train the nodes first)")
        errors = MM * errors.reshape(j, p + 1, -1)
        e0 = errors[:, 0]
        jac = (errors[:, 1:] - e0[:, None]).transpose(0, 2, 1) / self.settings.step
        return e0, jac, float(terms.reshape(j, p + 1)[:, 0].sum())

    def _normal_equations(self, e0, jac) -> tuple[np.ndarray, np.ndarray]:
        """(A^T A, -A^T e) of the linearised problem, A the errors' Jacobian with respect to
        every node's residual (J 2 d x K P); once per linearisation, whatever the ridges tried."""
        j, d, p = jac.shape
        k = self.b.shape[1]
        a = np.einsum("jk,jdp->jdkp", self.b, jac).reshape(j * d, k * p)
        return a.T @ a, -a.T @ e0.reshape(-1)

    def _solve(self, normal, ridge) -> np.ndarray:
        """The Gauss-Newton step dR (K, n, M) for the ridge ``ridge``."""
        ata, rhs = normal
        step = np.linalg.solve(ata + ridge * np.eye(len(ata)), rhs)
        return step.reshape(self.residuals.shape)

    # -- the stage ------------------------------------------------------------------------------
    def run(self, engine, *, on_iteration=None) -> np.ndarray:
        """Iterate from where the history ends (a resumed fit's) to ``iterations`` or until no
        step lowers the objective; the fitted residuals. ``on_iteration(self)`` after each
        iteration (for checkpoints)."""
        if self.history and not self.history[-1]["kept"]:
            return self.residuals
        ridge = self.history[-1]["next_ridge"] if self.history else self.settings.ridge
        for it in range(len(self.history), self.settings.iterations):
            t0 = time.perf_counter()
            e0, jac, objective = self._jacobians(engine)
            if self.start is None:
                self.start = {f"start_{k}": v for k, v in self._maxima(e0).items()}
            self._log(it, e0)
            normal = self._normal_equations(e0, jac)
            kept, used, tried = None, ridge, ridge
            while kept is None and used <= MAX_RIDGE:
                tried = used
                trial = self.residuals + self._solve(normal, used)
                errors, terms = self._run(engine, self._f2(trial))
                if np.all(np.isfinite(terms)) and terms.sum() < objective:
                    kept = (trial, MM * errors, float(terms.sum()))
                else:
                    used *= 10.0
            if kept is not None:
                self.residuals, e0, objective = kept
            ridge = max(tried / 10.0, self.settings.ridge)  # the next iteration's first try
            self.history.append(dict(iteration=it + 1, objective_mm2=objective, ridge=tried,
                                     next_ridge=ridge, kept=kept is not None,
                                     **self._maxima(e0)))
            self.seconds += time.perf_counter() - t0
            if on_iteration is not None:
                on_iteration(self)
            if kept is None:  # no step lowers the objective: converged
                break
        return self.residuals

    @staticmethod
    def _maxima(e_mm) -> dict:
        d = e_mm.shape[1] // 2
        return dict(max_error_mm=float(np.linalg.norm(e_mm[:, :d], axis=1).max()),
                    max_hold_error_mm=float(np.linalg.norm(e_mm[:, d:], axis=1).max()))

    def _log(self, it, e0) -> None:
        m = self._maxima(e0)
        print(f"fit over {len(self.loads_kg)} contexts: iteration {it + 1}/"
              f"{self.settings.iterations} linearised, max error at T {m['max_error_mm']:.3f} mm, "
              f"at T + hold {m['max_hold_error_mm']:.3f} mm, {self.rollouts} rollouts",
              file=sys.stderr, flush=True)

    def node_f2(self) -> np.ndarray:
        """The node f2 (K, n, M) the fitted residuals give (what weights files store)."""
        if self.weights.mixing == "residual":
            return self.weights.f2 - self.start_residuals + self.residuals
        return self.residuals.copy()

    def record(self) -> dict:
        """What the weights' metadata keep of the fit."""
        return dict(self.settings.record(), contexts=len(self.loads_kg), rollouts=self.rollouts,
                    seconds=round(self.seconds, 1), **(self.start or {}),
                    history=list(self.history))

    # -- checkpoints ----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return dict(residuals=self.residuals.copy(), rollouts=self.rollouts,
                    seconds=self.seconds, start=self.start, history=list(self.history))

    def load_state_dict(self, state: dict) -> None:
        try:
            residuals = np.array(state["residuals"], dtype=float)
            rollouts, seconds = int(state["rollouts"]), float(state["seconds"])
            start = None if state["start"] is None else dict(state["start"])
            history = [dict(h) for h in state["history"]]
        except (KeyError, TypeError, ValueError) as e:
            raise CheckpointError(f"the checkpoint's fit is corrupt ({e}); pass --restart") \
                from None
        if residuals.shape != self.residuals.shape:
            raise CheckpointError("the checkpoint's fit holds another grid; pass --restart")
        self.residuals, self.rollouts, self.seconds = residuals, rollouts, seconds
        self.start, self.history = start, history
