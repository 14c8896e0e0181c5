"""The load estimator: the unknown point load from the series springs, per arm of a bank.

Its equation is the windowed-momentum form of :mod:`dmp_drake.online.momentum`; its sums of
what a discrete plant holds at every step are Drake integrators (:class:`SpringImpulse`), so
nothing runs in Python per step.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (Diagram, DiagramBuilder, ValueProducer)
from pydrake.systems.primitives import DiscreteTimeIntegrator, Multiplexer
from .momentum import WindowedMomentum, steps_per_period, ticks_coincide


class SpringImpulse(Diagram):
    """Running sums of what a discrete plant holds at every step, for the load estimator.

    Inputs ``gear_state`` [q, dq/dt] and ``drive_state`` [theta, dtheta/dt] (arm-major,
    N = n_arms n joints). Output ``integrals`` (4 N) = h sum_j of the two inputs over the
    steps j before now (the plant's step h = ``hold_step_s``): [Q, dQ/dt, Theta, dTheta/dt].
    Over any stretch of steps the spring-damper impulse the plant held is then
    k ([Q] - [Theta]) + c [dQ/dt], from the increments of these sums: the estimator reads
    them at its samples, and nothing in
    Python runs per step -- two Drake ``DiscreteTimeIntegrator`` (explicit Euler at step h,
    what the plant holds) sum the two states, a ``Multiplexer`` joins them when read.

    The sums start at 0 in a new Context, and :meth:`reset` restarts them (the online rollout
    does, per rollout); only their increments are used, so a reused Context that is not
    reset only costs the rounding of larger sums.
    """

    def __init__(self, arm, *, n_arms: int = 1, hold_step_s: float):
        Diagram.__init__(self)
        B, n = int(n_arms), arm.n_joints
        self.N = N = B * n
        self.hold_step_s = float(hold_step_s)
        if not self.hold_step_s > 0:
            raise ValueError(f"hold_step_s must be > 0, got {hold_step_s}")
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

    def reset(self, context) -> None:
        """Restart the sums at 0 in this system's ``context`` (from the root:
        ``GetMyMutableContextFromRoot``)."""
        for integrator in self.integrators:
            integrator.set_integral_value(
                self.GetMutableSubsystemContext(integrator, context), np.zeros(2 * self.N))


class LoadEstimator(Diagram):
    r"""Estimate of the unknown point load m (kg) from the series springs, per arm of a bank.

    Inputs ``gear_state`` = [q, dq/dt] (the DMP's ``desired_state``) and ``drive_state`` =
    [theta, dtheta/dt] (the plant's exact state; encoder readings go to the
    ``SampledEstimator``), both arm-major with n joints per arm. Outputs ``load_kg`` (n_arms)
    and ``variance_kg2`` (n_arms).

    **Equation.** The windowed-momentum identity y_k = m phi_k of each period
    (:mod:`dmp_drake.online.momentum`), n equations per period, all terms from Drake on the
    estimator's own model of the arm at 1 kg and 0 kg.

    **Estimator.** m is constant, so the estimator is recursive least squares without
    forgetting -- equivalently the Gaussian posterior of m from the prior N(m_prior, P0) and
    equation errors N(0, sigma^2) per component: A = sum |phi_k|^2, b = sum phi_k . y_k,
    m_hat = (m_prior / P0 + b / sigma^2) / (1 / P0 + A / sigma^2),
    var = 1 / (1 / P0 + A / sigma^2). Hanging at rest, G1 = 0: the estimate leaves the prior
    only once the arm lifts the load. Discrete, period ``period_s``: the first sample is
    stored, every later one adds the period that ends at it, up to ``until_s`` (None: always).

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
    instants. For a continuous gear (``hold_step_s=None``) the estimator samples its inputs at
    the period and integrates the spring torque by the trapezoid. The estimator keeps a
    scratch buffer per system: one thread per system at a time (as Drake's Simulator runs it).

    **An external force is indistinguishable from load** in this equation: a push during the
    hold would be learnt as a heavier load, the mixing would raise f2 and the joint would look
    1.2-2.4x stiffer than its spring (planar2). The controller therefore stops it at the
    movement's end T by default (``LoadEstimation.freeze_at_end``); a push before T is still
    taken for load.
    """

    def __init__(self, arm, *, n_arms: int = 1, period_s: float, prior_kg=None,
                 prior_variance_kg2=None, sigma: float = 1e-3,
                 hold_step_s: float | None = None, ignore_before_s: float = 0.0,
                 until_s: float | None = None):
        Diagram.__init__(self)
        if hold_step_s is not None:
            steps_per_period(float(period_s), float(hold_step_s))  # before any Drake work
        builder = DiagramBuilder()
        core = builder.AddNamedSystem("estimator", _LoadEstimatorCore(
            arm, n_arms=n_arms, period_s=period_s, prior_kg=prior_kg,
            prior_variance_kg2=prior_variance_kg2, sigma=sigma, hold_step_s=hold_step_s,
            ignore_before_s=ignore_before_s, until_s=until_s))
        gear = builder.ExportInput(core.gear_input, "gear_state")
        drive = builder.ExportInput(core.drive_input, "drive_state")
        impulse = None
        if hold_step_s is not None:
            impulse = builder.AddNamedSystem("spring_impulse", SpringImpulse(
                arm, n_arms=n_arms, hold_step_s=hold_step_s))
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
        """Restart the SpringImpulse's running sums in this system's ``context``, for a new
        rollout in a reused Context (the estimator's own state restarts at
        ``Simulator.Initialize``; the sums, Drake primitives, only in a new Context)."""
        if self.spring_impulse is not None:
            self.spring_impulse.reset(
                self.GetMutableSubsystemContext(self.spring_impulse, context))


class _LoadEstimatorCore(WindowedMomentum):
    """The estimator proper of :class:`LoadEstimator` (its docstring has the method)."""

    # what a sample keeps, N numbers each (the SpringImpulse's sums stay 0 for a continuous
    # gear); the period's equations are linear in their increments [.] and end sums, plus the
    # two [M] v_mean terms
    _ROWS = ("Q", "dQ", "Theta", "theta", "theta_dot", "p0", "p1", "r0", "r1", "delta",
             "gear_v")
    _ROW = {name: i for i, name in enumerate(_ROWS)}

    def __init__(self, arm, *, n_arms: int = 1, period_s: float, prior_kg=None,
                 prior_variance_kg2=None, sigma: float = 1e-3,
                 hold_step_s: float | None = None, ignore_before_s: float = 0.0,
                 until_s: float | None = None):
        super().__init__(arm, n_arms=n_arms, period_s=period_s, hold_step_s=hold_step_s,
                         prior_kg=prior_kg, prior_variance_kg2=prior_variance_kg2, sigma=sigma)
        self.until_s = np.inf if until_s is None else float(until_s)
        n, B = arm.n_joints, self.n_arms
        N = n * B
        constant = self.model.constant_part0
        if constant is not None:
            self._integral0 = self.integral(constant[1], constant[1])
        self._prior_terms = self.DeclareCacheEntry(
            "prior mean x information, prior information and 1 / sigma^2",
            ValueProducer(allocate=lambda: AbstractValue.Make(()), calc=self._calc_prior_terms),
            prerequisites_of_calc={self.all_parameters_ticket()})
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
        # the bit (40 ms over 10 or 20 ms steps), reading the state and sums there as the
        # plant's update does; else half a step after them, strictly between the plant's ticks
        self._lag = 0.0 if self.hold_step_s is None or ticks_coincide(
            self.period_s, self.hold_step_s, self.until_s) else 0.5 * self.hold_step_s
        self.DeclarePeriodicDiscreteUpdateEvent(self.period_s, self._lag, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._reset)
        self.ignore_before_s = float(ignore_before_s)
        deps = {self.xd_ticket(), self.all_parameters_ticket()}
        self.load_output = self.DeclareVectorOutputPort(
            "load_kg", B, self._calc_load, prerequisites_of_calc=deps)
        self.variance_output = self.DeclareVectorOutputPort(
            "variance_kg2", B, self._calc_variance, prerequisites_of_calc=deps)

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
            W = np.zeros((2, 2, len(self._ROWS), self._k.size))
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
            # ``integral``: (P / 2) sum(r) - (h / 2) [r]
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

    def _sample(self, context, rows, M0, M1) -> None:
        """This sample into the state's views: inputs, sums, Drake's model terms."""
        R, N = self._ROW, self.arm.n_joints * self.n_arms
        gear = self.gear_input.Eval(context)
        drive = self.drive_input.Eval(context)
        theta, theta_dot = drive[:N], drive[N:]
        if self.hold_step_s is not None:  # the SpringImpulse's sums
            rows[R["Q"]:R["Theta"] + 1] = self.integrals_input.Eval(context)[:3 * N].reshape(3, N)
        rows[R["theta"]], rows[R["theta_dot"]], rows[R["gear_v"]] = theta, theta_dot, gear[N:]
        np.subtract(gear[:N], theta, out=rows[R["delta"]])
        M0[:], M1[:], rows[R["r0"]], rows[R["r1"]] = self.model.load_parts(theta, theta_dot)
        # p = M dtheta/dt per arm: np.vecdot over the block rows (a fraction of a stacked
        # matmul's cost for n x n blocks)
        v = theta_dot.reshape(self.n_arms, 1, -1)
        np.vecdot(M0, v, out=rows[R["p0"]].reshape(self.n_arms, -1))
        np.vecdot(M1, v, out=rows[R["p1"]].reshape(self.n_arms, -1))

    def _update(self, context, discrete_state):
        # ``discrete_state`` holds a copy of the current state on entry (Drake's contract): an
        # update that changes nothing returns at once; the new state is written into it, the
        # last sample's part by views
        t = context.get_time() + self._lag  # the instant the inputs show
        if t > self.until_s + 1e-9:
            return  # frozen: no sample after until_s can add data, and the estimate is final
        x = context.get_discrete_state(0).get_value()
        count = int(round(x[0]))
        B = self.n_arms
        new = discrete_state.get_mutable_vector(0).get_mutable_value()
        rows, M0, M1 = self._views(new)
        self._sample(context, rows, M0, M1)
        A, b = new[1:1 + B], new[1 + B:1 + 2 * B]  # views: updated in place
        if count > 0 and self.ignore_before_s + 1e-9 < t:
            y, phi = self._equations(x, rows, M0, M1)
            A += np.vecdot(phi, phi)  # the sums over each arm's joints
            b += np.vecdot(phi, y)
        new[0] = count + 1
        new[-2 * B:-B], new[-B:] = self._posterior(context, A, b)

    def _equations(self, x, rows, M0, M1):
        """(y, phi), (B, n) each: the period that ends at this sample."""
        R, B = self._ROW, self.n_arms
        general = self.model.constant_part0 is None
        old, M0_old, M1_old = self._views(x)
        inc_sum = self._inc_sum  # [.] and end sums of every row (scratch)
        np.subtract(rows, old, out=inc_sum[0])
        np.add(rows, old, out=inc_sum[1])
        y, phi = np.einsum("okrj,krj->oj", self._linear_weights(general), inc_sum)
        # int dM/dt dtheta/dt dt as [M] times the mean velocity
        v_mean = (0.5 * inc_sum[1, R["theta_dot"]]).reshape(B, 1, -1)
        phi -= np.vecdot(M1 - M1_old, v_mean).ravel()
        if general:
            y += np.vecdot(M0 - M0_old, v_mean).ravel()
        else:  # dM0 = 0: only the constant int(c0 - g0) dt is left of the load-free part
            y -= self._integral0
        return y.reshape(B, -1), phi.reshape(B, -1)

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
