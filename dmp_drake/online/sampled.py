r"""Estimation from encoder readings: the windowed-momentum identity on sampled angles, filtered
by an integrator and weighted by the encoders' noise model (docs/sensors.md).

With :class:`~dmp_drake.online.encoder.Encoders` between the plant and the controller the
estimators see angle readings r = x + e every period P (e: quantisation and noise, variance
s^2 per reading) and no velocity they could trust. :class:`SampledEstimator` -- the load
estimator (m) or the plant identifier (m, k, c) -- then works on these readings alone:

* **Velocities** at a sample from the five readings around it: the derivative of their
  interpolating quartic at t_i - h/2 (the discrete plant's velocity is the backward
  difference over its step h, i.e. the velocity half a step back), exact for quartics, so
  its lag is accounted for by construction; the estimate of the period ending at t_i is made
  two samples later.
* **Integrals** from the samples: int x dt over a period by the trapezoid with its end-slope
  correction, and the discrete plant's left sums over its steps by Euler-Maclaurin,
  P/2 (x0 + x1) + (P^2 - h^2)/12 (x0' - x1') - h/2 (x1 - x0). The gear side is what the
  discrete plant held over each step (the command's running sums) plus this formula on the
  gear encoder's error against the command: the gear encoder's reading where the formula
  reads angles, the step hold known from the command.
* **Filter.** The periods' equations k a + c b - m phi = d are summed from the first one on
  (both sides through the same filter, an integrator): the rows are the equation over
  [t_S, t_K]. A reading's error then enters one row's ends only once instead of two
  neighbouring periods' with opposite signs (its difference), while the row's signal grows
  with its length: the regressors' noise-to-signal ratio -- the source of the least-squares
  bias towards zero -- falls by the window's length over the period. The start's reading
  errors are common to every row: a per-joint offset o_j, estimated with the parameters
  (prior: their noise variance).
* **Weights.** Each row's variance is sigma^2 + the encoders' part at the prior parameters,
  c^2 (s_q^2 + s_theta^2) + s_theta^2 sum(w^2) |(m M1 + M0)_j|^2 + k^2 P^2 (K - S - 3/4)
  (s_q^2 + s_theta^2) (damper ends, momentum through the velocity weights w, spring
  trapezoid), so the data weigh what they are worth against the prior: with sigma alone the
  readings' noise acts as a ridge that pulls the common scale of (m, k, c) -- which the data
  leave open with the load hidden -- towards zero.
* **Bias compensation** (corrected least squares): the rows' expected noise parts, from the
  same covariance, are taken off sum H^T W H and sum H^T W d.
* **Still readings.** A quantised reading that stays within its count keeps its error: a
  per-joint static bias (prior: the counts' variance) over the time the readings stayed.

The posterior is Gaussian, as in :mod:`~dmp_drake.online.momentum`'s estimators; the
variances of m, k and c are outputs, with the quadratures' model error that stays in every
later row (``PERIOD_MODEL_ERROR_NMS``, a random walk along the rows) added by a sandwich.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import DiscreteTimeIntegrator

from .momentum import WindowedMomentum, steps_per_period
from .stencils import derivative_weights

#: The velocity stencil: the five samples i - 2 .. i + 2.
NODES = np.arange(-2, 3)

#: The model error of one period's equation (N m s: the quadratures' residual) that stays in
#: every later row, for the reported variances: measured on planar2's noise-free readings
#: (20 bits, 390 rollouts), where the load estimates at T err by 0.31 +- 0.15 g and this
#: random walk reports 0.34 g.
PERIOD_MODEL_ERROR_NMS = 3e-4


class _SampledCore(WindowedMomentum):
    """The estimator proper of :class:`SampledEstimator` (the module has the method)."""

    # discrete state groups
    COUNT, BUFFER, END, SUMS, INFO, POSTERIOR, DRIFT = range(7)
    # what a sample keeps (N each): the drive reading, the gear reading's error against the
    # command, the command's running sums h sum q and h sum dq/dt, the gear reading
    _SAMPLE = 5
    # what a period's end keeps (N each): theta, v, e, de/dt, Q, dQ, p0, p1, r0, r1, q
    _END = 11

    def __init__(self, arm, *, n_arms, period_s, hold_step_s, variances_rad2, resolutions_rad,
                 measured_gear: bool, identify: bool, prior_kg=None, prior_variance_kg2=None,
                 sigma=1e-3, k_rel_std=0.02, c_rel_std=0.3, ignore_before_s=0.0, until_s=None):
        if hold_step_s is None:
            raise ValueError("the encoder model needs a discrete plant (hold_step_s)")
        super().__init__(arm, n_arms=n_arms, period_s=period_s, hold_step_s=hold_step_s,
                         prior_kg=prior_kg, prior_variance_kg2=prior_variance_kg2, sigma=sigma)
        n, B = arm.n_joints, self.n_arms
        N = n * B
        self.identify = bool(identify)
        self.k_rel_std, self.c_rel_std = float(k_rel_std), float(c_rel_std)
        self.s_theta2, self.s_gear2 = (float(v) for v in variances_rad2)
        self.resolutions = np.asarray(resolutions_rad, dtype=float)  # drive, gear
        # parameters per arm: m, (k, c per joint), offsets o, (static biases beta if quantised)
        self.n_main = (1 + 2 * n) if self.identify else 1
        self.quantised = bool(np.any(self.resolutions > 0))
        self.n_params = self.n_main + n * (2 if self.quantised else 1)
        self.beta_variance = float(np.sum(self.resolutions ** 2) / 12)
        self.until_s = np.inf if until_s is None else float(until_s)
        self.ignore_before_s = float(ignore_before_s)
        P, h = self.period_s, self.hold_step_s
        self.w = derivative_weights(NODES, -0.5 * h / P) / P
        self.measured_gear_input = self.DeclareVectorInputPort(
            "measured_gear_state", 2 * N) if measured_gear else None
        self.integrals_input = self.DeclareVectorInputPort("command_integrals", 2 * N)
        Pp = self.n_params
        for size in (1, NODES.size * self._SAMPLE * N, 1 + self._END * N + 2 * B * n * n,
                     2 + 6 * N, 2 * (B * Pp * Pp + B * Pp), 2 * B * Pp,
                     1 + N * (Pp * Pp + Pp)):
            self.DeclareDiscreteState(size)
        # a quarter step before each tick j P: the plant then holds the state of j P, the
        # encoders (half a step before it) have read it, the command integrals sum to it
        self.DeclarePeriodicDiscreteUpdateEvent(P, P - 0.25 * h, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._reset)
        self._declare_outputs()

    def _declare_outputs(self) -> None:
        B, n = self.n_arms, self.arm.n_joints
        deps = {self.xd_ticket(), self.all_parameters_ticket()}
        ports = [("load_kg", "load_output", B, 0, 0), ("variance_kg2", "variance_output", B, 1, 0)]
        if self.identify:
            ports += [("stiffness", "stiffness_output", n, 0, 1),
                      ("damping", "damping_output", n, 0, 1 + n),
                      ("stiffness_variance", "stiffness_variance_output", n, 1, 1),
                      ("damping_variance", "damping_variance_output", n, 1, 1 + n)]
        for name, attribute, size, which, first in ports:
            per_arm = size // B if name in ("load_kg", "variance_kg2") else size
            port = self.DeclareVectorOutputPort(
                name, B * per_arm, lambda c, o, w=which, f=first, k=per_arm: o.SetFromVector(
                    self._block(c, w, f, k)), prerequisites_of_calc=deps)
            setattr(self, attribute, port)

    def _block(self, context, which: int, first: int, size: int) -> np.ndarray:
        """Posterior means (``which`` 0) or variances (1) of parameters first .. first + size,
        arm after arm."""
        B, Pp = self.n_arms, self.n_params
        post = context.get_discrete_state(self.POSTERIOR).get_value()
        return post[which * B * Pp:(which + 1) * B * Pp].reshape(B, Pp)[:, first:first + size] \
            .ravel()

    # -- the prior and the posterior -----------------------------------------------------------
    def _prior(self, context, offset_var):
        """(x0, scale, info0), (B, P') each: the prior means (0 for the nuisances o and beta),
        the coordinates' scales (x0; the nuisances' prior std) and the prior information in
        the scaled coordinates."""
        p = context.get_numeric_parameter
        m0 = p(self.prior_parameter).get_value()
        vm = p(self.prior_variance_parameter).get_value()
        B, n = self.n_arms, self.arm.n_joints
        x0, info = [m0], [m0 ** 2 / vm]
        if self.identify:
            x0 += [np.tile(self._k[:n], (B, 1)), np.tile(self._c[:n], (B, 1))]
            info += [np.full((B, n), self.k_rel_std ** -2), np.full((B, n), self.c_rel_std ** -2)]
        nuisance = self.n_params - self.n_main
        x0 = np.column_stack(x0 + [np.zeros((B, nuisance))])
        scale = x0.copy()
        scale[:, self.n_main:self.n_main + n] = np.sqrt(offset_var.reshape(B, n))
        if self.quantised:
            scale[:, self.n_main + n:] = np.sqrt(self.beta_variance)
        return x0, scale, np.column_stack(info + [np.ones((B, nuisance))])

    def _posterior(self, context, info, vec, offset_var, drift=None) -> np.ndarray:
        """[means (B P'), variances (B P')] from the weighted sums info = sum H^T W H and
        vec = sum H^T W d (bias-compensated), solved in scaled coordinates (all O(1)).

        ``drift`` (B, P', P'): sum_i S_i S_i^T, S_i = sum_{K >= i} H_K^T W_K over the rows
        from the i-th on. The variances add e^2 Lambda^-1 drift Lambda^-1: each period's
        model error e (``PERIOD_MODEL_ERROR_NMS``) stays in every later row, a random walk
        along the rows that the rows' weights, as if independent, would not see."""
        B, Pp = self.n_arms, self.n_params
        x0, scale, info0 = self._prior(context, offset_var)
        info = info.reshape(B, Pp, Pp) * scale[:, :, None] * scale[:, None, :]
        L = info + info0[:, :, None] * np.eye(Pp)
        rhs = info0 * np.where(x0 != 0, 1.0, 0.0) + scale * vec.reshape(B, Pp)
        cov = np.linalg.inv(L)
        x = scale * np.einsum("bpq,bq->bp", cov, rhs)
        if drift is not None:
            scaled = drift * scale[:, :, None] * scale[:, None, :]
            cov = cov + PERIOD_MODEL_ERROR_NMS ** 2 * np.einsum("bpq,bqr,brs->bps", cov,
                                                                 scaled, cov)
        var = scale ** 2 * np.diagonal(cov, axis1=1, axis2=2)
        return np.concatenate([x.ravel(), var.ravel()])

    def _reset(self, context, discrete_state):
        B, Pp, N = self.n_arms, self.n_params, self.arm.n_joints * self.n_arms
        for group in (self.COUNT, self.BUFFER, self.END, self.SUMS, self.INFO, self.DRIFT):
            discrete_state.get_mutable_vector(group).SetZero()
        sigma2 = context.get_numeric_parameter(self.sigma_parameter).get_value()[0] ** 2
        discrete_state.get_mutable_vector(self.POSTERIOR).SetFromVector(self._posterior(
            context, np.zeros(B * Pp * Pp), np.zeros(B * Pp), np.full(N, sigma2)))

    # -- one sample ----------------------------------------------------------------------------
    def _read(self, context) -> np.ndarray:
        """This sample (5, N): drive reading, gear error, h sum q, h sum dq/dt, gear reading."""
        N = self.arm.n_joints * self.n_arms
        command = self.gear_input.Eval(context)[:N]
        theta = self.drive_input.Eval(context)[:N]
        gear = command if self.measured_gear_input is None else \
            self.measured_gear_input.Eval(context)[:N]
        integrals = self.integrals_input.Eval(context)
        return np.stack([theta, gear - command, integrals[:N], integrals[N:], gear])

    def _update(self, context, discrete_state):
        # ``discrete_state`` holds a copy of the current state on entry (Drake's contract)
        P = self.period_s
        j = int(round((context.get_time() + 0.25 * self.hold_step_s) / P))
        t_end = (j - 2) * P  # the period's end this sample completes: two samples back
        if t_end > self.until_s + 1e-9:
            return  # frozen: the estimate is final
        N = self.arm.n_joints * self.n_arms
        count = int(round(context.get_discrete_state(self.COUNT).GetAtIndex(0)))
        buffer = context.get_discrete_state(self.BUFFER).get_value().reshape(
            NODES.size, self._SAMPLE, N)
        buffer = np.concatenate([buffer[1:], self._read(context)[None]])
        discrete_state.get_mutable_vector(self.COUNT).SetAtIndex(0, count + 1)
        discrete_state.get_mutable_vector(self.BUFFER).SetFromVector(buffer.ravel())
        if count + 1 < NODES.size:
            return
        end = self._end_terms(buffer)
        old = context.get_discrete_state(self.END).get_value()
        if old[0] > 0 and t_end - P >= self.ignore_before_s - 1e-9:
            self._add_period(context, discrete_state, old[1:], end)
        discrete_state.get_mutable_vector(self.END).SetFromVector(np.concatenate([[1.0], end]))

    def _end_terms(self, buffer) -> np.ndarray:
        """A period end (the buffer's middle sample): theta, v, e, de/dt, Q, dQ, p0, p1, r0,
        r1, q (N each) and the M0, M1 blocks."""
        theta, e, Q, dQ, q = buffer[2]
        v = np.tensordot(self.w, buffer[:, 0], axes=1)
        de = np.tensordot(self.w, buffer[:, 1], axes=1)
        M0, M1, r0, r1 = self.model.load_parts(theta, v)
        vb = v.reshape(self.n_arms, 1, -1)
        p0, p1 = np.vecdot(M0, vb).ravel(), np.vecdot(M1, vb).ravel()
        return np.concatenate([theta, v, e, de, Q, dQ, p0, p1, r0, r1, q, M0.ravel(),
                               M1.ravel()])

    def _split(self, end):
        """(rows (11, N), M0, M1 (B, n, n)) of a stored period end."""
        B, n = self.n_arms, self.arm.n_joints
        N = B * n
        rows = end[:self._END * N].reshape(self._END, N)
        blocks = end[self._END * N:].reshape(2, B, n, n)
        return rows, blocks[0], blocks[1]

    def _period(self, old, new):
        """(a, b, phi, d) (4, N) of the period between two stored ends (see the module), and
        how still its readings stayed (N,): per side 1 - (change / count), clipped at 0,
        weighted by the sides' counts^2 (0 without quantisation)."""
        P, h = self.period_s, self.hold_step_s
        (th0, v0, e0, de0, Q0, dQ0, p00, p10, r00, r10, q0), M00, M10 = self._split(old)
        (th1, v1, e1, de1, Q1, dQ1, p01, p11, r01, r11, q1), M01, M11 = self._split(new)

        def left_sum(x0, x1, d0, d1):  # h sum over the plant's steps, from the ends
            return 0.5 * P * (x0 + x1) + (P * P - h * h) / 12 * (d0 - d1) - 0.5 * h * (x1 - x0)
        a = (Q1 - Q0) + left_sum(e0, e1, de0, de1) - left_sum(th0, th1, v0, v1)
        b = (dQ1 - dQ0) + (e1 - e0) - 0.5 * h * (de1 - de0) - (th1 - th0)
        v_mean = (0.5 * (v0 + v1)).reshape(self.n_arms, 1, -1)
        phi = (p11 - p10) - np.vecdot(M11 - M10, v_mean).ravel() + self.integral(r10, r11)
        d = (p01 - p00) - np.vecdot(M01 - M00, v_mean).ravel() + self.integral(r00, r01)
        still = np.zeros_like(a)
        if self.quantised:
            counts2 = self.resolutions ** 2
            for change, count, c2 in ((th1 - th0, self.resolutions[0], counts2[0]),
                                      (q1 - q0, self.resolutions[1], counts2[1])):
                if count > 0:
                    still += c2 * np.clip(1.0 - np.abs(change) / count, 0.0, 1.0)
            still /= counts2.sum()
        return np.stack([a, b, phi, d]), still

    def _row_covariance(self, M0, M1, interior: float) -> np.ndarray:
        """(N, 4, 4) the covariance of the reading errors' part of a row's (phi, a, b, d) at
        one of its ends (blocks M0, M1 there), the spring's trapezoid over ``interior``
        samples between the ends included: every term linear in the errors of the five
        readings around the end (their velocity weights w) and the interior's."""
        n = self.arm.n_joints
        st2, sg2 = self.s_theta2, self.s_gear2
        sd2 = st2 + sg2
        P, h = self.period_s, self.hold_step_s
        w2, w0 = self.w @ self.w, self.w[NODES.size // 2]
        al, be, hh = 0.5 * (P - h), (P * P - h * h) / 12, 0.5 * h
        diag = np.arange(n)
        m1 = M1[:, diag, diag].ravel()  # the blocks' diagonals, arm-major
        m0 = M0[:, diag, diag].ravel()
        R = np.zeros((m1.size, 4, 4))
        R[:, 0, 0] = w2 * st2 * np.sum(M1 ** 2, axis=2).ravel()
        R[:, 0, 3] = R[:, 3, 0] = w2 * st2 * np.sum(M1 * M0, axis=2).ravel()
        R[:, 3, 3] = w2 * st2 * np.sum(M0 ** 2, axis=2).ravel()
        R[:, 1, 1] = (al * al - 2 * al * be * w0 + be * be * w2) * sd2 + \
            P * P * interior * sd2
        R[:, 2, 2] = sd2 - 2 * hh * w0 * sg2 + hh * hh * w2 * sg2
        R[:, 1, 2] = R[:, 2, 1] = (al - be * w0) * sd2 - hh * (al * w0 - be * w2) * sg2
        ka = (be * w2 - al * w0) * st2  # cov(d theta'/dt, a) per unit inertia
        R[:, 0, 1] = R[:, 1, 0] = m1 * ka
        R[:, 3, 1] = R[:, 1, 3] = m0 * ka
        R[:, 0, 2] = R[:, 2, 0] = -m1 * w0 * st2
        R[:, 3, 2] = R[:, 2, 3] = -m0 * w0 * st2
        return R

    def _noise_terms(self, context, R):
        """From the rows' (phi, a, b, d) covariance R (N, 4, 4): the rows' variance at the
        prior (N,) and the expected noise parts of H^T H and H^T d of the main parameters
        per row (N, P', P'), (N, P'), which the bias compensation takes off the sums."""
        B, n, Pp = self.n_arms, self.arm.n_joints, self.n_params
        N = B * n
        m0 = np.repeat(context.get_numeric_parameter(self.prior_parameter).get_value(), n)
        idx = np.arange(N) % n
        T = np.zeros((N, Pp + 1, 4))  # (H columns, target) from (phi, a, b, d)
        if self.identify:  # H = [-phi, a e_j, b e_j, ...], target d
            T[:, 0, 0] = -1.0
            T[np.arange(N), 1 + idx, 1] = 1.0
            T[np.arange(N), 1 + n + idx, 2] = 1.0
            T[:, Pp, 3] = 1.0
            error = np.stack([-m0, self._k, self._c, -np.ones(N)], axis=1)
        else:  # H = [phi, ...], target k a + c b - d
            T[:, 0, 0] = 1.0
            T[:, Pp, 1], T[:, Pp, 2], T[:, Pp, 3] = self._k, self._c, -1.0
            error = np.stack([m0, -self._k, -self._c, np.ones(N)], axis=1)
        variance = np.einsum("ni,nij,nj->n", error, R, error)
        full = np.einsum("nai,nij,nbj->nab", T, R, T)
        return variance, full[:, :Pp, :Pp], full[:, :Pp, Pp]

    def _rows(self, sums, still):
        """(H (N, P'), target (N,)) of the rows that end now from the running sums."""
        B, n, Pp = self.n_arms, self.arm.n_joints, self.n_params
        N = B * n
        a, b, phi, d, slow = sums[2:2 + 5 * N].reshape(5, N)
        H = np.zeros((N, Pp))
        rows, idx = np.arange(N), np.arange(N) % n
        if self.identify:  # k a + c b - m phi + o (+ beta) = d
            H[:, 0], H[rows, 1 + idx], H[rows, 1 + n + idx], target = -phi, a, b, d
        else:  # m phi + o (+ beta) = k a + c b - d (k, c the model's)
            H[:, 0], target = phi, self._k * a + self._c * b - d
        H[rows, self.n_main + idx] = 1.0
        if self.quantised:  # a still reading's error: a bias over the still time
            H[rows, self.n_main + n + idx] = self._k * slow + self._c * still
        return H, target

    def _add_period(self, context, discrete_state, old, new) -> None:
        B, n, Pp = self.n_arms, self.arm.n_joints, self.n_params
        N = B * n
        sums = context.get_discrete_state(self.SUMS).get_value().copy()
        sigma2 = context.get_numeric_parameter(self.sigma_parameter).get_value()[0] ** 2
        if sums[0] == 0:  # the first period: the rows' common start
            _, M0s, M1s = self._split(old)
            sums[0] = 1.0
            sums[2 + 5 * N:] = sigma2 + self._noise_terms(
                context, self._row_covariance(M0s, M1s, 0.0))[0]
        sums[1] += 1.0
        period, still = self._period(old, new)
        sums[2:2 + 4 * N] += period.ravel()
        sums[2 + 4 * N:2 + 5 * N] += self.period_s * still
        _, M0, M1 = self._split(new)
        variance, noise_HH, noise_Hd = self._noise_terms(
            context, self._row_covariance(M0, M1, sums[1] - 1.0))
        weight = (1.0 / (sigma2 + variance)).reshape(B, n)
        H, target = self._rows(sums, still)
        H, target = H.reshape(B, n, Pp), target.reshape(B, n)
        info = context.get_discrete_state(self.INFO).get_value().copy().reshape(2, -1)
        BPP = B * Pp * Pp
        info[0, :BPP] += np.einsum("bip,bi,biq->bpq", H, weight, H).ravel()
        info[0, BPP:] += np.einsum("bip,bi,bi->bp", H, weight, target).ravel()
        info[1, :BPP] += np.einsum("bi,bipq->bpq", weight, noise_HH.reshape(B, n, Pp, Pp)).ravel()
        info[1, BPP:] += np.einsum("bi,bip->bp", weight, noise_Hd.reshape(B, n, Pp)).ravel()
        drift = self._drift(context, discrete_state, H, weight)
        discrete_state.get_mutable_vector(self.SUMS).SetFromVector(sums)
        discrete_state.get_mutable_vector(self.INFO).SetFromVector(info.ravel())
        corrected = info[0] - info[1]
        discrete_state.get_mutable_vector(self.POSTERIOR).SetFromVector(self._posterior(
            context, corrected[:BPP], corrected[BPP:], sums[2 + 5 * N:], drift=drift))

    def _drift(self, context, discrete_state, H, weight) -> np.ndarray:
        """Add the rows that end now to sum_i S_i S_i^T (see ``_posterior``), per joint: every
        S_i so far gains a = H_K^T w_K and S_K = a joins them (count c of them so far):
        M2 += M1 a^T + a M1^T + (c + 1) a a^T, M1 += (c + 1) a. Returns its sum over the
        joints (B, P', P')."""
        B, n, Pp = self.n_arms, self.arm.n_joints, self.n_params
        state = context.get_discrete_state(self.DRIFT).get_value().copy()
        c = state[0]
        M2 = state[1:1 + B * n * Pp * Pp].reshape(B, n, Pp, Pp)
        M1 = state[1 + B * n * Pp * Pp:].reshape(B, n, Pp)
        a = H * weight[:, :, None]
        M2 += M1[..., :, None] * a[..., None, :] + a[..., :, None] * M1[..., None, :] + \
            (c + 1) * a[..., :, None] * a[..., None, :]
        M1 += (c + 1) * a
        state[0] = c + 1
        discrete_state.get_mutable_vector(self.DRIFT).SetFromVector(
            np.concatenate([state[:1], M2.ravel(), M1.ravel()]))
        return M2.sum(axis=1)


class SampledEstimator(Diagram):
    """The load estimator (``identify=False``: m, the springs and dampers the model's) or the
    plant identifier (``identify=True``: m and every joint's k and c) on encoder readings.

    Inputs ``gear_state`` (the gear command [q, dq/dt], the controller's own), ``drive_state``
    (the drive encoders' [reading, velocity]; the velocity is not used) and, with
    ``encoder.gear``, ``measured_gear_state`` (the gear encoders'); outputs ``load_kg`` and
    ``variance_kg2`` (n_arms), and for the identifier ``stiffness``, ``damping`` and their
    ``stiffness_variance``, ``damping_variance`` (n_arms n). ``encoder``: the
    :class:`~dmp_drake.online.options.Encoder` read (its noise model weights the data), on
    a discrete plant of step ``hold_step_s`` whose ticks the encoder period divides; periods
    ending after ``until_s`` are not used (the estimate is then final), nor those starting
    before ``ignore_before_s``. The method is the module's."""

    def __init__(self, arm, *, encoder, identify: bool, n_arms: int = 1, period_s: float,
                 hold_step_s: float, prior_kg=None, prior_variance_kg2=None,
                 sigma: float = 1e-3, k_rel_std: float = 0.02, c_rel_std: float = 0.3,
                 ignore_before_s: float = 0.0, until_s: float | None = None):
        Diagram.__init__(self)
        if hold_step_s is None:
            raise ValueError("the encoder model needs a discrete plant (a time step)")
        steps_per_period(float(period_s), float(hold_step_s))
        if abs(float(encoder.period_s) - float(period_s)) > 1e-12:
            raise ValueError(f"the estimators sample every {period_s} s, the encoders every "
                             f"{encoder.period_s} s: they must agree")
        builder = DiagramBuilder()
        core = builder.AddNamedSystem("estimator", _SampledCore(
            arm, n_arms=n_arms, period_s=period_s, hold_step_s=hold_step_s,
            variances_rad2=(encoder.reading_variance_rad2, encoder.gear_reading_variance_rad2),
            resolutions_rad=(encoder.resolution_rad,
                             encoder.resolution_rad if encoder.gear else 0.0),
            measured_gear=encoder.gear, identify=identify, prior_kg=prior_kg,
            prior_variance_kg2=prior_variance_kg2, sigma=sigma, k_rel_std=k_rel_std,
            c_rel_std=c_rel_std, ignore_before_s=ignore_before_s, until_s=until_s))
        N = arm.n_joints * core.n_arms
        self.integrator = builder.AddNamedSystem("command_integrals", DiscreteTimeIntegrator(
            2 * N, float(hold_step_s)))
        gear = builder.ExportInput(core.gear_input, "gear_state")
        builder.ConnectInput(gear, self.integrator.get_input_port(0))
        builder.Connect(self.integrator.get_output_port(0), core.integrals_input)
        builder.ExportInput(core.drive_input, "drive_state")
        if core.measured_gear_input is not None:
            builder.ExportInput(core.measured_gear_input, "measured_gear_state")
        names = ["load_kg", "variance_kg2"] + (
            ["stiffness", "damping", "stiffness_variance", "damping_variance"] if identify
            else [])
        attribute = {"load_kg": "load_output", "variance_kg2": "variance_output"}
        for name in names:
            builder.ExportOutput(getattr(core, attribute.get(name, f"{name}_output")), name)
        builder.BuildInto(self)
        self.set_name("sampled_estimator")
        self.estimator, self.identify = core, bool(identify)
        self.default_prior = core.default_prior
        self.arm, self.n_arms, self.period_s = arm, core.n_arms, core.period_s
        self.gear_input = self.GetInputPort("gear_state")
        self.drive_input = self.GetInputPort("drive_state")
        self.measured_gear_input = (self.GetInputPort("measured_gear_state")
                                    if encoder.gear else None)
        for name in names:
            setattr(self, attribute.get(name, f"{name}_output"), self.GetOutputPort(name))

    def set_prior(self, context, prior_kg, prior_variance_kg2=None) -> None:
        """Set the load prior in this system's ``context`` (``GetMyMutableContextFromRoot``)."""
        self.estimator.set_prior(self.GetMutableSubsystemContext(self.estimator, context),
                                 prior_kg, prior_variance_kg2)

    def reset(self, context) -> None:
        """Restart the command's running sums at 0, for a new rollout in a reused Context."""
        self.integrator.set_integral_value(
            self.GetMutableSubsystemContext(self.integrator, context),
            np.zeros(self.integrator.get_input_port(0).size()))
