"""Drake LeafSystems of the extended DMP: canonical system, transformation system, f2 mixer.

All three work continuous-time (``time_step=None``: state integrated by the Simulator, for
continuous plants and reference runs) or discrete-time (``time_step=h``: exact per-step updates
that share the period of a discrete MultibodyPlant, which is what the fast rollout engine uses).
Weights, goals and starts are numeric parameters in the Context, so one built Diagram serves
every rollout: set the parameters, reset time, ``Simulator.Initialize()``, ``AdvanceTo()``.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (BasicVector, Diagram, DiagramBuilder, LeafSystem,
                                       NumericParameterIndex, ValueProducer)
from pydrake.systems.primitives import DiscreteTimeIntegrator, Multiplexer

from . import equations as eq
from .config import DmpConfig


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
            x_mid = eq.discrete_phase_constants(self.time_step, tau, alpha_x)[0]
            state.get_mutable_discrete_state(0).SetAtIndex(0, x_mid)

    def DoCalcTimeDerivatives(self, context, derivatives):
        tau, alpha_x = context.get_numeric_parameter(0).get_value()
        x = context.get_continuous_state_vector().GetAtIndex(0)
        derivatives.get_mutable_vector().SetAtIndex(0, -alpha_x * x / tau)

    def _discrete_update(self, context, discrete_state):
        tau, alpha_x = context.get_numeric_parameter(0).get_value()
        x = context.get_discrete_state(0).GetAtIndex(0)
        decay = eq.discrete_phase_constants(self.time_step, tau, alpha_x)[1]
        discrete_state.get_mutable_vector(0).SetAtIndex(0, x * decay)

    def _calc_phase(self, context, output):
        output.SetAtIndex(0, self._state(context).GetAtIndex(0))


class DmpSystem(LeafSystem):
    """Transformation system of eq. (5) for ``ndof`` DOFs with f1 of eq. (3) and f2 as input.

    Input ports: ``phase`` (1), ``f2`` (ndof; zero when left unconnected), ``goal`` (ndof,
    joint space; the ``goal`` parameter when left unconnected).
    Output port: ``desired_state`` = [y, dy/dt] (2 ndof): the gear-side position and velocity.
    State: [y, z] (plus the filtered goal g_f when ``goal_time_constant_s`` is given), reset to
    [start, 0] (and g_f = the goal at t = 0) by ``Simulator.Initialize()``.
    Context parameters (set per rollout, no rebuild): ``goal``, ``start``, ``f1_weights``
    (ndof x N, row-major), ``f1_centers``, ``f1_widths``.

    **Goal changes** (the ``goal`` input port). The formulation stays eq. (5) with the
    *current* goal g(t) in both places it appears: the spring term alpha_z beta_z (g - y) and
    f1's amplitude scaling (g - y0) of eq. (3), y0 being the start parameter (Ijspeert et al.
    2013, Neural Computation 25(2), sec. 2.1, where the (g - y0) scaling is what makes a DMP
    generalise to new goals). So after a switch f1 is rescaled to the new amplitude at once;
    since f1 fades with x (x(1 s) = 0.1 for the defaults) a late switch changes it little.
    An abrupt switch of g makes dz/dt jump by alpha_z beta_z (g_new - g_old) / tau; with
    ``goal_time_constant_s = T_g`` the DMP follows a first-order filtered goal instead,
    T_g dg_f/dt = g - g_f (the goal filter of Ijspeert et al. 2013, tau dg_f/dt =
    alpha_g (g - g_f), with T_g = tau / alpha_g), used in both places. g_f starts at the goal
    of t = 0, so a constant goal is never filtered (g_f = g exactly); discrete mode updates it
    exactly, g_f <- g + (g_f - g) exp(-h / T_g), with g_f held over each step. ``None`` (the
    default) declares no filter state: the DMP is then exactly today's.

    A bank of K 2-DOF DMPs is one 2K-DOF DmpSystem: rows 2i, 2i+1 belong to DMP i.
    """

    _PHASE_AND_F2_PORTS = True  # False: the phase and f2 come from inside (OnlineDmp)

    def __init__(self, *, start, goal, tau: float, alpha_z: float, beta_z: float,
                 centers, widths, weights=None, time_step: float | None = None,
                 goal_time_constant_s: float | None = None):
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
        if goal_time_constant_s is not None and not goal_time_constant_s > 0:
            raise ValueError(f"goal_time_constant_s must be > 0 or None, got "
                             f"{goal_time_constant_s}")
        self.goal_time_constant_s = goal_time_constant_s
        self._goal_memo = [None, None]  # last goal seen on the port and its derived values

        self.goal_parameter = self.DeclareNumericParameter(BasicVector(goal))
        self.start_parameter = self.DeclareNumericParameter(BasicVector(start))
        self.weights_parameter = self.DeclareNumericParameter(BasicVector(weights.ravel()))
        self.centers_parameter = self.DeclareNumericParameter(BasicVector(centers))
        self.widths_parameter = self.DeclareNumericParameter(BasicVector(widths))

        if self._PHASE_AND_F2_PORTS:
            self.phase_input = self.DeclareVectorInputPort("phase", 1)
            self.f2_input = self.DeclareVectorInputPort("f2", n)
        self.goal_input = self.DeclareVectorInputPort("goal", n)
        # Everything derived from the parameters alone, recomputed only when they change.
        self._derived = self.DeclareCacheEntry(
            "f1 weights scaled by (g - y0), basis, alpha_z beta_z g",
            ValueProducer(allocate=lambda: AbstractValue.Make(()), calc=self._calc_derived),
            prerequisites_of_calc={self.all_parameters_ticket()})
        n_state = 2 * n if goal_time_constant_s is None else 3 * n
        if time_step is None:
            self.DeclareContinuousState(n_state)
            ticket = self.xc_ticket()
        else:
            self._step = eq.DiscreteDmpStep.make(h=time_step, tau=tau, alpha_z=alpha_z,
                                                 beta_z=beta_z)
            if goal_time_constant_s is not None:
                self._goal_decay = float(np.exp(-time_step / goal_time_constant_s))
            self.DeclareDiscreteState(n_state)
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

    def _goal_now(self, context):
        """The goal the DMP uses now and its derived values (scaled f1 weights, a_z b_z g):
        the parameter, or the port, or the filtered goal g_f held in the state."""
        derived = self._derived.Eval(context)
        if self.goal_time_constant_s is not None:
            goal = self._state_vector(context)[2 * self.ndof:]
        elif self.goal_input.HasValue(context):
            goal = self.goal_input.Eval(context)
        else:
            return derived
        # the goal changes rarely (a switch; the filter settles to it exactly): compare the
        # bytes, a fraction of np.array_equal's cost per step
        key = goal.tobytes()
        memo_key, memo = self._goal_memo
        if memo is not None and memo[4] is derived and memo_key == key:
            return memo
        p = context.get_numeric_parameter
        w = p(self.weights_parameter).get_value().reshape(self.ndof, self.n_basis)
        scaled = w * (goal - p(self.start_parameter).get_value())[:, None]
        memo = (scaled, derived[1], derived[2], self.alpha_z * self.beta_z * goal, derived)
        self._goal_memo = [key, memo]
        return memo

    def _goal_target(self, context) -> np.ndarray:
        """The unfiltered goal: the port when connected, else the parameter."""
        return _port_or_parameter(context, self.goal_input, self.goal_parameter)

    def _state_vector(self, context) -> np.ndarray:
        if self.time_step is None:
            return context.get_continuous_state_vector().CopyToVector()
        return context.get_discrete_state(0).get_value()

    def _forcing(self, context, goal_now=None) -> np.ndarray:
        """f1 + f2 at the current phase (eq. 5); f1 = (w . g(x)) (g - y0), eq. (3).
        ``goal_now``: :meth:`_goal_now` when the caller has it already."""
        if goal_now is None:
            goal_now = self._goal_now(context)
        scaled, centers, widths = goal_now[:3]
        x = self._phase(context)
        forcing = scaled @ self._f1_features(x, centers, widths)
        f2 = self._f2(context, x)
        if f2 is not None:
            forcing = forcing + f2
        return forcing

    def _phase(self, context) -> float:
        return self.phase_input.Eval(context)[0]

    def _f2(self, context, x: float):
        """f2 at phase ``x``: the ``f2`` port, None when it is unconnected."""
        return self.f2_input.Eval(context) if self.f2_input.HasValue(context) else None

    def _reset(self, context, state):
        start = context.get_numeric_parameter(self.start_parameter).get_value()
        value = np.concatenate([start, np.zeros(self.ndof)])
        if self.goal_time_constant_s is not None:
            value = np.concatenate([value, self._goal_target(context)])
        if self.time_step is None:
            state.get_mutable_continuous_state().get_mutable_vector().SetFromVector(value)
        else:
            state.get_mutable_discrete_state(0).SetFromVector(value)

    def DoCalcTimeDerivatives(self, context, derivatives):
        s = context.get_continuous_state_vector().CopyToVector()
        n = self.ndof
        y, z = s[:n], s[n:2 * n]
        if self.goal_time_constant_s is None and not self.goal_input.HasValue(context):
            goal = context.get_numeric_parameter(self.goal_parameter).get_value()
        else:
            goal = self._goal_now(context)[3] / (self.alpha_z * self.beta_z)
        dy, dz = eq.dmp_derivatives(y, z, goal, self._forcing(context), tau=self.tau,
                                    alpha_z=self.alpha_z, beta_z=self.beta_z)
        parts = [dy, dz]
        if self.goal_time_constant_s is not None:
            parts.append((self._goal_target(context) - s[2 * n:]) / self.goal_time_constant_s)
        derivatives.get_mutable_vector().SetFromVector(np.concatenate(parts))

    def _discrete_update(self, context, discrete_state):
        s = context.get_discrete_state(0).get_value()
        n = self.ndof
        y, z = s[:n], s[n:2 * n]
        goal_now = self._goal_now(context)
        u = goal_now[3] + self._forcing(context, goal_now)
        y1, z1 = self._step(y, z, u)
        if self.goal_time_constant_s is None:
            discrete_state.get_mutable_vector(0).SetFromVector(np.concatenate([y1, z1]))
        else:
            target = self._goal_target(context)
            g1 = target + (s[2 * n:] - target) * self._goal_decay
            discrete_state.get_mutable_vector(0).SetFromVector(np.concatenate([y1, z1, g1]))

    def _calc_desired_state(self, context, output):
        s = self._state_vector(context)
        n = self.ndof
        output.SetFromVector(np.concatenate([s[:n], s[n:2 * n] / self.tau]))


class Mixer(LeafSystem):
    """Mixture of K trained f2 functions, eqs. (6)-(8): output ``f2`` = sum_k b_k f2_k(x).

    Input ports ``phase`` and ``coefficients`` (``groups`` x K; the ``coefficients`` parameter
    when left unconnected); output port ``f2`` (ndof). Context parameters: ``node_weights``
    (K x ndof x M, row-major), ``coefficients`` b (groups x K), ``f2_centers``, ``f2_widths``.
    All nodes share one basis, so the mixture equals a single f2 whose weights are
    sum_k b_k W_k.

    ``groups = G`` splits the ndof DOFs into G consecutive blocks (the arms of a bank: rows
    n i ... n i + n - 1 are arm i), each mixed with its own row of coefficients, so one Mixer
    serves a bank whose arms have different goals and loads. With G = 1 and the port
    unconnected the Mixer is exactly the one-coefficient-vector Mixer it always was.
    """

    def __init__(self, *, node_weights, centers, widths, coefficients=None, groups: int = 1):
        super().__init__()
        # the Mixer has no time step of its own: memoise, bounded, whatever feeds its phase
        self._f2_features = _FeatureMemo(eq.f2_features)
        centers, widths = _as_basis(centers, widths, "f2 basis")
        w, self.groups, b = _check_mixture(node_weights, centers, groups, coefficients)
        self.n_nodes, self.ndof, self.n_basis = w.shape
        self.weights_parameter = self.DeclareNumericParameter(BasicVector(w.ravel()))
        self.coefficients_parameter = self.DeclareNumericParameter(BasicVector(b))
        self.centers_parameter = self.DeclareNumericParameter(BasicVector(centers))
        self.widths_parameter = self.DeclareNumericParameter(BasicVector(widths))
        self.phase_input = self.DeclareVectorInputPort("phase", 1)
        self.coefficients_input = self.DeclareVectorInputPort("coefficients",
                                                              self.groups * self.n_nodes)
        self._mixed = self.DeclareCacheEntry(
            "mixed f2 weights sum_k b_k W_k and the basis",
            ValueProducer(allocate=lambda: AbstractValue.Make(()), calc=self._calc_mixed),
            prerequisites_of_calc={self.all_parameters_ticket()})
        self._nodes = self.DeclareCacheEntry(
            "node weights (groups, K, ndof / groups x M) and a memo of the weights mixed by b",
            ValueProducer(allocate=lambda: AbstractValue.Make(()), calc=self._calc_nodes),
            prerequisites_of_calc={self.all_parameters_ticket()})
        self.f2_output = self.DeclareVectorOutputPort(
            "f2", self.ndof, self._calc_f2,
            prerequisites_of_calc={self.phase_input.ticket(), self.coefficients_input.ticket(),
                                   self.all_parameters_ticket()})

    def set_coefficients(self, context, b):
        context.get_mutable_numeric_parameter(self.coefficients_parameter).SetFromVector(
            _check_coefficients(b, self.groups, self.n_nodes))

    def set_node_weights(self, context, node_weights):
        w = np.asarray(node_weights, dtype=float).reshape(-1)
        if w.size != self.n_nodes * self.ndof * self.n_basis or not np.all(np.isfinite(w)):
            raise ValueError(f"node weights must be {self.n_nodes} x {self.ndof} x "
                             f"{self.n_basis} finite numbers, got {np.shape(node_weights)}")
        context.get_mutable_numeric_parameter(self.weights_parameter).SetFromVector(w)

    def mixed_weights(self, context) -> np.ndarray:
        """sum_k b_k W_k per group, shape (ndof, M), from the parameter coefficients."""
        p = context.get_numeric_parameter
        w = p(self.weights_parameter).get_value().reshape(self.n_nodes, self.ndof, self.n_basis)
        b = p(self.coefficients_parameter).get_value()
        if self.groups == 1:
            return np.tensordot(b, w, axes=1)
        r = self.ndof // self.groups
        w = w.reshape(self.n_nodes, self.groups, r, self.n_basis)
        return np.einsum("gk,kgrm->grm", b.reshape(self.groups, self.n_nodes), w).reshape(
            self.ndof, self.n_basis)

    def _calc_mixed(self, context, value) -> None:
        p = context.get_numeric_parameter
        value.set_value((self.mixed_weights(context), p(self.centers_parameter).get_value().copy(),
                         p(self.widths_parameter).get_value().copy()))

    def _calc_nodes(self, context, value) -> None:
        p = context.get_numeric_parameter
        value.set_value((_nodes_by_group(p(self.weights_parameter).get_value(), self.n_nodes,
                                         self.groups, self.ndof, self.n_basis),
                         p(self.centers_parameter).get_value().copy(),
                         p(self.widths_parameter).get_value().copy(), [None, None]))

    def _calc_f2(self, context, output):
        x = self.phase_input.Eval(context)[0]
        if self.groups == 1 and not self.coefficients_input.HasValue(context):
            w, centers, widths = self._mixed.Eval(context)
            output.SetFromVector(w @ self._f2_features(x, centers, widths))
            return
        # b may change while the arm moves (a goal switch, a load estimate): the weights are
        # mixed, sum_k b_k W_k per group, whenever b changes, then evaluated at the phase
        w, centers, widths, memo = self._nodes.Eval(context)
        b = _port_or_parameter(context, self.coefficients_input, self.coefficients_parameter)
        mixed = _mix_by_value(memo, b, w, self.ndof, self.n_basis)
        output.SetFromVector(mixed @ self._f2_features(x, centers, widths))


def _check_mixture(node_weights, centers, groups, coefficients):
    """(node weights (K, ndof, M), groups, coefficients (groups K)) checked; coefficients
    default to the nodes' mean."""
    w = np.asarray(node_weights, dtype=float)
    if w.ndim == 2:
        w = w[None]
    if w.ndim != 3 or w.shape[0] == 0:
        raise ValueError(f"a Mixer needs at least one node of f2 weights shaped "
                         f"(K, ndof, M); got shape {np.shape(node_weights)}")
    n_nodes, ndof, m = w.shape
    if m != centers.size:
        raise ValueError(f"f2 weights have {m} columns but the basis has {centers.size}")
    if not np.all(np.isfinite(w)):
        raise ValueError("f2 weights contain NaN or infinity")
    if isinstance(groups, bool) or int(groups) != groups or groups < 1 or ndof % int(groups):
        raise ValueError(f"groups must be a positive divisor of ndof = {ndof}, got {groups}")
    groups = int(groups)
    if coefficients is None:
        coefficients = np.full(groups * n_nodes, 1.0 / n_nodes)
    return w, groups, _check_coefficients(coefficients, groups, n_nodes)


def _check_coefficients(b, groups: int, n_nodes: int) -> np.ndarray:
    b = np.asarray(b, dtype=float).ravel()
    if b.shape != (groups * n_nodes,) or not np.all(np.isfinite(b)):
        raise ValueError(f"mixing coefficients must be {groups * n_nodes} finite numbers "
                         f"({groups} group(s) x {n_nodes} nodes), got shape {b.shape}")
    return b


def _nodes_by_group(node_weights, n_nodes: int, groups: int, ndof: int,
                    n_basis: int) -> np.ndarray:
    """(G, K, ndof / G x M): each group's K nodes side by side (one product per change of b)."""
    w = np.asarray(node_weights, dtype=float).reshape(n_nodes, groups,
                                                      ndof // groups * n_basis)
    return np.ascontiguousarray(w.transpose(1, 0, 2))


def _mix_by_value(memo: list, b: np.ndarray, nodes: np.ndarray, ndof: int,
                  n_basis: int) -> np.ndarray:
    """sum_k b_k W_k per group, (ndof, M), from ``_nodes_by_group`` nodes; recomputed only
    when b differs from the last b (``memo``)."""
    groups, n_nodes = nodes.shape[:2]
    return _memo_by_value(memo, b, lambda: np.matmul(
        b.reshape(groups, 1, n_nodes), nodes).reshape(ndof, n_basis))


class OnlineDmp(DmpSystem):
    """CanonicalSystem -> DmpSystem -> Mixer (coefficients port) as one discrete system.

    What the online rollout engine builds: the same discrete DMP as the three systems wired
    together, bit for bit with the ``coefficients`` port connected as the engine wires it
    (``tests/test_online.py``; the tau and alpha_x of its phase are constructor constants,
    where CanonicalSystem holds them as parameters), with two Python callbacks per step (the
    update and ``desired_state``) instead of the three systems' five (CanonicalSystem's update
    and phase, DmpSystem's update and output, the Mixer's f2). The phase is a second discrete
    state group holding CanonicalSystem's x (reset to x(h / 2), then x <- x r,
    ``eq.discrete_phase_constants``); f2 is the Mixer's sum_k b_k W_k g(x) per group (arm),
    the weights mixed again only when b changes; everything else -- goal port, goal filter,
    f1's (g - y0) scaling, parameters, ``desired_state`` -- is :class:`DmpSystem`'s.

    Ports: ``goal`` (ndof, joint space; the ``goal`` parameter when unconnected) and
    ``coefficients`` (groups x K; the ``coefficients`` parameter when unconnected); output
    ``desired_state``. ``node_weights`` (K, ndof, M) and the f2 basis are fixed at construction
    (an online Diagram's grid); discrete mode only.
    """

    _PHASE_AND_F2_PORTS = False

    def __init__(self, *, start, goal, tau: float, alpha_z: float, beta_z: float,
                 alpha_x: float, centers, widths, node_weights, f2_centers, f2_widths,
                 groups: int = 1, coefficients=None, time_step: float,
                 goal_time_constant_s: float | None = None):
        if time_step is None or not time_step > 0:
            raise ValueError(f"OnlineDmp is discrete: time_step must be > 0, got {time_step}")
        if not alpha_x > 0:
            raise ValueError(f"alpha_x must be > 0, got {alpha_x}")
        super().__init__(start=start, goal=goal, tau=tau, alpha_z=alpha_z, beta_z=beta_z,
                         centers=centers, widths=widths, time_step=time_step,
                         goal_time_constant_s=goal_time_constant_s)
        self._f2_centers, self._f2_widths = _as_basis(f2_centers, f2_widths, "f2 basis")
        w, self.groups, b = _check_mixture(node_weights, self._f2_centers, groups, coefficients)
        if w.shape[1] != self.ndof:
            raise ValueError(f"f2 node weights have {w.shape[1]} DOFs, the DMP {self.ndof}")
        self.n_nodes = w.shape[0]
        self._f2_features = _FeatureMemo(eq.f2_features)
        self._nodes = _nodes_by_group(w, self.n_nodes, self.groups, self.ndof, w.shape[2])
        self._mix_memo = [None, None]
        self._phase_start, self._phase_decay = eq.discrete_phase_constants(
            time_step, tau, alpha_x)
        self.DeclareDiscreteState(1)  # group 1: the phase
        self.coefficients_parameter = self.DeclareNumericParameter(BasicVector(b))
        self.coefficients_input = self.DeclareVectorInputPort(
            "coefficients", self.groups * self.n_nodes)
        # the mixed weights, looked at again only when the coefficients may have changed (an
        # estimate's period, a goal switch), not at every step
        self._mixed = self.DeclareCacheEntry(
            "sum_k b_k W_k per group", ValueProducer(
                allocate=lambda: AbstractValue.Make(()), calc=self._calc_mixed),
            prerequisites_of_calc={
                self.coefficients_input.ticket(),
                self.numeric_parameter_ticket(NumericParameterIndex(self.coefficients_parameter))})

    def set_coefficients(self, context, b) -> None:
        context.get_mutable_numeric_parameter(self.coefficients_parameter).SetFromVector(
            _check_coefficients(b, self.groups, self.n_nodes))

    def _phase(self, context) -> float:
        return context.get_discrete_state(1).GetAtIndex(0)

    def _calc_mixed(self, context, value) -> None:
        b = _port_or_parameter(context, self.coefficients_input, self.coefficients_parameter)
        value.set_value(_mix_by_value(self._mix_memo, b, self._nodes, self.ndof,
                                      self._f2_centers.size))

    def _f2(self, context, x: float) -> np.ndarray:
        return self._mixed.Eval(context) @ self._f2_features(x, self._f2_centers,
                                                              self._f2_widths)

    def _reset(self, context, state):
        super()._reset(context, state)
        state.get_mutable_discrete_state(1).SetAtIndex(0, self._phase_start)

    def _discrete_update(self, context, discrete_state):
        super()._discrete_update(context, discrete_state)
        discrete_state.get_mutable_vector(1).SetAtIndex(
            0, context.get_discrete_state(1).GetAtIndex(0) * self._phase_decay)


# -- online: goal and load as signals (issue 9) ---------------------------------------------------
def _port_or_parameter(context, port, parameter) -> np.ndarray:
    """The value of an input ``port`` when it is connected, else of the numeric ``parameter``
    (index) that stands in for it."""
    if port.HasValue(context):
        return port.Eval(context)
    return context.get_numeric_parameter(parameter).get_value()


def _memo_by_value(memo: list, key: np.ndarray, compute):
    """``compute()`` unless ``key`` equals the last key (inputs change rarely: skip the work).
    Keys compare by their bytes (float64 arrays: equal bytes, equal values; a NaN key is never
    computed twice in a row either), a fraction of ``np.array_equal``'s cost per step."""
    key = b"".join(np.ascontiguousarray(k, dtype=float).tobytes() for k in key) \
        if isinstance(key, tuple) else np.ascontiguousarray(key, dtype=float).tobytes()
    if memo[0] is not None and memo[0] == key:
        return memo[1]
    value = compute()
    memo[0], memo[1] = key, value
    return value


class GoalSchedule(LeafSystem):
    """Task-space goals of a bank of ``n_arms`` arms that may switch once: output ``goal_m``.

    Context parameters: ``goal_m`` (n_arms d, before the switch), ``switch_goal_m`` (n_arms d)
    and ``switch_at_s`` (n_arms; +inf: never). Output at time t: arm i's ``switch_goal_m`` once
    t >= its ``switch_at_s``, its ``goal_m`` before. ``switching=False`` ignores the switch
    parameters: the output then depends on no time, so nothing downstream (IK, mixing
    coefficients) is looked at again during a rollout.
    """

    def __init__(self, *, goal_dims: int, n_arms: int = 1, goal_m=None,
                 switching: bool = True):
        super().__init__()
        self.goal_dims, self.n_arms = int(goal_dims), int(n_arms)
        size = self.goal_dims * self.n_arms
        goal = np.zeros(size) if goal_m is None else np.asarray(goal_m, dtype=float).ravel()
        if goal.shape != (size,):
            raise ValueError(f"goal_m must have {size} numbers, got {goal.size}")
        self.goal_parameter = self.DeclareNumericParameter(BasicVector(goal))
        self.switch_goal_parameter = self.DeclareNumericParameter(BasicVector(goal))
        self.switch_at_parameter = self.DeclareNumericParameter(
            BasicVector(np.full(self.n_arms, np.inf)))
        self.switching = bool(switching)
        prerequisites = {self.all_parameters_ticket()}
        if self.switching:
            prerequisites.add(self.time_ticket())
        self.goal_output = self.DeclareVectorOutputPort(
            "goal_m", size, self._calc_goal, prerequisites_of_calc=prerequisites)

    def set_goals(self, context, goal_m, switch_goal_m=None, switch_at_s=None) -> None:
        p = context.get_mutable_numeric_parameter
        goal = np.asarray(goal_m, dtype=float).ravel()
        p(self.goal_parameter).SetFromVector(goal)
        p(self.switch_goal_parameter).SetFromVector(
            goal if switch_goal_m is None else np.asarray(switch_goal_m, dtype=float).ravel())
        at = np.full(self.n_arms, np.inf) if switch_at_s is None else np.broadcast_to(
            np.asarray(switch_at_s, dtype=float), (self.n_arms,))
        p(self.switch_at_parameter).SetFromVector(np.where(np.isfinite(at), at, np.inf))

    def _calc_goal(self, context, output):
        p = context.get_numeric_parameter
        if not self.switching:
            output.SetFromVector(p(self.goal_parameter).get_value())
            return
        d = self.goal_dims
        switched = np.repeat(context.get_time() >= p(self.switch_at_parameter).get_value() - 1e-12,
                             d)
        output.SetFromVector(np.where(switched, p(self.switch_goal_parameter).get_value(),
                                      p(self.goal_parameter).get_value()))


class GoalIK(LeafSystem):
    """Task-space goal -> joint-space DMP goal, by the arm's inverse kinematics.

    Input port ``goal_m`` (n_arms d; the ``goal_m`` parameter when unconnected); output port
    ``goal_rad`` (n_arms n) = ``arm.inverse_kinematics`` per arm. A goal that is unreachable or
    needs a joint past its limit raises the arm's ``UnreachableGoalError``: for the default goal
    at construction, for a new input value when the output is evaluated (Drake hands the
    exception through ``Simulator.AdvanceTo``). IK runs only when the goal changes.
    """

    def __init__(self, arm, *, n_arms: int = 1, goal_m=None):
        super().__init__()
        self.arm, self.n_arms = arm, int(n_arms)
        d, n = arm.goal_dims, arm.n_joints
        if goal_m is None:
            goal_m = np.tile(arm.forward_kinematics(arm.start_rad), self.n_arms)
        goal = np.asarray(goal_m, dtype=float).ravel()
        if goal.shape != (d * self.n_arms,):
            raise ValueError(f"goal_m must have {d * self.n_arms} numbers, got {goal.size}")
        self._solve(goal)  # refuse an unreachable default at construction
        self.goal_parameter = self.DeclareNumericParameter(BasicVector(goal))
        self.goal_input = self.DeclareVectorInputPort("goal_m", d * self.n_arms)
        self._memo = [None, None]
        self.goal_output = self.DeclareVectorOutputPort(
            "goal_rad", n * self.n_arms, self._calc_goal_rad,
            prerequisites_of_calc={self.goal_input.ticket(), self.all_parameters_ticket()})

    def _solve(self, goal: np.ndarray) -> np.ndarray:
        d = self.arm.goal_dims
        return np.concatenate([self.arm.inverse_kinematics(goal[d * i:d * (i + 1)])
                               for i in range(self.n_arms)])

    def _calc_goal_rad(self, context, output):
        if self.goal_input.HasValue(context):
            goal = self.goal_input.Eval(context)
        else:
            goal = context.get_numeric_parameter(self.goal_parameter).get_value()
        output.SetFromVector(_memo_by_value(self._memo, goal, lambda: self._solve(goal)))


class MixingCoefficients(LeafSystem):
    """(task-space goal, load) -> the multilinear mixing coefficients b of eq. (8), per arm.

    Input ports ``goal_m`` (n_arms d) and ``load_kg`` (n_arms), each the parameter of the same
    name when unconnected; output port ``coefficients`` (n_arms K, arm-major), for a Mixer
    with ``groups = n_arms``. b is multilinear in (goal, load), so it is the load's hat
    functions times the goal-only coefficients at each load node:
    b(g, m) = sum_j hat_j(m) b(g, m_j), with b(g, m_j) from ``NodeGrid.coefficients`` (the one
    implementation of eq. 8), computed when the goal changes; only the cheap hat functions
    follow a load that changes every step (an estimate). ``clamp_load`` (default) holds the load
    inside the trained range -- an early estimate may wander out of it -- and equals
    ``NodeGrid.coefficients`` for every load inside. Goals outside the grid raise
    ``OutsideGridError`` unless ``extrapolate``.
    """

    def __init__(self, grid, *, n_arms: int = 1, goal_m=None, load_kg=None,
                 extrapolate: bool = False, clamp_load: bool = True):
        super().__init__()
        self.grid, self.n_arms = grid, int(n_arms)
        self.extrapolate, self.clamp_load = bool(extrapolate), bool(clamp_load)
        d = grid.goal_dims
        loads = np.asarray(grid.loads_kg)
        if goal_m is None:
            goal_m = np.tile([a[0] for a in grid.goal_axes], self.n_arms)
        load_kg = np.full(self.n_arms, 0.5 * (loads[0] + loads[-1])) if load_kg is None \
            else np.broadcast_to(np.asarray(load_kg, dtype=float), (self.n_arms,))
        self._loads = loads
        self._unit_hats = np.eye(loads.size)
        self._goal_memo = [None, None]
        self._memo = [None, None]
        goal = np.asarray(goal_m, dtype=float).ravel()
        self._goal_part(goal)  # refuse a default goal outside the grid at construction
        self.goal_parameter = self.DeclareNumericParameter(BasicVector(goal))
        self.load_parameter = self.DeclareNumericParameter(BasicVector(np.array(load_kg)))
        self.goal_input = self.DeclareVectorInputPort("goal_m", d * self.n_arms)
        self.load_input = self.DeclareVectorInputPort("load_kg", self.n_arms)
        self.coefficients_output = self.DeclareVectorOutputPort(
            "coefficients", self.n_arms * grid.n_nodes, self._calc_coefficients,
            prerequisites_of_calc={self.goal_input.ticket(), self.load_input.ticket(),
                                   self.all_parameters_ticket()})

    def _goal_part(self, goal: np.ndarray) -> np.ndarray:
        """(n_arms, G): the goal weights of eq. (8) per arm, one per goal node (the
        coefficients at the first load node, ``NodeGrid.coefficients``, whose load axis is
        the fastest in the node order)."""
        def compute():
            d = self.grid.goal_dims
            if goal.size != d * self.n_arms:
                raise ValueError(f"goal_m must have {d * self.n_arms} numbers, got {goal.size}")
            L = self._loads.size
            b0 = self.grid.coefficients_many(goal.reshape(self.n_arms, d), self._loads[0],
                                             extrapolate=self.extrapolate)
            return np.ascontiguousarray(b0.reshape(self.n_arms, -1, L)[:, :, 0])
        return _memo_by_value(self._goal_memo, goal, compute)

    def load_hats(self, load_kg) -> np.ndarray:
        """(loads, L): the piecewise-linear hat functions of the load axis (eq. 8's load part)
        at each of the finite ``load_kg`` (the caller checks them: a NaN gives NaN hats when
        clamped, zeros when not).
        With ``clamp_load`` each hat is ``np.interp`` of its node's unit vector (the end
        nodes' values held outside); without, the end segments extend linearly."""
        m = np.asarray(load_kg, dtype=float).ravel()
        if self.clamp_load:  # one np.interp per load node: L is small (2 in the paper)
            hats = np.empty((m.size, self._loads.size))
            for j, e in enumerate(self._unit_hats):
                hats[:, j] = np.interp(m, self._loads, e)
            return hats
        a = self._loads
        L = a.size
        i = np.clip(np.searchsorted(a, m, side="right") - 1, 0, L - 2)
        rows = np.arange(m.size)
        hats = np.zeros((m.size, L))
        f = (m - a[i]) / (a[i + 1] - a[i])
        hats[rows, i] = 1.0 - f
        hats[rows, i + 1] += f
        return hats

    def _calc_coefficients(self, context, output):
        goal = _port_or_parameter(context, self.goal_input, self.goal_parameter)
        load = _port_or_parameter(context, self.load_input, self.load_parameter)
        def compute():
            if not np.all(np.isfinite(load)):
                raise ValueError(f"load must be finite, got {np.asarray(load).tolist()}")
            # multilinear: b(g, m) at node (goal node, load node j) is the goal weight times
            # hat_j(m) (the load axis is the fastest in the node order); one product per load
            # node (numpy's broadcasting over a last axis of L = 2 is slower)
            goal_part, hats = self._goal_part(goal), self.load_hats(load)
            b = np.empty(goal_part.shape + (hats.shape[1],))
            for j in range(hats.shape[1]):
                np.multiply(goal_part, hats[:, j:j + 1], out=b[:, :, j])
            return b.ravel()
        # goal and load change rarely (a switch; the estimator's period): skip equal inputs
        output.SetFromVector(_memo_by_value(self._memo, (goal, load), compute))


class EncoderNoise(LeafSystem):
    """A drive-side encoder: [theta, dtheta/dt] -> the measured [theta + n, dtheta/dt + dn/dt].

    Input ``state`` (2 N), output ``measured_state`` (2 N). The angle noise n is white,
    Gaussian with standard deviation ``noise_rad`` (a parameter), drawn anew every
    ``period_s`` (n_j on tick j = floor(t / period_s)); the velocity is what differencing that
    encoder gives, dtheta/dt + (n_j - n_{j-1}) / period_s. Each of the ``n_arms`` arms has its
    own seed (parameter ``seeds``): its noise is the stream ``numpy.random.default_rng(seed)``,
    the same whatever bank it runs in and whatever the simulation step.
    """

    def __init__(self, *, n_joints: int, n_arms: int = 1, period_s: float,
                 noise_rad: float = 0.0):
        super().__init__()
        self.n_joints, self.n_arms, self.period_s = int(n_joints), int(n_arms), float(period_s)
        size = 2 * self.n_joints * self.n_arms
        self.noise_parameter = self.DeclareNumericParameter(BasicVector([float(noise_rad)]))
        self.seeds_parameter = self.DeclareNumericParameter(
            BasicVector(np.arange(self.n_arms, dtype=float)))
        self.state_input = self.DeclareVectorInputPort("state", size)
        self._table = self.DeclareCacheEntry(
            "the arms' noise streams and the part of them drawn so far",
            ValueProducer(allocate=lambda: AbstractValue.Make(()), calc=self._calc_streams),
            prerequisites_of_calc={self.all_parameters_ticket()})
        self.measured_output = self.DeclareVectorOutputPort(
            "measured_state", size, self._calc_measured,
            prerequisites_of_calc={self.time_ticket(), self.state_input.ticket(),
                                   self.all_parameters_ticket()})

    def set_noise(self, context, noise_rad: float, seeds) -> None:
        if not (np.isfinite(noise_rad) and noise_rad >= 0):
            raise ValueError(f"encoder noise must be a finite number >= 0, got {noise_rad}")
        context.get_mutable_numeric_parameter(self.noise_parameter).SetFromVector([noise_rad])
        context.get_mutable_numeric_parameter(self.seeds_parameter).SetFromVector(
            np.broadcast_to(np.asarray(seeds, dtype=float), (self.n_arms,)))

    def _calc_streams(self, context, value) -> None:
        seeds = context.get_numeric_parameter(self.seeds_parameter).get_value()
        value.set_value({"rngs": [np.random.default_rng(int(s)) for s in seeds],
                         "table": np.zeros((0, self.n_joints * self.n_arms))})

    def _noise(self, context, tick: int) -> np.ndarray:
        """Unit-variance noise of every joint on ``tick`` (drawn in order, in chunks)."""
        streams = self._table.Eval(context)
        table = streams["table"]
        if tick >= len(table):
            chunk = max(256, tick + 1 - len(table))
            new = np.concatenate([g.normal(0.0, 1.0, (chunk, self.n_joints))
                                  for g in streams["rngs"]], axis=1)
            table = streams["table"] = np.concatenate([table, new])
        return table[tick]

    def _calc_measured(self, context, output):
        x = self.state_input.Eval(context)
        sigma = context.get_numeric_parameter(self.noise_parameter).get_value()[0]
        j = int(np.floor(context.get_time() / self.period_s + 1e-9))
        n = sigma * self._noise(context, j)
        dn = sigma * (self._noise(context, j) - self._noise(context, j - 1)) / self.period_s \
            if j > 0 else np.zeros_like(n)
        output.SetFromVector(x + np.concatenate([n, dn]))


def _steps_per_period(period_s: float, hold_step_s: float) -> int:
    r = period_s / hold_step_s
    if abs(r - round(r)) > 1e-9 or round(r) < 1:
        raise ValueError(f"the estimator period {period_s} s must be a multiple of the hold "
                         f"step {hold_step_s} s")
    return int(round(r))


def _arm_major(drive, drive_index, N: int):
    """(theta, dtheta/dt), N each in arm-major order, from a drive state [theta, dtheta/dt]
    in a plant's order (``drive_index``: the plant index of each arm-major joint; None: the
    same order)."""
    if drive_index is None:
        return drive[:N], drive[N:]
    return drive[drive_index], drive[N + drive_index]


def _ticks_coincide(period_s: float, step_s: float, until_s: float) -> bool:
    """Whether Drake's periodic events of ``period_s`` (j period_s) fall exactly on those of
    ``step_s`` (k step_s, k = j r) for every j up to ``until_s`` (False for an infinite one,
    or beyond 10^6 periods)."""
    n = until_s / period_s
    if not np.isfinite(n) or n > 1e6:  # no end, or one too far to check: between the ticks
        return False
    r = _steps_per_period(period_s, step_s)
    j = np.arange(int(np.ceil(until_s / period_s)) + 2, dtype=float)
    return bool(np.all(j * period_s == (j * r) * step_s))


def _check_drive_index(drive_index, N: int) -> None:
    if drive_index is not None and sorted(np.asarray(drive_index).tolist()) != list(range(N)):
        raise ValueError(f"drive_index must be a permutation of 0..{N - 1}")


class SpringImpulse(Diagram):
    """Running sums of what a discrete plant holds at every step, for the load estimator.

    Inputs ``gear_state`` [q, dq/dt] (arm-major, N = n_arms n joints) and ``drive_state``
    [theta, dtheta/dt] (a plant's state: ``drive_index`` maps it to arm-major). Output
    ``integrals`` (4 N) = h sum_j of the two inputs over the steps j before now (the plant's
    step h = ``hold_step_s``), the drive part in its input's order; :meth:`sums` gives the
    arm-major [Q, dQ/dt, Theta] of a reading. Over any stretch of steps the spring-damper
    impulse the plant held is then k ([Q] - [Theta]) + c [dQ/dt], from the increments of
    these sums (:meth:`impulse`): the estimator reads them at its samples, and nothing in
    Python runs per step -- two Drake ``DiscreteTimeIntegrator`` (explicit Euler at step h,
    what the plant holds) sum the two states, a ``Multiplexer`` joins them when read.

    The sums start at 0 in a new Context, and :meth:`reset` restarts them (the online rollout
    does, per rollout); only their increments are used, so a reused Context that is not
    reset only costs the rounding of larger sums.
    """

    def __init__(self, arm, *, n_arms: int = 1, hold_step_s: float, drive_index=None):
        Diagram.__init__(self)
        B, n = int(n_arms), arm.n_joints
        self.N = N = B * n
        self.hold_step_s = float(hold_step_s)
        if not self.hold_step_s > 0:
            raise ValueError(f"hold_step_s must be > 0, got {hold_step_s}")
        self.drive_index = None if drive_index is None else np.asarray(drive_index, dtype=int)
        _check_drive_index(self.drive_index, N)
        self._k = np.tile(arm.stiffness, B)
        self._c = np.tile(arm.damping, B)
        builder = DiagramBuilder()
        self.integrators = [builder.AddNamedSystem(
            name, DiscreteTimeIntegrator(2 * N, self.hold_step_s)) for name in ("gear", "drive")]
        mux = builder.AddNamedSystem("integrals", Multiplexer([2 * N, 2 * N]))
        for i, (integrator, name) in enumerate(zip(self.integrators,
                                                    ("gear_state", "drive_state"))):
            builder.ExportInput(integrator.get_input_port(0), name)
            builder.Connect(integrator.get_output_port(0), mux.get_input_port(i))
        builder.ExportOutput(mux.get_output_port(0), "integrals")
        builder.BuildInto(self)
        self.set_name("spring_impulse")
        self.gear_input, self.drive_input = self.get_input_port(0), self.get_input_port(1)
        self.integrals_output = self.get_output_port(0)

    def sums(self, integrals) -> np.ndarray:
        """(3, N): the arm-major h sum of q, dq/dt and theta in a reading of ``integrals``."""
        N = self.N
        integrals = np.asarray(integrals)
        theta = _arm_major(integrals[2 * N:], self.drive_index, N)[0]
        return np.concatenate([integrals[:2 * N], theta]).reshape(3, N)

    def impulse(self, before, after) -> np.ndarray:
        """(N,) the spring-damper impulse k ([Q] - [Theta]) + c [dQ/dt] between two readings
        of ``integrals``."""
        q, dq, theta = self.sums(after) - self.sums(before)
        return self._k * (q - theta) + self._c * dq

    def reset(self, context) -> None:
        """Restart the sums at 0 in this system's ``context`` (from the root:
        ``GetMyMutableContextFromRoot``)."""
        for integrator in self.integrators:
            integrator.set_integral_value(
                self.GetMutableSubsystemContext(integrator, context), np.zeros(2 * self.N))


class LoadEstimator(Diagram):
    r"""Estimate of the unknown point load m (kg) from the series springs, per arm of a bank.

    Inputs ``gear_state`` = [q, dq/dt] (the DMP's ``desired_state``) and ``drive_state`` =
    [theta, dtheta/dt] (the plant's state or a measured one, see :class:`EncoderNoise`), both
    arm-major with n joints per arm (``drive_index`` maps them from a plant's state order).
    Outputs ``load_kg`` (n_arms) and ``variance_kg2`` (n_arms).

    **Model.** The drive side obeys M(theta) dtheta/dt' + C(theta, dtheta) dtheta - tau_g(theta)
    = tau_s with the spring-damper torque tau_s = k (q - theta) + c (dq/dt - dtheta/dt). The
    point load enters linearly: M = M0 + m M1, C v = c0 + m c1, tau_g = g0 + m g1, where "0"
    is the arm with the load mass set to 0 and "1" the difference per kg (M1 = J_p^T J_p,
    c1 = J_p^T dJ_p/dt dtheta/dt, g1 = J_p^T g for a point load). All six are evaluated by
    Drake (``CalcMassMatrix``, ``CalcBiasTerm``, ``CalcGravityGeneralizedForces``) on the
    estimator's own plant of the same model file with the load set to 1 kg (and 0 kg, unless
    the load-free part turns out configuration-independent, e.g. massless segments: then it is
    evaluated once).

    **No acceleration.** With the generalised momentum p = M(theta) dtheta/dt,
    M dtheta' = dp/dt - dM/dt dtheta/dt, so integrating the equation of motion over one
    estimator period [t_k, t_k+1] gives an exact identity without theta'' (the
    "integral" or momentum form of the identification model):

        k int(q - theta) dt + c [(q - theta)]_k^k+1 - [p0] + int(dM0 theta' - c0 + g0) dt
            = m ([p1] - int(dM1 theta' - c1 + g1) dt)               i.e.  y_k = m phi_k,

    n equations per period. The damping term needs only angles ([.] is the increment over the
    period), so the encoder's noisy velocity enters only through p, weighted by the small
    inertias. The integrals are trapezoidal (dM/dt dtheta/dt as [M] times the mean velocity),
    exact for quantities linear in time over the period; the error is O(period^2) on the
    smooth dynamic terms only, and zero at rest, where the identity is the static balance
    k (q - theta) = G0 + m G1.

    **Estimator.** m is constant, so the estimator is recursive least squares without
    forgetting -- equivalently the Gaussian posterior of m from the prior N(m_prior, P0) and
    equation errors N(0, sigma^2) per component: A = sum |phi_k|^2, b = sum phi_k . y_k,
    m_hat = (m_prior / P0 + b / sigma^2) / (1 / P0 + A / sigma^2),
    var = 1 / (1 / P0 + A / sigma^2). Context parameters: ``prior_kg`` and
    ``prior_variance_kg2`` (n_arms each; default the middle of the trained loads and
    (half their range)^2) and ``sigma`` (N m s; it only sets how fast the data outweigh the
    prior, and what ``variance_kg2`` reports). Hanging at rest, G1 = 0: the estimate leaves the
    prior only once the arm lifts the load.

    Discrete, period ``period_s``: the first sample is stored, every later one adds the
    period that ends at it, up to ``until_s`` (None: always).

    **Structure.** A Diagram wired inside, with the ports above. ``hold_step_s`` given (a
    discrete plant of that step): a :class:`SpringImpulse` (Drake integrators) keeps h sum of
    the gear and drive states, and the estimator proper (a LeafSystem) reads those sums with
    its other inputs at its samples, so the estimate -- and the mixing and DMP that follow
    it -- change once per period, not at every step. Where Drake puts the period's ticks
    j ``period_s`` exactly on the plant's ticks (j r) h up to ``until_s`` (40 ms over 10 or
    20 ms steps) it samples on them, as the plant's own update does: the state at t_j and
    the sums up to it, the estimate used from t_j + h. Otherwise (60 ms over 10 ms: an ulp
    apart at some j; or no ``until_s``) it samples half a step after each tick, strictly
    between the plant's ticks: the inputs then show the instant t_j + h (the state after
    that tick's step and the sums up to it), so every window is one step later, the estimate
    is used from t_j + h as well, and ``until_s`` / ``ignore_before_s`` apply to those
    instants (the last window ends up to a period minus h before ``until_s``). For a
    continuous gear (``hold_step_s=None``) the estimator samples its inputs at the period and
    integrates the spring torque by the trapezoid. The estimator keeps a scratch buffer per
    system: one thread per system at a time (as Drake's Simulator runs it).

    **An external force is indistinguishable from load** in this equation: a push during the
    hold would be learnt as a heavier load, the mixing would raise f2 and the joint would look
    1.2-2.4x stiffer than its spring (measured, planar2). The online Diagram therefore stops
    at the movement's end T by default (``OnlineOptions.freeze_load_estimate_at_T``); a push
    before T is still taken for load.
    """

    def __init__(self, arm, *, n_arms: int = 1, period_s: float, prior_kg=None,
                 prior_variance_kg2=None, sigma: float = 1e-3, drive_index=None,
                 hold_step_s: float | None = None, ignore_before_s: float = 0.0,
                 until_s: float | None = None):
        Diagram.__init__(self)
        _check_drive_index(drive_index, arm.n_joints * int(n_arms))  # before any Drake work
        if hold_step_s is not None:
            _steps_per_period(float(period_s), float(hold_step_s))
        builder = DiagramBuilder()
        core = builder.AddNamedSystem("estimator", _LoadEstimatorCore(
            arm, n_arms=n_arms, period_s=period_s, prior_kg=prior_kg,
            prior_variance_kg2=prior_variance_kg2, sigma=sigma, drive_index=drive_index,
            hold_step_s=hold_step_s, ignore_before_s=ignore_before_s, until_s=until_s))
        gear = builder.ExportInput(core.gear_input, "gear_state")
        drive = builder.ExportInput(core.drive_input, "drive_state")
        impulse = None
        if hold_step_s is not None:
            impulse = builder.AddNamedSystem("spring_impulse", SpringImpulse(
                arm, n_arms=n_arms, hold_step_s=hold_step_s, drive_index=drive_index))
            builder.ConnectInput(gear, impulse.gear_input)
            builder.ConnectInput(drive, impulse.drive_input)
            builder.Connect(impulse.integrals_output, core.integrals_input)
        builder.ExportOutput(core.load_output, "load_kg")
        builder.ExportOutput(core.variance_output, "variance_kg2")
        builder.BuildInto(self)
        self.set_name("load_estimator")
        self.estimator, self.spring_impulse = core, impulse
        self.default_prior = core.default_prior  # (mean, variance) per arm, as constructed
        self.arm, self.n_arms, self.period_s = arm, core.n_arms, core.period_s
        self.hold_step_s, self.until_s = core.hold_step_s, core.until_s
        self.gear_input, self.drive_input = self.get_input_port(0), self.get_input_port(1)
        self.load_output, self.variance_output = self.get_output_port(0), self.get_output_port(1)

    def set_prior(self, context, prior_kg, prior_variance_kg2=None) -> None:
        """Set the prior in this system's ``context`` (``GetMyMutableContextFromRoot``)."""
        self.estimator.set_prior(self.GetMutableSubsystemContext(self.estimator, context),
                                 prior_kg, prior_variance_kg2)

    def reset(self, context) -> None:
        """Restart the SpringImpulse's running sums in this system's ``context``
        (``GetMyMutableContextFromRoot``): for a new rollout in a reused Context (the
        estimator's own state restarts at ``Simulator.Initialize``; the sums, Drake
        primitives, only in a new Context)."""
        if self.spring_impulse is not None:
            self.spring_impulse.reset(
                self.GetMutableSubsystemContext(self.spring_impulse, context))


class _LoadEstimatorCore(LeafSystem):
    """The estimator proper of :class:`LoadEstimator` (its docstring has the method; it checks
    the arguments before building this)."""

    # what a sample keeps, N numbers each (the SpringImpulse's sums stay 0 for a continuous
    # gear); the period's equations are linear in their increments [.] and end sums, plus the
    # two [M] v_mean terms
    _ROWS = ("Q", "dQ", "Theta", "theta", "theta_dot", "p0", "p1", "r0", "r1", "delta",
             "gear_v")
    _ROW = {name: i for i, name in enumerate(_ROWS)}

    def __init__(self, arm, *, n_arms: int = 1, period_s: float, prior_kg=None,
                 prior_variance_kg2=None, sigma: float = 1e-3, drive_index=None,
                 hold_step_s: float | None = None, ignore_before_s: float = 0.0,
                 until_s: float | None = None):
        LeafSystem.__init__(self)
        self.arm, self.n_arms, self.period_s = arm, int(n_arms), float(period_s)
        self.until_s = np.inf if until_s is None else float(until_s)
        n, B = arm.n_joints, self.n_arms
        N = n * B
        prior, prior_var = _load_prior(arm, prior_kg, prior_variance_kg2, B)
        self.default_prior = (prior, prior_var)  # per arm, as constructed
        # the estimator's own model of the bank (a controller's model: never the simulated one)
        self._bank = _ControllerBank(arm, B)
        self._ctx1, self._ctx0 = self._bank.ctx1, self._bank.ctx0
        self._k = np.tile(arm.stiffness, B)
        self._c = np.tile(arm.damping, B)
        self._constant_part0 = self._probe_constant_part0()
        self.hold_step_s = None if hold_step_s is None else float(hold_step_s)
        if self._constant_part0 is not None:
            self._integral0 = self._integral(self._constant_part0[1], self._constant_part0[1])
        self.drive_index = None if drive_index is None else np.asarray(drive_index, dtype=int)

        self.prior_parameter = self.DeclareNumericParameter(BasicVector(prior))
        self.prior_variance_parameter = self.DeclareNumericParameter(BasicVector(prior_var))
        self.sigma_parameter = self.DeclareNumericParameter(BasicVector([float(sigma)]))
        self._prior_terms = self.DeclareCacheEntry(
            "prior mean x information, prior information and 1 / sigma^2",
            ValueProducer(allocate=lambda: AbstractValue.Make(()), calc=self._calc_prior_terms),
            prerequisites_of_calc={self.all_parameters_ticket()})
        self.gear_input = self.DeclareVectorInputPort("gear_state", 2 * N)
        self.drive_input = self.DeclareVectorInputPort("drive_state", 2 * N)
        if self.hold_step_s is not None:  # a discrete plant: the SpringImpulse's sums
            self.integrals_input = self.DeclareVectorInputPort("integrals", 4 * N)
        # state: [count of samples, A (B), b (B), the last sample: the rows _ROWS (N each),
        #         M0, M1 blocks (B n n); the posterior: estimate, variance (B)]
        R = len(self._ROWS)
        self._n_state = 1 + 2 * B + R * N + 2 * B * n * n + 2 * B
        self._rows_at = 1 + 2 * B
        self._weights = {}  # the linear part of (y, phi) in the rows' [.] and sums, by case
        self._inc_sum = np.empty((2, R, N))
        self.DeclareDiscreteState(self._n_state)
        # a discrete plant: at the period's ticks when Drake puts them on the plant's ticks to
        # the bit (j period == (j r) h up to until_s: 40 ms over 10 or 20 ms steps), reading
        # the state and sums there as the plant's update does; else (60 ms over 10 ms differ by
        # an ulp at j = 11, and an estimator that never freezes has no end to check) half a
        # step after them, strictly between the plant's ticks: the state the plant reached at
        # tick + h, and the sums up to it
        self._lag = 0.0 if self.hold_step_s is None or _ticks_coincide(
            self.period_s, self.hold_step_s, self.until_s) else 0.5 * self.hold_step_s
        self.DeclarePeriodicDiscreteUpdateEvent(self.period_s, self._lag, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._reset)
        self.ignore_before_s = float(ignore_before_s)
        self.load_output = self.DeclareVectorOutputPort(
            "load_kg", B, self._calc_load,
            prerequisites_of_calc={self.xd_ticket(), self.all_parameters_ticket()})
        self.variance_output = self.DeclareVectorOutputPort(
            "variance_kg2", B, self._calc_variance,
            prerequisites_of_calc={self.xd_ticket(), self.all_parameters_ticket()})

    # -- parameters --------------------------------------------------------------------------
    def set_prior(self, context, prior_kg, prior_variance_kg2=None) -> None:
        B = self.n_arms
        prior = np.broadcast_to(np.asarray(prior_kg, dtype=float), (B,))
        context.get_mutable_numeric_parameter(self.prior_parameter).SetFromVector(prior)
        if prior_variance_kg2 is not None:
            var = np.broadcast_to(np.asarray(prior_variance_kg2, dtype=float), (B,))
            if not np.all(var > 0):
                raise ValueError("prior variance must be > 0")
            context.get_mutable_numeric_parameter(self.prior_variance_parameter).SetFromVector(
                var)

    # -- model terms -------------------------------------------------------------------------
    def _terms(self, ctx, theta, theta_dot):
        """(M blocks (B, n, n), C - tau_g (N)) in arm-major order at (theta, theta_dot)."""
        return self._bank.terms(ctx, theta, theta_dot)

    def _probe_constant_part0(self):
        """The load-free part (M0, c0 - g0) if it does not depend on the state, else None."""
        rng = np.random.default_rng(0)
        N = self.arm.n_joints * self.n_arms
        first = None
        for _ in range(3):
            theta, theta_dot = rng.uniform(-1.5, 1.5, N), rng.uniform(-2, 2, N)
            M0, r0 = self._terms(self._ctx0, theta, theta_dot)
            if first is None:
                first = (M0, r0)
            elif np.max(np.abs(M0 - first[0])) > 1e-14 or np.max(np.abs(r0)) > 1e-12:
                return None
        return first if np.max(np.abs(first[1])) <= 1e-12 else None

    def _views(self, x):
        """(rows (R, N), M0 blocks, M1 blocks (B, n, n)) of the sample kept in state ``x``."""
        B, n = self.n_arms, self.arm.n_joints
        a = self._rows_at
        b = a + len(self._ROWS) * n * B
        blocks = x[b:b + 2 * B * n * n].reshape(2, B, n, n)
        return x[a:b].reshape(len(self._ROWS), -1), blocks[0], blocks[1]

    def _linear_weights(self, general: bool) -> np.ndarray:
        """W (2, 2, R, N): (y, phi) = sum over [.] (W[:, 0]) and end sums (W[:, 1]) of the
        rows, weighted per joint -- everything of the period's equations but the [M] v_mean
        terms and the constant int(c0 - g0) dt (see ``_update``)."""
        if general not in self._weights:
            R = self._ROW
            N = self._k.size
            W = np.zeros((2, 2, len(self._ROWS), N))
            P, h = self.period_s, self.hold_step_s
            y, phi = W[0], W[1]
            if h is None:
                # a continuous gear: int k (q - theta) dt by the trapezoid with its end-slope
                # correction (O(period^4)), k (P / 2) sum(delta) + k P^2 / 12 [dtheta - dq];
                # the damping c int d(q - theta)/dt dt = c [delta]
                y[1, R["delta"]] = 0.5 * P * self._k
                y[0, R["theta_dot"]] = P * P / 12 * self._k
                y[0, R["gear_v"]] = -P * P / 12 * self._k
                y[0, R["delta"]] = self._c
            else:
                # the discrete plant holds the gear's k q + c dq/dt and the spring's -k theta
                # over each step (summed exactly by the SpringImpulse): k ([Q] - [Theta]) +
                # c [dQ]; its damping -c dtheta/dt is implicit, so its impulse is -c [theta]
                y[0, R["Q"]], y[0, R["Theta"]] = self._k, -self._k
                y[0, R["dQ"]], y[0, R["theta"]] = self._c, -self._c
            y[0, R["p0"]] = -1.0
            phi[0, R["p1"]] = 1.0
            # + int r1 dt in phi and (general) - int r0 dt in y, over the period as in
            # :meth:`_integral`: (P / 2) sum(r) - (h / 2) [r]
            for out, r, sign in [(phi, R["r1"], 1.0)] + ([(y, R["r0"], -1.0)] if general
                                                          else []):
                out[1, r] = sign * 0.5 * P
                if h is not None:
                    out[0, r] = -sign * 0.5 * h
            self._weights[general] = W
        return self._weights[general]

    def _reset(self, context, discrete_state):
        x = np.zeros(self._n_state)
        B = self.n_arms
        x[-2 * B:] = np.concatenate(self._posterior(context, np.zeros(B), np.zeros(B)))
        discrete_state.get_mutable_vector(0).SetFromVector(x)

    def _integral(self, f0, f1):
        """int f dt over one period from its ends: the trapezoid, or -- for a quantity the
        discrete plant holds over each step h (explicit) -- the left Riemann sum at step h,
        trapezoid - (h / 2) [f] (Euler-Maclaurin), both to O(period^2)."""
        T = 0.5 * self.period_s * (f0 + f1)
        return T if self.hold_step_s is None else T - 0.5 * self.hold_step_s * (f1 - f0)

    def _update(self, context, discrete_state):
        # ``discrete_state`` holds a copy of the current state on entry (Drake's contract): an
        # update that changes nothing returns at once; the new state is written into it, the
        # last sample's part by views
        t = context.get_time() + self._lag  # the instant the inputs show
        if t > self.until_s + 1e-9:
            return  # frozen: no sample after until_s can add data, and the estimate is final
        x = context.get_discrete_state(0).get_value()
        count = int(round(x[0]))
        B, n = self.n_arms, self.arm.n_joints
        N = B * n
        new = discrete_state.get_mutable_vector(0).get_mutable_value()
        rows, M0, M1 = self._views(new)
        # this sample: inputs, then Drake's model terms (M1, r1 per kg: the 1 kg context
        # minus the load-free part)
        R = self._ROW
        gear = self.gear_input.Eval(context)
        theta, theta_dot = _arm_major(self.drive_input.Eval(context), self.drive_index, N)
        if self.hold_step_s is not None:  # the SpringImpulse's sums, arm-major
            sums = self.integrals_input.Eval(context)
            rows[R["Q"]:R["Q"] + 2] = sums[:2 * N].reshape(2, N)  # Q, dQ
            rows[R["Theta"]] = _arm_major(sums[2 * N:], self.drive_index, N)[0]
        rows[R["theta"]], rows[R["theta_dot"]], rows[R["gear_v"]] = theta, theta_dot, gear[N:]
        np.subtract(gear[:N], theta, out=rows[R["delta"]])
        general = self._constant_part0 is None
        Mk, rk = self._terms(self._ctx1, theta, theta_dot)
        if general:
            M0[:], rows[R["r0"]] = self._terms(self._ctx0, theta, theta_dot)
        else:
            M0[:], rows[R["r0"]] = self._constant_part0
        np.subtract(Mk, M0, out=M1)
        np.subtract(rk, rows[R["r0"]], out=rows[R["r1"]])
        # p = M dtheta/dt per arm: np.vecdot over the block rows (a fraction of a stacked
        # matmul's cost for n x n blocks)
        v = theta_dot.reshape(B, 1, n)
        np.vecdot(M0, v, out=rows[R["p0"]].reshape(B, n))
        np.vecdot(M1, v, out=rows[R["p1"]].reshape(B, n))
        A, b = new[1:1 + B], new[1 + B:1 + 2 * B]  # views: updated in place
        if count > 0 and self.ignore_before_s + 1e-9 < t:
            old, M0_old, M1_old = self._views(x)
            inc_sum = self._inc_sum  # [.] and end sums of every row (scratch)
            np.subtract(rows, old, out=inc_sum[0])
            np.add(rows, old, out=inc_sum[1])
            y, phi = np.einsum("okrj,krj->oj", self._linear_weights(general), inc_sum)
            # int dM/dt dtheta/dt dt as [M] times the mean velocity
            v_mean = (0.5 * inc_sum[1, R["theta_dot"]]).reshape(B, 1, n)
            phi -= np.vecdot(M1 - M1_old, v_mean).ravel()
            if general:
                y += np.vecdot(M0 - M0_old, v_mean).ravel()
            else:  # dM0 = 0: only the constant int(c0 - g0) dt is left of the load-free part
                y -= self._integral0
            # the sums over each arm's joints
            phi, y = phi.reshape(B, n), y.reshape(B, n)
            A += np.vecdot(phi, phi)
            b += np.vecdot(phi, y)
        new[0] = count + 1
        new[-2 * B:-B], new[-B:] = self._posterior(context, A, b)

    def _posterior(self, context, A, b):
        """(estimate, variance) from the sums A = sum |phi|^2, b = sum phi . y and the prior."""
        prior_info, info0, inv_s2 = self._prior_terms.Eval(context)
        info = info0 + A * inv_s2
        return (prior_info + b * inv_s2) / info, 1.0 / info

    def _calc_prior_terms(self, context, value) -> None:
        """(prior mean x prior information, prior information, 1 / sigma^2)."""
        p = context.get_numeric_parameter
        info0 = 1.0 / p(self.prior_variance_parameter).get_value()
        value.set_value((p(self.prior_parameter).get_value() * info0, info0,
                         1.0 / p(self.sigma_parameter).get_value()[0] ** 2))

    def _calc_load(self, context, output):
        output.SetFromVector(context.get_discrete_state(0).get_value()[-2 * self.n_arms:
                                                                       -self.n_arms])

    def _calc_variance(self, context, output):
        output.SetFromVector(context.get_discrete_state(0).get_value()[-self.n_arms:])


# -- self-calibration: identify m, k, c; correct the feed-forward (issue 13) ----------------------
class PlantIdentifier(LeafSystem):
    r"""Online identification of the point load m and every joint's spring k and damper c.

    Inputs ``gear_state`` [q, dq/dt] (the DMP's ``desired_state``, exactly known) and
    ``drive_state`` [theta, dtheta/dt] (the plant's or an encoder's), arm-major, n joints per
    arm. Outputs ``load_kg`` (n_arms), ``variance_kg2`` (n_arms, the posterior variance of m),
    ``stiffness`` (n_arms n, N m / rad) and ``damping`` (n_arms n, N m s / rad).

    **Regression.** The drive-side equation of motion of :class:`LoadEstimator`, integrated over
    one period [t_k, t_k+1] through the momentum (no theta''), with k and c unknown too:

        k_j a_j + c_j b_j - m phi_j = d_j            (joint j of an arm, one row per joint)

    a_j = int (q - theta)_j dt, b_j = the damper's impulse per unit c (= [q - theta]_j for a
    continuous gear; sum_i h dq_i/dt - [theta] for the discrete plant, which holds the gear's
    c dq/dt over each step h and treats the drive side's -c dtheta/dt implicitly), phi_j the
    load's regressor per kg (Drake: [p1] - int(dM1 theta' - c1 + g1)) and d_j the load-free part
    [p0] - int(dM0 theta' - c0 + g0) (the rotor inertias for massless segments). Linear in
    x = (m, k_1..k_n, c_1..c_n): Gaussian posterior from the prior N(x0, P0) and row errors
    N(0, sigma^2) -- information Lambda = P0^-1 + sum H^T H / sigma^2, x_hat = Lambda^-1
    (P0^-1 x0 + sum H^T d / sigma^2), computed in coordinates scaled by x0 (all O(1)).

    **Identifiability.** At rest q - theta = G(theta, m) / k, i.e. k_j delta_j = G0_j + m G1_j:
    with massless segments (G0 = 0) only the ratios m / k_j are determined there, and c not at
    all (no velocity). The movement separates them: c from the windows where the gear and drive
    velocities differ, m from k through the inertial terms m (M1 theta'' + c1), which are not
    proportional to the gravity regressor G1. Without movement the prior decides where on the
    ridge m / k_j = const the estimate lies -- harmless for the rest offset, which needs only
    G(theta*, m) / k. Priors: ``prior_kg`` / ``prior_variance_kg2`` as the LoadEstimator,
    k and c at the model's values with relative standard deviations ``k_rel_std`` and
    ``c_rel_std`` (parameters of the constructor).

    ``identify_until_s``: windows ending after it are ignored (the estimate is then frozen), so
    a disturbance during a long hold -- a push, a stiffness probe -- is not learnt as a model
    change (which would be integral action on the link error and stiffen the joint).
    """

    def __init__(self, arm, *, n_arms: int = 1, period_s: float, prior_kg=None,
                 prior_variance_kg2=None, k_rel_std: float = 0.2, c_rel_std: float = 0.3,
                 sigma: float = 1e-3, hold_step_s: float | None = None,
                 ignore_before_s: float = 0.0, identify_until_s: float | None = None):
        super().__init__()
        self.arm, self.n_arms, self.period_s = arm, int(n_arms), float(period_s)
        n, B = arm.n_joints, self.n_arms
        N = n * B
        self.n_params = P = 1 + 2 * n
        prior, prior_var = _load_prior(arm, prior_kg, prior_variance_kg2, B)
        self.default_prior = (prior, prior_var)  # per arm, as constructed
        self._bank = _ControllerBank(arm, B)
        self._ctx1, self._ctx0 = self._bank.ctx1, self._bank.ctx0
        self._k0 = np.asarray(arm.stiffness, dtype=float)
        self._c0 = np.asarray(arm.damping, dtype=float)
        self.k_rel_std, self.c_rel_std = float(k_rel_std), float(c_rel_std)
        self.prior_parameter = self.DeclareNumericParameter(BasicVector(prior))
        self.prior_variance_parameter = self.DeclareNumericParameter(BasicVector(prior_var))
        self.sigma_parameter = self.DeclareNumericParameter(BasicVector([float(sigma)]))
        self.gear_input = self.DeclareVectorInputPort("gear_state", 2 * N)
        self.drive_input = self.DeclareVectorInputPort("drive_state", 2 * N)
        # state: [count, info (B P P), vector (B P), held a (N), held sum h dq (N), at the last
        #         sample: delta, theta, theta dot, gear velocity, p0, p1, r0, r1 (N each),
        #         M0, M1 (B n n each); posterior x_hat (B P), var m (B)]
        self._sizes = (1, B * P * P, B * P, N, N) + (N,) * 8 + (B * n * n,) * 2 + (B * P, B)
        self._n_state = int(sum(self._sizes))
        self.DeclareDiscreteState(self._n_state)
        self.hold_step_s = None if hold_step_s is None else float(hold_step_s)
        step = self.period_s
        self._steps_per_period = 1
        if self.hold_step_s is not None:
            r = self.period_s / self.hold_step_s
            if abs(r - round(r)) > 1e-9 or round(r) < 1:
                raise ValueError(f"the identifier period {period_s} s must be a multiple of "
                                 f"the hold step {hold_step_s} s")
            self._steps_per_period = int(round(r))
            step = self.hold_step_s
        self.ignore_before_s = float(ignore_before_s)
        self.identify_until_s = np.inf if identify_until_s is None else float(identify_until_s)
        self.DeclarePeriodicDiscreteUpdateEvent(step, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._reset)
        deps = {self.xd_ticket(), self.all_parameters_ticket()}
        self.load_output = self.DeclareVectorOutputPort(
            "load_kg", B, lambda c, o: o.SetFromVector(self._x(c)[:, 0]),
            prerequisites_of_calc=deps)
        self.variance_output = self.DeclareVectorOutputPort(
            "variance_kg2", B, lambda c, o: o.SetFromVector(self._parts(
                c.get_discrete_state(0).get_value())[-1]), prerequisites_of_calc=deps)
        self.stiffness_output = self.DeclareVectorOutputPort(
            "stiffness", N, lambda c, o: o.SetFromVector(self._x(c)[:, 1:1 + n].ravel()),
            prerequisites_of_calc=deps)
        self.damping_output = self.DeclareVectorOutputPort(
            "damping", N, lambda c, o: o.SetFromVector(self._x(c)[:, 1 + n:].ravel()),
            prerequisites_of_calc=deps)

    def set_prior(self, context, prior_kg, prior_variance_kg2=None) -> None:
        B = self.n_arms
        context.get_mutable_numeric_parameter(self.prior_parameter).SetFromVector(
            np.broadcast_to(np.asarray(prior_kg, dtype=float), (B,)))
        if prior_variance_kg2 is not None:
            var = np.broadcast_to(np.asarray(prior_variance_kg2, dtype=float), (B,))
            if not np.all(var > 0):
                raise ValueError("prior variance must be > 0")
            context.get_mutable_numeric_parameter(self.prior_variance_parameter).SetFromVector(
                var)

    # -- helpers --------------------------------------------------------------------------
    def _parts(self, x):
        out, i = [], 0
        for s in self._sizes:
            out.append(x[i:i + s])
            i += s
        return out

    def _x(self, context) -> np.ndarray:
        return self._parts(context.get_discrete_state(0).get_value())[-2].reshape(
            self.n_arms, self.n_params)

    def _terms(self, ctx, theta, theta_dot):
        """(M blocks (B, n, n), C - tau_g (N)) in arm-major order at (theta, theta_dot)."""
        return self._bank.terms(ctx, theta, theta_dot)

    def _model_terms(self, theta, theta_dot):
        M1, r1 = self._terms(self._ctx1, theta, theta_dot)
        M0, r0 = self._terms(self._ctx0, theta, theta_dot)
        M1, r1 = M1 - M0, r1 - r0
        v = theta_dot.reshape(self.n_arms, -1, 1)
        return (M0 @ v).ravel(), (M1 @ v).ravel(), r0, r1, M0, M1

    def _scales_and_prior(self, context):
        """x0 (B, P) (the prior means: also the scales) and the prior information (B, P)."""
        p = context.get_numeric_parameter
        m0 = p(self.prior_parameter).get_value()
        vm = p(self.prior_variance_parameter).get_value()
        B, n = self.n_arms, self.arm.n_joints
        x0 = np.column_stack([m0, np.tile(self._k0, (B, 1)), np.tile(self._c0, (B, 1))])
        rel2 = np.column_stack([vm / m0 ** 2, np.full((B, n), self.k_rel_std ** 2),
                                np.full((B, n), self.c_rel_std ** 2)])
        return x0, 1.0 / rel2

    def _posterior(self, context, info, vec):
        """(x_hat (B, P), var m (B)) from the sums info = sum H^T H, vec = sum H^T d."""
        B, P = self.n_arms, self.n_params
        x0, prior_info = self._scales_and_prior(context)
        s2 = context.get_numeric_parameter(self.sigma_parameter).get_value()[0] ** 2
        info = info.reshape(B, P, P)
        vec = vec.reshape(B, P)
        xs, var = np.empty((B, P)), np.empty(B)
        for a in range(B):
            S = x0[a]
            L = np.diag(prior_info[a]) + info[a] * np.outer(S, S) / s2  # scaled coordinates
            u = np.linalg.solve(L, prior_info[a] + S * vec[a] / s2)
            xs[a] = S * u
            var[a] = S[0] ** 2 * np.linalg.inv(L)[0, 0]
        return xs, var

    def _reset(self, context, discrete_state):
        x = np.zeros(self._n_state)
        B, P = self.n_arms, self.n_params
        xs, var = self._posterior(context, np.zeros(B * P * P), np.zeros(B * P))
        x[-B * P - B:] = np.concatenate([xs.ravel(), var])
        discrete_state.get_mutable_vector(0).SetFromVector(x)

    def _integral(self, f0, f1):
        T = 0.5 * self.period_s * (f0 + f1)
        return T if self.hold_step_s is None else T - 0.5 * self.hold_step_s * (f1 - f0)

    def _drive(self, context):
        N = self.arm.n_joints * self.n_arms
        gear = self.gear_input.Eval(context)
        drive = self.drive_input.Eval(context)
        return gear[:N], gear[N:], drive[:N], drive[N:]

    def _update(self, context, discrete_state):
        # ``discrete_state`` holds a copy of the current state on entry (Drake's contract)
        if context.get_time() > self.identify_until_s + 1e-9:
            return  # frozen: no later window is used, and the estimate is final
        x = context.get_discrete_state(0).get_value()
        parts = self._parts(x)
        count = int(round(parts[0][0]))
        B, n, P = self.n_arms, self.arm.n_joints, self.n_params
        N = B * n
        q, qd, theta, theta_dot = self._drive(context)
        h = self.hold_step_s
        if h is not None and count % self._steps_per_period:
            state = x.copy()
            state[0] = count + 1
            i = 1 + B * P * P + B * P
            state[i:i + N] += h * (q - theta)
            state[i + N:i + 2 * N] += h * qd
            discrete_state.get_mutable_vector(0).SetFromVector(state)
            return
        _, info, vec, held_a, held_qd, *old = parts[:-2]
        delta = q - theta
        new_terms = self._model_terms(theta, theta_dot)
        info, vec = info.copy(), vec.copy()
        t = context.get_time()
        if count > 0 and self.ignore_before_s + 1e-9 < t <= self.identify_until_s + 1e-9:
            d0, th0, v0, qd0, p00, p10, r00, r10, M00, M10 = old
            M00, M10 = M00.reshape(B, n, n), M10.reshape(B, n, n)
            p01, p11, r01, r11, M01, M11 = new_terms
            v_mean = (0.5 * (v0 + theta_dot)).reshape(B, -1, 1)
            dM0v = ((M01 - M00) @ v_mean).ravel()
            dM1v = ((M11 - M10) @ v_mean).ravel()
            if h is None:
                hp = self.period_s
                a = 0.5 * hp * (d0 + delta) + hp * hp / 12 * ((qd0 - v0) - (qd - theta_dot))
                b = delta - d0
            else:
                a, b = held_a, held_qd - (theta - th0)
            d = (p01 - p00) - dM0v + self._integral(r00, r01)
            phi = (p11 - p10) - dM1v + self._integral(r10, r11)
            H = np.zeros((B, n, P))
            H[:, :, 0] = -phi.reshape(B, n)
            idx = np.arange(n)
            H[:, idx, 1 + idx] = a.reshape(B, n)
            H[:, idx, 1 + n + idx] = b.reshape(B, n)
            info += np.einsum("bip,biq->bpq", H, H).ravel()
            vec += np.einsum("bip,bi->bp", H, d.reshape(B, n)).ravel()
        held_a = np.zeros(N) if h is None else h * delta
        held_qd = np.zeros(N) if h is None else h * qd
        p0, p1, r0, r1, M0, M1 = new_terms
        xs, var = self._posterior(context, info, vec)
        discrete_state.get_mutable_vector(0).SetFromVector(np.concatenate(
            [[count + 1], info, vec, held_a, held_qd, delta, theta, theta_dot, qd, p0, p1, r0,
             r1, M0.ravel(), M1.ravel(), xs.ravel(), var]))


class GoalChangeFeedforward(LeafSystem):
    r"""After a goal change, the gear command that brings the *link* to the new goal (issue 9).

    Inputs ``desired_state`` [y, dy/dt] (the DMP's gear command), ``goal_rad`` (the DMP's joint
    goal theta*), ``load_kg`` (n_arms; the ``load_kg`` parameter when unconnected) and
    ``drive_state`` [theta, dtheta/dt] (arm-major; read only at the instant of a change);
    output ``gear_state`` for the springs: the DMP's command until an arm's goal changes, then
    the command computed here.

    **Why.** The trained f2 shapes the gear for the movement it was trained on, including the
    lag of the deflection D = q - theta behind the torque the link needs: c dD/dt + k D =
    tau_need, time constant c / k (0.6 s for planar2). A goal change mid-movement leaves the
    link with a motion, and a lag, nothing was trained for; with the DMP alone the worst grid
    switch at t = 1 s is still 3.5 mm off at T + 1 s, decaying with c / k.

    **When.** A change before ``handover_s`` (default T / 2) is left to the DMP alone until
    then: early in the movement the link moves fast (6 rad/s at t = 0.3 s for planar2), f1 is
    still strong and rescaled to the new goal, and a plan from that state would overshoot
    (0.55 rad past a joint limit on grid switches at t = 0.3 s); from T / 2 on the plan takes
    over from wherever the link is. A change after it is planned at once.

    **What it does.** At the change (time t_s) it reads the link state (theta_s,
    dtheta_s) once and plans a link path theta_d(t): the quintic (minimum-jerk family, Flash &
    Hogan 1985) from (theta_s, dtheta_s, ddtheta_s) to (theta*, 0, 0) in
    D = max(T - t_s, ``min_duration_s``), i.e. arriving at the movement's end T when the change
    leaves time for it; ddtheta_s is the link acceleration the current gear command produces
    (from the model), so the spring torque does not jump. The drive side obeys
    M theta'' + C - tau_g = k (q - theta) + c (dq/dt - dtheta/dt), so the link follows theta_d
    exactly (in the model) if the gear solves the first-order equation

        c dq/dt + k q = F(t) = M(theta_d) theta_d'' + C(theta_d, theta_d') - tau_g(theta_d)
                               + k theta_d + c theta_d',

    from q(t_s) = the current gear position (the deflection is then consistent: the link's
    series-elastic dynamics are differentially flat in theta). The terms are Drake's
    (``CalcMassMatrix``, ``CalcBiasTerm``, ``CalcGravityGeneralizedForces`` on the controller's
    own plant at load 0 and 1 kg: linear in the load, the known or estimated one). After
    t_s + D, theta_d = theta* and q -> theta* + G(theta*) / k: the static rest, so the joint
    shows the spring's own stiffness k to a push. Pure feed-forward apart from the one reading
    at t_s (a push at that very instant would be carried into the plan). Another change
    re-plans from the link state then.

    With issue 13's ``--adapt`` the identified k and c (ports ``stiffness``, ``damping``)
    replace the model's in F and in the gear's filter, and ``replan_at_s`` (0.75 T there) plans
    the *same* goal anew from the link state at that time, with the identified (m, k, c). Why
    unconditionally: with the load hidden only k / m and c / m are identifiable (their common
    scale drops out of the gear command), and a spring error k' = s k alone looks like the load
    m / s, which the mixing absorbs -- but a damper ratio c' / k' != c / k does not, and the
    trained f2's shaping assumes the model's. A decision "replan only on mismatch" was tried
    and dropped: it is discontinuous, and the engine's Richardson pair (10 / 20 ms) decided
    differently near the threshold, which extrapolated to nonsense (0.32 rad past a limit).

    Discrete, period h: the gear torque k q + c dq/dt is held at F(t + h/2) over each step and
    q advances exactly for that held value, q <- F/k + (q - F/k) exp(-h k / c). An arm whose
    goal never changes gets the DMP's command through bit for bit.
    """

    def __init__(self, arm, *, n_arms: int = 1, period_s: float, arrive_at_s: float,
                 min_duration_s: float = 0.5, handover_s: float | None = None, load_kg=None,
                 drive_index=None, replan_at_s: float | None = None):
        super().__init__()
        self.arm, self.n_arms, self.period_s = arm, int(n_arms), float(period_s)
        if not (arrive_at_s > 0 and min_duration_s > 0):
            raise ValueError("arrive_at_s and min_duration_s must be > 0")
        self.arrive_at_s, self.min_duration_s = float(arrive_at_s), float(min_duration_s)
        self.handover_s = 0.5 * self.arrive_at_s if handover_s is None else float(handover_s)
        self.replan_at_s = None if replan_at_s is None else float(replan_at_s)
        self.drive_index = None if drive_index is None else np.asarray(drive_index, dtype=int)
        n, B = arm.n_joints, self.n_arms
        N = n * B
        self._bank = _ControllerBank(arm, B)
        self._ctx1, self._ctx0 = self._bank.ctx1, self._bank.ctx0
        self._k = np.tile(np.asarray(arm.stiffness, dtype=float), B)
        self._c = np.tile(np.asarray(arm.damping, dtype=float), B)
        load = 0.5 * (arm.grid.loads_kg[0] + arm.grid.loads_kg[-1]) if load_kg is None else load_kg
        self.load_parameter = self.DeclareNumericParameter(
            BasicVector(np.broadcast_to(np.asarray(load, dtype=float), (B,)).copy()))
        self.desired_state_input = self.DeclareVectorInputPort("desired_state", 2 * N)
        self.goal_input = self.DeclareVectorInputPort("goal_rad", N)
        self.load_input = self.DeclareVectorInputPort("load_kg", B)
        self.drive_input = self.DeclareVectorInputPort("drive_state", 2 * N)
        # optional: identified springs and dampers (issue 13's PlantIdentifier); the model's
        # when unconnected
        self.stiffness_input = self.DeclareVectorInputPort("stiffness", N)
        self.damping_input = self.DeclareVectorInputPort("damping", N)
        # state: [started, active (B), t_s (B), duration (B), pending (B), checked (B), then N
        #         each: goal at the last update, the plan's 6 polynomial coefficients,
        #         q (next), gear out, dgear out]
        self._n_state = 1 + 5 * B + 10 * N
        self.DeclareDiscreteState(self._n_state)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period_s, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._reset)
        self.gear_state_output = self.DeclareVectorOutputPort(
            "gear_state", 2 * N, self._calc_gear,
            prerequisites_of_calc={self.xd_ticket(), self.desired_state_input.ticket()})

    def set_load(self, context, load_kg) -> None:
        context.get_mutable_numeric_parameter(self.load_parameter).SetFromVector(
            np.broadcast_to(np.asarray(load_kg, dtype=float), (self.n_arms,)))

    def _load(self, context) -> np.ndarray:
        if self.load_input.HasValue(context):
            return self.load_input.Eval(context)
        return context.get_numeric_parameter(self.load_parameter).get_value()

    def _springs(self, context):
        """(k, c) per joint: identified (held within [0.25, 4] x the model's) or the model's."""
        k, c = self._k, self._c
        if self.stiffness_input.HasValue(context):
            k = np.clip(self.stiffness_input.Eval(context), 0.25 * k, 4.0 * k)
        if self.damping_input.HasValue(context):
            c = np.clip(self.damping_input.Eval(context), 0.25 * c, 4.0 * c)
        return k, c

    def _split(self, x):
        B, N = self.n_arms, self.arm.n_joints * self.n_arms
        head = (x[0], x[1:1 + B], x[1 + B:1 + 2 * B], x[1 + 2 * B:1 + 3 * B],
                x[1 + 3 * B:1 + 4 * B], x[1 + 4 * B:1 + 5 * B])
        i0 = 1 + 5 * B
        goal = x[i0:i0 + N]
        coef = x[i0 + N:i0 + 7 * N].reshape(6, N)
        q, gear, gear_dot = (x[i0 + (7 + i) * N:i0 + (8 + i) * N] for i in range(3))
        return (*head, goal, coef, q, gear, gear_dot)

    def _reset(self, context, discrete_state):
        discrete_state.get_mutable_vector(0).SetFromVector(np.zeros(self._n_state))

    def _terms(self, ctx, theta, theta_dot):
        """(M blocks (B, n, n), C - tau_g (N)) in arm-major order at (theta, theta_dot)."""
        return self._bank.terms(ctx, theta, theta_dot)

    def dynamics(self, theta, theta_dot, load_kg):
        """(M (B, n, n), C - tau_g (N)) of every arm with its load."""
        n = self.arm.n_joints
        load = np.asarray(load_kg, dtype=float)
        M1, r1 = self._terms(self._ctx1, theta, theta_dot)
        M0, r0 = self._terms(self._ctx0, theta, theta_dot)
        return M0 + load.reshape(-1, 1, 1) * (M1 - M0), r0 + np.repeat(load, n) * (r1 - r0)

    @staticmethod
    def quintic(p0, v0, a0, p1, duration):
        """Coefficients (6, N) of p(t) = sum c_i t^i with p, p', p'' = (p0, v0, a0) at 0 and
        (p1, 0, 0) at ``duration`` (N each)."""
        D = duration
        d = p1 - p0 - v0 * D - 0.5 * a0 * D * D
        dv = -v0 - a0 * D
        da = -a0
        return np.stack([p0, v0, 0.5 * a0, (10 * d - 4 * dv * D + 0.5 * da * D * D) / D ** 3,
                         (-15 * d + 7 * dv * D - da * D * D) / D ** 4,
                         (6 * d - 3 * dv * D + 0.5 * da * D * D) / D ** 5])

    @staticmethod
    def evaluate(coef, s):
        """(p, p', p'') of the polynomial ``coef`` (6, N) at times s (N) after its start."""
        powers = np.stack([s ** i for i in range(6)])
        p = (coef * powers).sum(axis=0)
        v = sum(i * coef[i] * s ** (i - 1) for i in range(1, 6))
        a = sum(i * (i - 1) * coef[i] * s ** (i - 2) for i in range(2, 6))
        return p, v, a

    def _plan_at(self, coef, t_s, duration, goal, t):
        n = self.arm.n_joints
        s = np.repeat(np.clip(t - t_s, 0.0, duration), n)
        p, v, a = self.evaluate(coef, s)
        after = np.repeat(t - t_s >= duration, n)
        return np.where(after, goal, p), np.where(after, 0.0, v), np.where(after, 0.0, a)

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(0).get_value()
        started, active, t_s, duration, pending, checked, goal0, coef, q, _, gear_dot0 = \
            self._split(x)
        n, B = self.arm.n_joints, self.n_arms
        N = n * B
        t = context.get_time()
        ys = self.desired_state_input.Eval(context)
        goal = self.goal_input.Eval(context)
        changed = np.zeros(B, dtype=bool)
        if started:
            changed = np.any(np.abs(goal - goal0).reshape(B, n) > 1e-12, axis=1)
        # a change before the handover time waits for it (the DMP alone handles it until then)
        pending = (pending > 0.5) | changed
        checked = checked > 0.5
        if self.replan_at_s is not None and t >= self.replan_at_s - 1e-9 and not checked.all():
            pending = pending | (~checked & ~(active > 0.5))
            checked = np.ones(B, dtype=bool)
        start = pending & (t >= self.handover_s - 1e-9)
        pending = pending & ~start
        was = active > 0.5
        active, t_s, duration = was | start, t_s.copy(), duration.copy()
        coef, q = coef.copy(), q.copy()
        gear, gear_dot = np.zeros(N), np.zeros(N)
        if active.any():
            load = self._load(context)
            k, c = self._springs(context)
            if start.any():
                theta, theta_dot = _arm_major(self.drive_input.Eval(context),
                                              self.drive_index, N)
                fresh = np.repeat(start, n)
                # where the gear is now: the DMP's, or the running plan's after an earlier change
                planned = np.repeat(was, n)
                q_now = np.where(planned, q, ys[:N])
                qd_now = np.where(planned, gear_dot0, ys[N:])
                M, r = self.dynamics(theta, theta_dot, load)
                rhs = k * (q_now - theta) + c * (qd_now - theta_dot) - r
                acc = np.linalg.solve(M, rhs.reshape(B, n, 1)).ravel()
                D = np.maximum(self.arrive_at_s - t, self.min_duration_s)
                plan = self.quintic(theta, theta_dot, acc, goal, np.full(N, D))
                coef = np.where(fresh[None], plan, coef)
                q = np.where(fresh, q_now, q)
                t_s = np.where(start, t, t_s)
                duration = np.where(start, D, duration)
            p, v, a = self._plan_at(coef, t_s, duration, goal, t + 0.5 * self.period_s)
            M, r = self.dynamics(p, v, load)
            F = (M @ a.reshape(B, n, 1)).ravel() + r + k * p + c * v
            on = np.repeat(active, n)
            gear = np.where(on, q, 0.0)
            gear_dot = np.where(on, (F - k * q) / c, 0.0)
            q = np.where(on, F / k + (q - F / k) * np.exp(-self.period_s * k / c), 0.0)
        new = np.concatenate([[1.0], active, t_s, duration, pending, checked, goal,
                              coef.ravel(), q, gear, gear_dot])
        discrete_state.get_mutable_vector(0).SetFromVector(new)

    def _calc_gear(self, context, output):
        x = context.get_discrete_state(0).get_value()
        _, active, _, _, _, _, _, _, _, gear, gear_dot = self._split(x)
        ys = self.desired_state_input.Eval(context)
        if not np.any(active > 0.5):
            output.SetFromVector(ys)
            return
        on = np.repeat(active > 0.5, self.arm.n_joints)
        N = on.size
        output.SetFromVector(np.concatenate([np.where(on, gear, ys[:N]),
                                             np.where(on, gear_dot, ys[N:])]))


class GearTable(LeafSystem):
    """The open-loop gear command of a discrete DMP, played from a table: output ``gear_state``.

    Without online signals the DMP is open loop -- the gear side follows y(t) whatever the arm
    does -- so CanonicalSystem -> DmpSystem (+ a one-node Mixer) produce, step by step, a
    sequence that :meth:`compute` evaluates ahead with the same discrete equations, in the same
    order of floating-point operations (tests/test_engine.py holds the two equal bit for bit).
    The rollout engine plays it from here: one cheap callback per plant step instead of the
    three systems' callbacks (``dmp-drake bench`` reports the gain). The table, rows
    [y_k, dy/dt_k] for t_k = k h, is an abstract parameter in the Context (set per rollout with
    :meth:`set_table`); between steps the row of the step that holds is output (zero-order
    hold, as the discrete DMP), past the last row the last one. The phase and basis features
    of every step are the same in every rollout: computed once per GearTable.
    """

    def __init__(self, *, ndof: int, time_step: float, config: DmpConfig = DmpConfig()):
        super().__init__()
        self.ndof, self.time_step, self.config = int(ndof), float(time_step), config
        self._step = eq.DiscreteDmpStep.make(h=self.time_step, tau=config.tau,
                                             alpha_z=config.alpha_z, beta_z=config.beta_z)
        # the phase of the next step whose features are not computed yet
        self._x_next, self._decay = eq.discrete_phase_constants(self.time_step, config.tau,
                                                                config.alpha_x)
        self._bases = (config.f1_basis(), config.f2_basis())
        self._features: list = []  # (f1 features, f2 features) of step k, grown on demand
        self.table_parameter = self.DeclareAbstractParameter(
            AbstractValue.Make(np.zeros((1, 2 * self.ndof))))
        self.gear_state_output = self.DeclareVectorOutputPort(
            "gear_state", 2 * self.ndof, self._calc,
            prerequisites_of_calc={self.time_ticket(), self.all_parameters_ticket()})

    def set_table(self, context, table) -> None:
        table = np.ascontiguousarray(table, dtype=float)
        if table.ndim != 2 or table.shape[1] != 2 * self.ndof or not len(table):
            raise ValueError(f"a gear table has rows of {2 * self.ndof} numbers, got shape "
                             f"{table.shape}")
        context.get_mutable_abstract_parameter(self.table_parameter).set_value(table)

    def _calc(self, context, output):
        table = context.get_abstract_parameter(self.table_parameter).get_value()
        k = min(int(context.get_time() / self.time_step + 0.5), len(table) - 1)
        output.SetFromVector(table[k])

    def _step_features(self, n_steps: int) -> list:
        """(f1, f2) basis features at the phase of steps 0 .. n_steps - 1."""
        (f1_c, f1_h), (f2_c, f2_h) = self._bases
        while len(self._features) < n_steps:
            x = self._x_next
            self._features.append((eq.f1_features(x, f1_c, f1_h), eq.f2_features(x, f2_c, f2_h)))
            self._x_next = x * self._decay
        return self._features

    def compute(self, *, n_steps: int, start, goal, f1_weights, f2_weights) -> np.ndarray:
        """Rows [y_k, dy/dt_k], k = 0 .. n_steps, of the discrete DMP (eq. 5, ``DmpSystem`` /
        ``CanonicalSystem`` / one-node ``Mixer`` at this step) from ``start`` at rest to
        ``goal`` with f1 (ndof, N) and the (mixed) f2 (ndof, M)."""
        start = np.asarray(start, dtype=float).ravel()
        goal = np.asarray(goal, dtype=float).ravel()
        n = start.size
        w1 = np.asarray(f1_weights, dtype=float).reshape(n, -1)
        # the Mixer's sum_k b_k W_k with its single node, b = [1]
        w2 = np.tensordot(np.ones(1), np.asarray(f2_weights, dtype=float).reshape(1, n, -1),
                          axes=1)
        scaled = w1 * (goal - start)[:, None]
        drive = self.config.alpha_z * self.config.beta_z * goal
        y, z = start.copy(), np.zeros(n)
        out = np.empty((n_steps + 1, 2 * n))
        out[0, :n], out[0, n:] = y, z / self.config.tau
        for k, (g1, g2) in enumerate(self._step_features(n_steps)[:n_steps], start=1):
            forcing = scaled @ g1
            forcing = forcing + w2 @ g2
            y, z = self._step(y, z, drive + forcing)
            out[k, :n], out[k, n:] = y, z / self.config.tau
        return out


class StepTorque(LeafSystem):
    """A known external torque on the drive side: output ``tau`` = ``torque`` for t >= ``at_s``,
    zero before (for the plant's ``applied_generalized_force`` input; plant velocity order)."""

    def __init__(self, torque, at_s: float):
        super().__init__()
        self.torque = np.asarray(torque, dtype=float).ravel()
        self.at_s = float(at_s)
        self.DeclareVectorOutputPort(
            "tau", self.torque.size, lambda c, o: o.SetFromVector(
                self.torque if c.get_time() >= self.at_s - 1e-9 else 0 * self.torque),
            prerequisites_of_calc={self.time_ticket()})


def _load_prior(arm, prior_kg, prior_variance_kg2, n_arms: int):
    """(mean, variance) of a load prior per arm, (n_arms,) each: by default the middle of the
    trained loads, with the half-range as its standard deviation."""
    loads = arm.grid.loads_kg
    prior = 0.5 * (loads[0] + loads[-1]) if prior_kg is None else prior_kg
    var = (0.5 * (loads[-1] - loads[0])) ** 2 if prior_variance_kg2 is None else prior_variance_kg2
    return tuple(np.broadcast_to(np.asarray(v, dtype=float), (n_arms,)).copy()
                 for v in (prior, var))


class _ControllerBank:
    """A bare plant of ``n_arms`` copies of ``arm`` (the controller's model, never the simulated
    plant) with two contexts, ``ctx1`` and ``ctx0``: every load at 1 kg and at 0 kg (the
    regressors are their difference), and :meth:`terms`, the model terms in arm-major order.

    ``order`` is the plant index of each arm-major dof (None when that is the plant's own
    order). C - tau_g is Drake's ``CalcBiasTerm`` minus ``CalcGravityGeneralizedForces``, or --
    one Drake call less, the same numbers up to rounding -- ``CalcInverseDynamics`` at zero
    acceleration with gravity as applied forces, when every body with mass in that context
    has its centre of mass at its origin (point masses, e.g. the load): gravity is then m g at
    each body's origin whatever the posture, so those forces are built once, from the masses
    the contexts have at construction (change no mass in them afterwards)
    (``tests/test_online.py`` checks both ways agree to 1e-13)."""

    def __init__(self, arm, n_arms: int):
        from pydrake.multibody.plant import MultibodyPlant
        from .arm import parse_copies_into
        plant = MultibodyPlant(0.0)
        instances = parse_copies_into(plant, arm.model_file,
                                      [f"arm{i}" if n_arms > 1 else "" for i in range(n_arms)])
        plant.mutable_gravity_field().set_gravity_vector(list(arm.gravity_vector))
        plant.Finalize()
        order = np.array([[plant.GetJointByName(nm, inst).position_start()
                           for nm in arm.joint_names] for inst in instances]).ravel()
        self.ctx1, self.ctx0 = plant.CreateDefaultContext(), plant.CreateDefaultContext()
        for inst in instances:
            plant.GetBodyByName(arm.load_body, inst).SetMass(self.ctx1, 1.0)
            plant.GetBodyByName(arm.load_body, inst).SetMass(self.ctx0, 0.0)
        self.plant = plant
        self.order = None if np.array_equal(order, np.arange(order.size)) else order
        n, N = arm.n_joints, order.size
        self.blocks = (np.arange(N).reshape(-1, n, 1), np.arange(N).reshape(-1, 1, n))
        self._zero = np.zeros(plant.num_velocities())
        self._gravity = [(c, self._constant_gravity(c)) for c in (self.ctx1, self.ctx0)]
        # by identity: ctx1 and ctx0 live as long as the bank; any other context (a clone)
        # finds nothing and takes the general way
        self._forces = {id(c): f for c, f in self._gravity}
        self._n = n

    def _constant_gravity(self, ctx):
        """Gravity on every body as ``MultibodyForces``, or None if a body with mass has its
        centre of mass away from its origin (its gravity torque about the origin would turn
        with the body)."""
        from pydrake.multibody.math import SpatialForce
        from pydrake.multibody.tree import BodyIndex, MultibodyForces
        plant = self.plant
        forces = MultibodyForces(plant)
        g = np.asarray(plant.gravity_field().gravity_vector(), dtype=float)
        for i in range(1, plant.num_bodies()):
            body = plant.get_body(BodyIndex(i))
            m = body.get_mass(ctx)
            if m == 0.0:
                continue
            if np.any(body.CalcCenterOfMassInBodyFrame(ctx) != 0.0):
                return None
            body.AddInForce(ctx, np.zeros(3), SpatialForce(np.zeros(3), m * g),
                            plant.world_frame(), forces)
        return forces

    def terms(self, ctx, theta, theta_dot, *, general: bool = False):
        """(M blocks (B, n, n), C - tau_g (N)) in arm-major order at (theta, theta_dot), in
        ``ctx`` (``ctx1`` or ``ctx0``); ``general``: by bias term and gravity even where
        constant gravity forces would do."""
        plant, order = self.plant, self.order
        if order is None:
            plant.SetPositionsAndVelocities(ctx, np.concatenate([theta, theta_dot]))
        else:
            q, v = np.empty(theta.size), np.empty(theta.size)
            q[order], v[order] = theta, theta_dot
            plant.SetPositionsAndVelocities(ctx, np.concatenate([q, v]))
        M = plant.CalcMassMatrix(ctx)
        # another context (a clone, say) takes the general way
        forces = None if general else self._forces.get(id(ctx))
        if forces is None:
            r = plant.CalcBiasTerm(ctx) - plant.CalcGravityGeneralizedForces(ctx)
        else:
            r = plant.CalcInverseDynamics(ctx, self._zero, forces)
        if order is not None:
            return M[np.ix_(order, order)][self.blocks], r[order]
        # the diagonal blocks of the fresh M as a view (one arm's block every n (1 + N)
        # entries), a fraction of fancy indexing's cost; np.ndarray refuses (loudly) a buffer
        # that is not contiguous (Drake returns a fresh F-ordered matrix)
        n, (s0, s1) = self._n, M.strides
        return np.ndarray((M.shape[0] // n, n, n), float, M, 0, (n * (s0 + s1), s0, s1)), r
