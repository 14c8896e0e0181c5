"""Online identification of the load and every joint's spring and damper (self-calibration)."""

from __future__ import annotations

import numpy as np

from .momentum import WindowedMomentum, steps_per_period


class PlantIdentifier(WindowedMomentum):
    r"""Online identification of the point load m and every joint's spring k and damper c.

    Inputs ``gear_state`` [q, dq/dt] (the DMP's ``desired_state``, exactly known) and
    ``drive_state`` [theta, dtheta/dt] (the plant's or an encoder's), arm-major, n joints per
    arm. Outputs ``load_kg`` (n_arms), ``variance_kg2`` (n_arms, the posterior variance of m),
    ``stiffness`` (n_arms n, N m / rad) and ``damping`` (n_arms n, N m s / rad).

    **Regression.** The windowed-momentum identity of :mod:`dmp_drake.online.momentum`
    (one period [t_k, t_k+1], no theta''), with k and c unknown too:

        k_j a_j + c_j b_j - m phi_j = d_j            (joint j of an arm, one row per joint)

    a_j = int (q - theta)_j dt, b_j = the damper's impulse per unit c (= [q - theta]_j for a
    continuous gear; sum_i h dq_i/dt - [theta] for the discrete plant, which holds the gear's
    c dq/dt over each step h and treats the drive side's -c dtheta/dt implicitly), phi_j the
    load's regressor per kg (Drake: [p1] - int(dM1 theta' - c1 + g1)) and d_j the load-free part
    [p0] - int(dM0 theta' - c0 + g0) (the rotor inertias for massless segments). Linear in
    x = (m, k_1..k_n, c_1..c_n): Gaussian posterior from the prior N(x0, P0) and row errors
    N(0, sigma^2) -- information Lambda = P0^-1 + sum H^T H / sigma^2, x_hat = Lambda^-1
    (P0^-1 x0 + sum H^T d / sigma^2), computed in coordinates scaled by x0 (all O(1)).
    The model terms (r = C - tau_g and dM/dt theta') come from the quadratics through the
    period's ends and the sample before it (on the discrete plant summed over its steps as it
    sums them; the first period: the trapezoid), an error O(period^3), not the trapezoid's
    O(period^2): k is read off these terms (:mod:`~dmp_drake.online.momentum`).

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

    #: discrete state groups
    COUNT, SUMS, HELD, SAMPLE, POSTERIOR, PREVIOUS = range(6)

    def __init__(self, arm, *, n_arms: int = 1, period_s: float, prior_kg=None,
                 prior_variance_kg2=None, k_rel_std: float = 0.2, c_rel_std: float = 0.3,
                 sigma: float = 1e-3, hold_step_s: float | None = None,
                 ignore_before_s: float = 0.0, identify_until_s: float | None = None):
        super().__init__(arm, n_arms=n_arms, period_s=period_s, hold_step_s=hold_step_s,
                         prior_kg=prior_kg, prior_variance_kg2=prior_variance_kg2, sigma=sigma)
        n, B = arm.n_joints, self.n_arms
        N = n * B
        self.n_params = P = 1 + 2 * n
        self._k0 = np.asarray(arm.stiffness, dtype=float)
        self._c0 = np.asarray(arm.damping, dtype=float)
        self.k_rel_std, self.c_rel_std = float(k_rel_std), float(c_rel_std)
        # the groups: the count of steps; the sums info = sum H^T H (B P P) and vec = sum H^T d
        # (B P); what the plant held since the last sample, h sum (q - theta) and h sum dq/dt;
        # the last sample (delta, theta, theta', q', p0, p1, r0, r1: N each; M0, M1: B n n
        # each); the posterior (x_hat: B P, the variance of m: B)
        # ... and the sample before the last (1: there is one; theta', r0, r1; M0, M1)
        for size in (1, B * P * P + B * P, 2 * N, 8 * N + 2 * B * n * n, B * P + B,
                     1 + 3 * N + 2 * B * n * n):
            self.DeclareDiscreteState(size)
        self._steps = 1 if self.hold_step_s is None else steps_per_period(self.period_s,
                                                                           self.hold_step_s)
        self.ignore_before_s = float(ignore_before_s)
        self.identify_until_s = np.inf if identify_until_s is None else float(identify_until_s)
        self.DeclarePeriodicDiscreteUpdateEvent(self.hold_step_s or self.period_s, 0.0,
                                                self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._reset)
        deps = {self.xd_ticket(), self.all_parameters_ticket()}
        self.load_output = self.DeclareVectorOutputPort(
            "load_kg", B, lambda c, o: o.SetFromVector(self._x(c)[:, 0]),
            prerequisites_of_calc=deps)
        self.variance_output = self.DeclareVectorOutputPort(
            "variance_kg2", B, lambda c, o: o.SetFromVector(
                c.get_discrete_state(self.POSTERIOR).get_value()[B * P:]),
            prerequisites_of_calc=deps)
        self.stiffness_output = self.DeclareVectorOutputPort(
            "stiffness", N, lambda c, o: o.SetFromVector(self._x(c)[:, 1:1 + n].ravel()),
            prerequisites_of_calc=deps)
        self.damping_output = self.DeclareVectorOutputPort(
            "damping", N, lambda c, o: o.SetFromVector(self._x(c)[:, 1 + n:].ravel()),
            prerequisites_of_calc=deps)

    def _x(self, context) -> np.ndarray:
        B, P = self.n_arms, self.n_params
        return context.get_discrete_state(self.POSTERIOR).get_value()[:B * P].reshape(B, P)

    def _sample_terms(self, theta, theta_dot):
        """(p0, p1, r0, r1, M0, M1) at this sample, from the controller's model."""
        M0, M1, r0, r1 = self.model.load_parts(theta, theta_dot)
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

    def _posterior(self, context, info, vec) -> np.ndarray:
        """[x_hat (B P), var m (B)] from the sums info = sum H^T H, vec = sum H^T d."""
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
        return np.concatenate([xs.ravel(), var])

    def _reset(self, context, discrete_state):
        B, P = self.n_arms, self.n_params
        for group in (self.COUNT, self.SUMS, self.HELD, self.SAMPLE, self.PREVIOUS):
            discrete_state.get_mutable_vector(group).SetZero()
        discrete_state.get_mutable_vector(self.POSTERIOR).SetFromVector(
            self._posterior(context, np.zeros(B * P * P), np.zeros(B * P)))

    def _update(self, context, discrete_state):
        # ``discrete_state`` holds a copy of the current state on entry (Drake's contract)
        t = context.get_time()
        if t > self.identify_until_s + 1e-9:
            return  # frozen: no later window is used, and the estimate is final
        count = int(round(context.get_discrete_state(self.COUNT).GetAtIndex(0)))
        N = self.arm.n_joints * self.n_arms
        gear, drive = self.gear_input.Eval(context), self.drive_input.Eval(context)
        q, qd, theta, theta_dot = gear[:N], gear[N:], drive[:N], drive[N:]
        discrete_state.get_mutable_vector(self.COUNT).SetAtIndex(0, count + 1)
        h = self.hold_step_s
        if h is not None and count % self._steps:  # between samples: what the plant holds
            held = discrete_state.get_mutable_vector(self.HELD).get_mutable_value()
            held[:N] += h * (q - theta)
            held[N:] += h * qd
            return
        new_terms = self._sample_terms(theta, theta_dot)
        info_vec = context.get_discrete_state(self.SUMS).get_value().copy()
        if count > 0 and self.ignore_before_s + 1e-9 < t <= self.identify_until_s + 1e-9:
            info_vec += self._window(context, q, qd, theta, theta_dot, new_terms)
        BPP = self.n_arms * self.n_params ** 2
        discrete_state.get_mutable_vector(self.SUMS).SetFromVector(info_vec)
        held = np.zeros(2 * N) if h is None else np.concatenate([h * (q - theta), h * qd])
        discrete_state.get_mutable_vector(self.HELD).SetFromVector(held)
        if count > 0:  # the sample that ends here becomes the one before the next's start
            old = context.get_discrete_state(self.SAMPLE).get_value()
            discrete_state.get_mutable_vector(self.PREVIOUS).SetFromVector(np.concatenate(
                [[1.0], old[2 * N:3 * N], old[6 * N:8 * N], old[8 * N:]]))
        p0, p1, r0, r1, M0, M1 = new_terms
        discrete_state.get_mutable_vector(self.SAMPLE).SetFromVector(np.concatenate(
            [q - theta, theta, theta_dot, qd, p0, p1, r0, r1, M0.ravel(), M1.ravel()]))
        discrete_state.get_mutable_vector(self.POSTERIOR).SetFromVector(
            self._posterior(context, info_vec[:BPP], info_vec[BPP:]))

    def _window(self, context, q, qd, theta, theta_dot, new_terms) -> np.ndarray:
        """[sum H^T H, sum H^T d] of the period that ends now (rows of the regression)."""
        B, n, P = self.n_arms, self.arm.n_joints, self.n_params
        N = B * n
        old = context.get_discrete_state(self.SAMPLE).get_value()
        d0, th0, v0, qd0, p00, p10, r00, r10 = old[:8 * N].reshape(8, N)
        M00, M10 = old[8 * N:].reshape(2, B, n, n)
        held = context.get_discrete_state(self.HELD).get_value()
        p01, p11, r01, r11, M01, M11 = new_terms
        delta = q - theta
        prev = context.get_discrete_state(self.PREVIOUS).get_value()
        if prev[0] > 0:  # three samples: the quadratics through them (see integral3)
            vm, r0m, r1m = prev[1:1 + 3 * N].reshape(3, N)
            M0m, M1m = prev[1 + 3 * N:].reshape(2, B, n, n)
            dM0v = self.mass_work3((M0m, M00, M01), (vm, v0, theta_dot))
            dM1v = self.mass_work3((M1m, M10, M11), (vm, v0, theta_dot))
            r0_int = self.integral3(r0m, r00, r01)
            r1_int = self.integral3(r1m, r10, r11)
        else:
            v_mean = (0.5 * (v0 + theta_dot)).reshape(B, -1, 1)
            dM0v = ((M01 - M00) @ v_mean).ravel()
            dM1v = ((M11 - M10) @ v_mean).ravel()
            r0_int, r1_int = self.integral(r00, r01), self.integral(r10, r11)
        if self.hold_step_s is None:
            hp = self.period_s
            a = 0.5 * hp * (d0 + delta) + hp * hp / 12 * ((qd0 - v0) - (qd - theta_dot))
            b = delta - d0
        else:
            a, b = held[:N], held[N:] - (theta - th0)
        d = (p01 - p00) - dM0v + r0_int
        phi = (p11 - p10) - dM1v + r1_int
        H = np.zeros((B, n, P))
        H[:, :, 0] = -phi.reshape(B, n)
        idx = np.arange(n)
        H[:, idx, 1 + idx] = a.reshape(B, n)
        H[:, idx, 1 + n + idx] = b.reshape(B, n)
        return np.concatenate([np.einsum("bip,biq->bpq", H, H).ravel(),
                               np.einsum("bip,bi->bp", H, d.reshape(B, n)).ravel()])
