"""The load estimator as it was at commit fc897e1 (a Python SpringImpulse latching every step,
the estimator reading the latch half a step later), frozen as the oracle of
``test_estimator_equals_its_previous_implementation``: the estimator's update was rewritten
(stacked rows, one einsum over increments and end sums, spring sums from Drake integrators),
and this checks every branch of it -- continuous gear, the general load-free part, permuted
drive states, three joints -- against the code it replaced. Lines 804-1195 and 1747-1832 of
that commit's dmp_drake/systems.py; only this docstring and two import lines differ."""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (BasicVector, Diagram, DiagramBuilder, LeafSystem,
                                       ValueProducer)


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


def _check_drive_index(drive_index, N: int) -> None:
    if drive_index is not None and sorted(np.asarray(drive_index).tolist()) != list(range(N)):
        raise ValueError(f"drive_index must be a permutation of 0..{N - 1}")


class SpringImpulse(LeafSystem):
    """The spring impulse a discrete plant holds between load-estimator samples, latched.

    Inputs ``gear_state`` [q, dq/dt] and ``drive_state`` [theta, dtheta/dt], arm-major, N =
    n_arms n joints (``drive_index`` maps them from a plant's state order). Every
    ``hold_step_s`` (the plant's step h) it adds h (k (q - theta) + c dq/dt), what the plant
    holds over that step (k, c: the model's springs and dampers); every ``period_s`` (r whole
    steps) it latches the sum over the period just ended with the sample of that instant.
    Output ``latch`` = [number of latches, their time, impulse, q - theta, theta, dtheta/dt,
    dq/dt] (2 + 5 N). Nothing after ``until_s``.

    A system of its own because it changes its state at every step: kept apart from the
    estimate, the estimate's consumers (mixing coefficients, f2) are not recomputed at every
    step, only when the estimate changes.
    """

    def __init__(self, arm, *, n_arms: int = 1, period_s: float, hold_step_s: float,
                 drive_index=None, until_s: float | None = None):
        super().__init__()
        B, n = int(n_arms), arm.n_joints
        self.N = N = B * n
        self.hold_step_s = float(hold_step_s)
        self._r = _steps_per_period(float(period_s), self.hold_step_s)
        self.until_s = np.inf if until_s is None else float(until_s)
        self.drive_index = None if drive_index is None else np.asarray(drive_index, dtype=int)
        _check_drive_index(self.drive_index, N)
        self._k = np.tile(arm.stiffness, B)
        self._c = np.tile(arm.damping, B)
        self.gear_input = self.DeclareVectorInputPort("gear_state", 2 * N)
        self.drive_input = self.DeclareVectorInputPort("drive_state", 2 * N)
        # state: [count of steps, the running impulse (N), the latch (2 + 5 N)]
        self.DeclareDiscreteState(1 + N + 2 + 5 * N)
        self.DeclarePeriodicDiscreteUpdateEvent(self.hold_step_s, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._reset)
        self.latch_output = self.DeclareVectorOutputPort(
            "latch", 2 + 5 * N, self._calc_latch, prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, discrete_state):
        # ``discrete_state`` holds a copy of the current state on entry (Drake's contract)
        t = context.get_time()
        if t > self.until_s + 1e-9:
            return
        N = self.N
        state = discrete_state.get_mutable_vector(0).get_mutable_value()
        count = int(round(state[0]))
        gear = self.gear_input.Eval(context)
        theta, theta_dot = _arm_major(self.drive_input.Eval(context), self.drive_index, N)
        state[0] = count + 1
        running = state[1:1 + N]
        if count % self._r:  # between samples
            running += self.hold_step_s * (self._k * (gear[:N] - theta) + self._c * gear[N:])
            return
        delta = gear[:N] - theta
        latch = state[1 + N:]
        latch[0], latch[1] = count // self._r + 1, t
        latch[2:] = np.concatenate([running, delta, theta, theta_dot, gear[N:]])
        running[:] = self.hold_step_s * (self._k * delta + self._c * gear[N:])

    def _reset(self, context, discrete_state):
        discrete_state.get_mutable_vector(0).SetFromVector(
            np.zeros(context.get_discrete_state(0).size()))

    def _calc_latch(self, context, output):
        output.SetFromVector(context.get_discrete_state(0).get_value()[1 + self.N:])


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

    Discrete, period ``period_s``: the first sample (t = 0) is stored, every later one
    adds the period that ends at it, up to ``until_s`` (None: always).

    **Structure.** A Diagram of two LeafSystems, wired inside, with the ports above:
    ``hold_step_s`` given (a discrete plant of that step), a :class:`SpringImpulse` sums the
    held spring impulse at every step and latches it with the sample at every period, and the
    estimator proper reads the latch half a step later, so the estimate -- and the mixing and
    DMP that follow it -- change once per period, not at every step. At the plant's ticks the
    numbers are those of a single system updating at the period's instant (the latched sample
    is that instant's, and a consumer at the next tick sees the same estimate); only a reader
    between ticks (t_k < t <= t_k + h / 2) would see the previous estimate. For a continuous
    gear (``hold_step_s=None``) the estimator samples its inputs at the period itself.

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
        impulse = None
        if hold_step_s is None:
            inputs = core
        else:
            impulse = inputs = builder.AddNamedSystem("spring_impulse", SpringImpulse(
                arm, n_arms=n_arms, period_s=period_s, hold_step_s=hold_step_s,
                drive_index=drive_index, until_s=until_s))
            builder.Connect(impulse.latch_output, core.latch_input)
        builder.ExportInput(inputs.gear_input, "gear_state")
        builder.ExportInput(inputs.drive_input, "drive_state")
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


class _LoadEstimatorCore(LeafSystem):
    """The estimator proper of :class:`LoadEstimator` (its docstring has the method; it checks
    the arguments before building this)."""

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
            "prior mean, prior information and sigma^2",
            ValueProducer(allocate=lambda: AbstractValue.Make(()), calc=self._calc_prior_terms),
            prerequisites_of_calc={self.all_parameters_ticket()})
        if self.hold_step_s is None:  # a continuous gear: sample the inputs at the period
            self.gear_input = self.DeclareVectorInputPort("gear_state", 2 * N)
            self.drive_input = self.DeclareVectorInputPort("drive_state", 2 * N)
            offset = 0.0
        else:  # a discrete plant: the SpringImpulse's latch, half a step after each sample
            self.latch_input = self.DeclareVectorInputPort("latch", 2 + 5 * N)
            offset = 0.5 * self.hold_step_s
        # state: [count of samples, A (B), b (B), and at the last sample: delta, theta, theta
        #         dot, gear velocity, p0, p1, r0, r1 (N each), M0, M1 blocks (B n n), and the
        #         posterior: estimate, variance (B)]
        self._n_state = 1 + 2 * B + 8 * N + 2 * B * n * n + 2 * B
        ends = np.cumsum([0, 1, B, B, N, N, N, N, N, N, N, N, B * n * n, B * n * n])
        self._layout = list(zip(ends[:-1].tolist(), ends[1:].tolist()))
        self.DeclareDiscreteState(self._n_state)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period_s, offset, self._update)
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

    def _sample(self, context):
        """delta = q - theta, theta, dtheta/dt, dq/dt at the current inputs."""
        N = self.arm.n_joints * self.n_arms
        gear = self.gear_input.Eval(context)
        theta, theta_dot = _arm_major(self.drive_input.Eval(context), self.drive_index, N)
        delta = gear[:N] - theta
        return delta, theta, theta_dot, gear[N:]

    def _model_terms(self, theta, theta_dot):
        M1, r1 = self._terms(self._ctx1, theta, theta_dot)
        if self._constant_part0 is None:
            M0, r0 = self._terms(self._ctx0, theta, theta_dot)
        else:
            M0, r0 = self._constant_part0
        M1 -= M0  # per kg (the terms are fresh arrays)
        r1 -= r0
        v = theta_dot.reshape(self.n_arms, -1, 1)
        return (M0 @ v).ravel(), (M1 @ v).ravel(), r0, r1, M0, M1

    def _split(self, x):
        """Views of the state's parts (without the posterior, the last 2 B)."""
        parts = [x[a:b] for a, b in self._layout]
        B, n = self.n_arms, self.arm.n_joints
        parts[-2] = parts[-2].reshape(B, n, n)
        parts[-1] = parts[-1].reshape(B, n, n)
        return parts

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
        # update that changes nothing returns at once
        x = context.get_discrete_state(0).get_value()
        count = int(round(x[0]))
        N = self.arm.n_joints * self.n_arms
        if self.hold_step_s is None:
            t = context.get_time()
            if t > self.until_s + 1e-9:
                return  # frozen: no sample after until_s can add data, and the estimate is final
            delta, theta, theta_dot, gear_v = self._sample(context)
        else:
            latch = self.latch_input.Eval(context)
            if int(round(latch[0])) == count:
                return  # no new sample (after until_s the SpringImpulse latches no more)
            if int(round(latch[0])) != count + 1:  # a bug, not a diverging rollout
                raise AssertionError(f"the load estimator missed a sample: latch "
                                     f"{int(round(latch[0]))} after {count}")
            t = latch[1]
            impulse, delta, theta, theta_dot, gear_v = latch[2:].reshape(5, N)
        _, A, b, *old = self._split(x)
        new_terms = self._model_terms(theta, theta_dot)
        A, b = A.copy(), b.copy()
        if count > 0 and self.ignore_before_s + 1e-9 < t:
            d0, th0, v0, gear_v0, p00, p10, r00, r10, M00, M10 = old
            p01, p11, r01, r11, M01, M11 = new_terms
            B = self.n_arms
            v_mean = (0.5 * (v0 + theta_dot)).reshape(B, -1, 1)
            dM1v = ((M11 - M10) @ v_mean).ravel()
            if self.hold_step_s is None:
                # a continuous gear: int k (q - theta) dt by the trapezoid with its end-slope
                # correction (O(period^4)); the damping c int d(q - theta)/dt dt = c [delta]
                hp = self.period_s
                spring = self._k * (0.5 * hp * (d0 + delta) + hp * hp / 12 * (
                    (gear_v0 - v0) - (gear_v - theta_dot))) + self._c * (delta - d0)
            else:
                # the discrete plant holds the gear's k q + c dq/dt and the spring's -k theta
                # over each step (summed exactly by the SpringImpulse); its damping
                # -c dtheta/dt is implicit, so its impulse is exactly -c [theta]
                spring = impulse - self._c * (theta - th0)
            if self._constant_part0 is None:
                dM0v = ((M01 - M00) @ v_mean).ravel()
                y = spring - (p01 - p00) + dM0v - self._integral(r00, r01)
            else:  # dM0 = 0: only the constant int(c0 - g0) dt is left of the load-free part
                y = spring - (p01 - p00) - self._integral0
            phi = (p11 - p10) - dM1v + self._integral(r10, r11)
            A += (phi * phi).reshape(B, -1).sum(axis=1)
            b += (phi * y).reshape(B, -1).sum(axis=1)
        p0, p1, r0, r1, M0, M1 = new_terms
        discrete_state.get_mutable_vector(0).SetFromVector(np.concatenate(
            [[count + 1], A, b, delta, theta, theta_dot, gear_v, p0, p1, r0, r1,
             M0.ravel(), M1.ravel(), *self._posterior(context, A, b)]))

    def _posterior(self, context, A, b):
        """(estimate, variance) from the sums A = sum |phi|^2, b = sum phi . y and the prior."""
        prior, info0, s2 = self._prior_terms.Eval(context)
        info = info0 + A / s2
        return (prior * info0 + b / s2) / info, 1.0 / info

    def _calc_prior_terms(self, context, value) -> None:
        p = context.get_numeric_parameter
        value.set_value((p(self.prior_parameter).get_value().copy(),
                         1.0 / p(self.prior_variance_parameter).get_value(),
                         p(self.sigma_parameter).get_value()[0] ** 2))

    def _calc_load(self, context, output):
        output.SetFromVector(context.get_discrete_state(0).get_value()[-2 * self.n_arms:
                                                                       -self.n_arms])

    def _calc_variance(self, context, output):
        output.SetFromVector(context.get_discrete_state(0).get_value()[-self.n_arms:])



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
        from dmp_drake.arm import parse_copies_into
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
        forces = None if general else next((f for c, f in self._gravity if c is ctx), None)
        if forces is None:
            r = plant.CalcBiasTerm(ctx) - plant.CalcGravityGeneralizedForces(ctx)
        else:
            r = plant.CalcInverseDynamics(ctx, self._zero, forces)
        if order is not None:
            M, r = M[np.ix_(order, order)], r[order]
        return M[self.blocks], r
