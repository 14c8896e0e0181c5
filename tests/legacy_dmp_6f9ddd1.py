"""The DMP systems as they were before issue 9 (commit 6f9ddd1), frozen as the oracle of
``test_unconnected_goal_port_is_todays_dmp_bit_for_bit``, run beside today's on the same machine.
Stored bits are not portable: the golden numbers an earlier session stored (same code, same
pydrake and numpy) failed on another CPU (an AMD EPYC without AVX-512). With the equations of
the same commit (legacy_equations_6f9ddd1.py) it shares no code with today's; only this
docstring and the import of those equations differ from the original."""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

import legacy_equations_6f9ddd1 as eq


class _FeatureMemo:
    """Memo of basis features by phase value, for discrete mode.

    A discrete phase visits the same values in every rollout (x_n = x_0 r^n), so each step's
    features are computed once per Diagram instead of once per rollout. Keyed on the basis too,
    since centres and widths are parameters.
    """

    def __init__(self, features, limit: int = 8192):
        self._features = features
        self._memo: dict = {}
        self._limit = limit

    def __call__(self, x: float, centers: np.ndarray, widths: np.ndarray) -> np.ndarray:
        key = (x, centers.tobytes(), widths.tobytes())
        g = self._memo.get(key)
        if g is None:
            if len(self._memo) >= self._limit:
                self._memo.clear()
            g = self._memo[key] = self._features(x, centers, widths)
        return g


def _as_weights(weights, ndof: int, n_basis: int, what: str) -> np.ndarray:
    w = np.asarray(weights, dtype=float)
    if w.shape != (ndof, n_basis):
        raise ValueError(f"{what} weights must have shape ({ndof}, {n_basis}), got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError(f"{what} weights contain NaN or infinity")
    return w


def _as_basis(centers, widths, what: str) -> tuple[np.ndarray, np.ndarray]:
    c = np.asarray(centers, dtype=float).ravel()
    h = np.asarray(widths, dtype=float).ravel()
    if c.size == 0 or c.shape != h.shape:
        raise ValueError(f"{what}: centres and widths must be non-empty and of equal length, "
                         f"got {c.size} and {h.size}")
    if np.any(h < 0) or not np.all(np.isfinite(np.concatenate([c, h]))):
        raise ValueError(f"{what}: widths must be finite and >= 0, centres finite")
    return c, h


class CanonicalSystem(LeafSystem):
    """Phase x of eq. (2), ``tau dx/dt = -alpha_x x``, x(0) = 1; output port ``phase``.

    Parameters in the Context: [tau, alpha_x]. In discrete mode (step h) the port holds, during
    the step [t, t + h), the exact phase at the step's *midpoint*, x(t + h/2): the forcing terms
    computed from it are then held over the step at their midpoint value, which makes the
    discrete DMP second-order accurate (exponential midpoint rule) instead of first-order.
    """

    def __init__(self, *, tau: float, alpha_x: float, time_step: float | None = None):
        super().__init__()
        if tau <= 0 or alpha_x <= 0:
            raise ValueError(f"tau and alpha_x must be > 0, got tau={tau}, alpha_x={alpha_x}")
        self.time_step = time_step
        self._params = self.DeclareNumericParameter(BasicVector([tau, alpha_x]))
        if time_step is None:
            self.DeclareContinuousState(1)
            ticket = self.xc_ticket()
        else:
            self.DeclareDiscreteState(1)
            self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._discrete_update)
            ticket = self.xd_ticket()
        self.DeclareInitializationUnrestrictedUpdateEvent(self._reset)
        self.phase_output = self.DeclareVectorOutputPort(
            "phase", 1, self._calc_phase, prerequisites_of_calc={ticket})

    def _state(self, context):
        if self.time_step is None:
            return context.get_continuous_state_vector()
        return context.get_discrete_state(0)

    def _reset(self, context, state):
        if self.time_step is None:
            state.get_mutable_continuous_state().get_mutable_vector().SetAtIndex(0, 1.0)
        else:
            tau, alpha_x = context.get_numeric_parameter(0).get_value()
            x_mid = np.exp(-alpha_x * 0.5 * self.time_step / tau)
            state.get_mutable_discrete_state(0).SetAtIndex(0, x_mid)

    def DoCalcTimeDerivatives(self, context, derivatives):
        tau, alpha_x = context.get_numeric_parameter(0).get_value()
        x = context.get_continuous_state_vector().GetAtIndex(0)
        derivatives.get_mutable_vector().SetAtIndex(0, -alpha_x * x / tau)

    def _discrete_update(self, context, discrete_state):
        tau, alpha_x = context.get_numeric_parameter(0).get_value()
        x = context.get_discrete_state(0).GetAtIndex(0)
        discrete_state.get_mutable_vector(0).SetAtIndex(0, x * np.exp(-alpha_x * self.time_step / tau))

    def _calc_phase(self, context, output):
        output.SetAtIndex(0, self._state(context).GetAtIndex(0))


class DmpSystem(LeafSystem):
    """Transformation system of eq. (5) for ``ndof`` DOFs with f1 of eq. (3) and f2 as input.

    Input ports: ``phase`` (1), ``f2`` (ndof; zero when left unconnected).
    Output port: ``desired_state`` = [y, dy/dt] (2 ndof): the gear-side position and velocity.
    State: [y, z], reset to [start, 0] by ``Simulator.Initialize()``.
    Context parameters (set per rollout, no rebuild): ``goal``, ``start``, ``f1_weights``
    (ndof x N, row-major), ``f1_centers``, ``f1_widths``.

    A bank of K 2-DOF DMPs is one 2K-DOF DmpSystem: rows 2i, 2i+1 belong to DMP i.
    """

    def __init__(self, *, start, goal, tau: float, alpha_z: float, beta_z: float,
                 centers, widths, weights=None, time_step: float | None = None):
        super().__init__()
        start = np.asarray(start, dtype=float).ravel()
        goal = np.asarray(goal, dtype=float).ravel()
        if start.shape != goal.shape or start.size == 0:
            raise ValueError(f"start and goal must have the same, non-zero length; got "
                             f"{start.size} and {goal.size}")
        if tau <= 0:
            raise ValueError(f"tau must be > 0, got {tau}")
        centers, widths = _as_basis(centers, widths, "f1 basis")
        self.ndof = n = start.size
        self.n_basis = centers.size
        weights = np.zeros((n, self.n_basis)) if weights is None else weights
        weights = _as_weights(weights, n, self.n_basis, "f1")
        self.tau, self.alpha_z, self.beta_z = float(tau), float(alpha_z), float(beta_z)
        self.time_step = time_step
        self._f1_features = eq.f1_features if time_step is None else _FeatureMemo(eq.f1_features)

        self.goal_parameter = self.DeclareNumericParameter(BasicVector(goal))
        self.start_parameter = self.DeclareNumericParameter(BasicVector(start))
        self.weights_parameter = self.DeclareNumericParameter(BasicVector(weights.ravel()))
        self.centers_parameter = self.DeclareNumericParameter(BasicVector(centers))
        self.widths_parameter = self.DeclareNumericParameter(BasicVector(widths))

        self.phase_input = self.DeclareVectorInputPort("phase", 1)
        self.f2_input = self.DeclareVectorInputPort("f2", n)
        # Everything derived from the parameters alone, recomputed only when they change.
        self._derived = self.DeclareCacheEntry(
            "f1 weights scaled by (g - y0), basis, alpha_z beta_z g",
            ValueProducer(allocate=lambda: AbstractValue.Make(()), calc=self._calc_derived),
            prerequisites_of_calc={self.all_parameters_ticket()})
        if time_step is None:
            self.DeclareContinuousState(2 * n)
            ticket = self.xc_ticket()
        else:
            self._step = eq.DiscreteDmpStep.make(h=time_step, tau=tau, alpha_z=alpha_z,
                                                 beta_z=beta_z)
            self.DeclareDiscreteState(2 * n)
            self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._discrete_update)
            ticket = self.xd_ticket()
        self.DeclareInitializationUnrestrictedUpdateEvent(self._reset)
        self.desired_state_output = self.DeclareVectorOutputPort(
            "desired_state", 2 * n, self._calc_desired_state, prerequisites_of_calc={ticket})

    # -- per-rollout settings -----------------------------------------------------------------
    def set_goal(self, context, goal):
        context.get_mutable_numeric_parameter(self.goal_parameter).SetFromVector(
            np.asarray(goal, dtype=float).ravel())

    def set_start(self, context, start):
        context.get_mutable_numeric_parameter(self.start_parameter).SetFromVector(
            np.asarray(start, dtype=float).ravel())

    def set_weights(self, context, weights):
        w = _as_weights(weights, self.ndof, self.n_basis, "f1")
        context.get_mutable_numeric_parameter(self.weights_parameter).SetFromVector(w.ravel())

    def get_weights(self, context) -> np.ndarray:
        return context.get_numeric_parameter(self.weights_parameter).get_value().reshape(
            self.ndof, self.n_basis)

    # -- dynamics -------------------------------------------------------------------------------
    def _calc_derived(self, context, value) -> None:
        p = context.get_numeric_parameter
        goal = p(self.goal_parameter).get_value()
        w = p(self.weights_parameter).get_value().reshape(self.ndof, self.n_basis)
        scaled = w * (goal - p(self.start_parameter).get_value())[:, None]
        value.set_value((scaled, p(self.centers_parameter).get_value().copy(),
                         p(self.widths_parameter).get_value().copy(),
                         self.alpha_z * self.beta_z * goal))

    def _forcing(self, context) -> np.ndarray:
        """f1 + f2 at the current phase (eq. 5); f1 = (w . g(x)) (g - y0), eq. (3)."""
        scaled, centers, widths, _ = self._derived.Eval(context)
        forcing = scaled @ self._f1_features(self.phase_input.Eval(context)[0], centers, widths)
        if self.f2_input.HasValue(context):
            forcing = forcing + self.f2_input.Eval(context)
        return forcing

    def _reset(self, context, state):
        start = context.get_numeric_parameter(self.start_parameter).get_value()
        value = np.concatenate([start, np.zeros(self.ndof)])
        if self.time_step is None:
            state.get_mutable_continuous_state().get_mutable_vector().SetFromVector(value)
        else:
            state.get_mutable_discrete_state(0).SetFromVector(value)

    def DoCalcTimeDerivatives(self, context, derivatives):
        s = context.get_continuous_state_vector().CopyToVector()
        y, z = s[:self.ndof], s[self.ndof:]
        goal = context.get_numeric_parameter(self.goal_parameter).get_value()
        dy, dz = eq.dmp_derivatives(y, z, goal, self._forcing(context), tau=self.tau,
                                    alpha_z=self.alpha_z, beta_z=self.beta_z)
        derivatives.get_mutable_vector().SetFromVector(np.concatenate([dy, dz]))

    def _discrete_update(self, context, discrete_state):
        s = context.get_discrete_state(0).get_value()
        y, z = s[:self.ndof], s[self.ndof:]
        u = self._derived.Eval(context)[3] + self._forcing(context)
        y1, z1 = self._step(y, z, u)
        discrete_state.get_mutable_vector(0).SetFromVector(np.concatenate([y1, z1]))

    def _calc_desired_state(self, context, output):
        if self.time_step is None:
            s = context.get_continuous_state_vector().CopyToVector()
        else:
            s = context.get_discrete_state(0).get_value()
        n = self.ndof
        output.SetFromVector(np.concatenate([s[:n], s[n:] / self.tau]))


class Mixer(LeafSystem):
    """Mixture of K trained f2 functions, eqs. (6)-(8): output ``f2`` = sum_k b_k f2_k(x).

    Input port ``phase``; output port ``f2`` (ndof). Context parameters: ``node_weights``
    (K x ndof x M, row-major), ``coefficients`` b (K), ``f2_centers``, ``f2_widths``. All nodes
    share one basis, so the mixture equals a single f2 whose weights are sum_k b_k W_k.
    """

    def __init__(self, *, node_weights, centers, widths, coefficients=None):
        super().__init__()
        # the Mixer has no time step of its own: memoise, bounded, whatever feeds its phase
        self._f2_features = _FeatureMemo(eq.f2_features)
        centers, widths = _as_basis(centers, widths, "f2 basis")
        w = np.asarray(node_weights, dtype=float)
        if w.ndim == 2:
            w = w[None]
        if w.ndim != 3 or w.shape[0] == 0:
            raise ValueError(f"a Mixer needs at least one node of f2 weights shaped "
                             f"(K, ndof, M); got shape {np.shape(node_weights)}")
        self.n_nodes, self.ndof, m = w.shape
        if m != centers.size:
            raise ValueError(f"f2 weights have {m} columns but the basis has {centers.size}")
        if not np.all(np.isfinite(w)):
            raise ValueError("f2 weights contain NaN or infinity")
        self.n_basis = m
        b = np.full(self.n_nodes, 1.0 / self.n_nodes) if coefficients is None else coefficients
        self.weights_parameter = self.DeclareNumericParameter(BasicVector(w.ravel()))
        self.coefficients_parameter = self.DeclareNumericParameter(
            BasicVector(self._check_coefficients(b)))
        self.centers_parameter = self.DeclareNumericParameter(BasicVector(centers))
        self.widths_parameter = self.DeclareNumericParameter(BasicVector(widths))
        self.phase_input = self.DeclareVectorInputPort("phase", 1)
        self._mixed = self.DeclareCacheEntry(
            "mixed f2 weights sum_k b_k W_k and the basis",
            ValueProducer(allocate=lambda: AbstractValue.Make(()), calc=self._calc_mixed),
            prerequisites_of_calc={self.all_parameters_ticket()})
        self.f2_output = self.DeclareVectorOutputPort(
            "f2", self.ndof, self._calc_f2,
            prerequisites_of_calc={self.phase_input.ticket(), self.all_parameters_ticket()})

    def _check_coefficients(self, b) -> np.ndarray:
        b = np.asarray(b, dtype=float).ravel()
        if b.shape != (self.n_nodes,) or not np.all(np.isfinite(b)):
            raise ValueError(f"mixing coefficients must be {self.n_nodes} finite numbers, "
                             f"got shape {b.shape}")
        return b

    def set_coefficients(self, context, b):
        context.get_mutable_numeric_parameter(self.coefficients_parameter).SetFromVector(
            self._check_coefficients(b))

    def set_node_weights(self, context, node_weights):
        w = np.asarray(node_weights, dtype=float).reshape(-1)
        if w.size != self.n_nodes * self.ndof * self.n_basis or not np.all(np.isfinite(w)):
            raise ValueError(f"node weights must be {self.n_nodes} x {self.ndof} x "
                             f"{self.n_basis} finite numbers, got {np.shape(node_weights)}")
        context.get_mutable_numeric_parameter(self.weights_parameter).SetFromVector(w)

    def mixed_weights(self, context) -> np.ndarray:
        """sum_k b_k W_k, shape (ndof, M)."""
        p = context.get_numeric_parameter
        w = p(self.weights_parameter).get_value().reshape(self.n_nodes, self.ndof, self.n_basis)
        return np.tensordot(p(self.coefficients_parameter).get_value(), w, axes=1)

    def _calc_mixed(self, context, value) -> None:
        p = context.get_numeric_parameter
        value.set_value((self.mixed_weights(context), p(self.centers_parameter).get_value().copy(),
                         p(self.widths_parameter).get_value().copy()))

    def _calc_f2(self, context, output):
        w, centers, widths = self._mixed.Eval(context)
        output.SetFromVector(w @ self._f2_features(self.phase_input.Eval(context)[0], centers,
                                                   widths))
