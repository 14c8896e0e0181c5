"""The joint encoders and the estimators that read them, system by system (small Diagrams, no
plant rollouts: the unit tier)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from dmp_drake.errors import UsageError
from dmp_drake.online.encoder import Encoders, quantise
from dmp_drake.online.options import Encoder
from dmp_drake.online.sampled import NODES, SampledEstimator
from dmp_drake.online.stencils import (TRUNCATION_SIGMAS, derivative_weights,
                                       fit_step_difference_weights, min_mse_blend,
                                       truncation_coefficient)
from dmp_drake.studies.online import check_encoder_bits


class Ramp(LeafSystem):
    """[x0 + rate t + accel t^2 / 2, its rate] per entry: a drive or gear state moving at a
    constant rate (or acceleration)."""

    def __init__(self, x0, rate, accel=0.0):
        super().__init__()
        self.x0, self.rate = np.asarray(x0, float), np.asarray(rate, float)
        self.accel = np.broadcast_to(np.asarray(accel, float), self.x0.shape)
        self.DeclareVectorOutputPort("state", 2 * self.x0.size, self._calc)

    def _calc(self, context, output):
        t = context.get_time()
        output.SetFromVector(np.concatenate([self.x0 + self.rate * t + 0.5 * self.accel * t * t,
                                             self.rate + self.accel * t]))


def run_encoders(source_state, *, t_end=0.4, n_arms=1, n_joints=2, period_s=0.04, lead_s=0.0025,
                 **kwargs):
    """Logs (times, drive output, gear output) of Encoders reading ``source_state`` on both
    sides, logged every 5 ms."""
    b = DiagramBuilder()
    enc = b.AddSystem(Encoders(n_joints=n_joints, n_arms=n_arms, period_s=period_s,
                               lead_s=lead_s, **kwargs))
    src = b.AddSystem(source_state)
    b.Connect(src.get_output_port(0), enc.drive_input)
    b.Connect(src.get_output_port(0), enc.gear_input)
    logs = [LogVectorOutput(port, b, 0.005) for port in (enc.drive_output, enc.gear_output)]
    sim = Simulator(b.Build())
    sim.Initialize()
    sim.AdvanceTo(t_end)
    ctx = sim.get_context()
    drive, gear = (log.FindLog(ctx) for log in logs)
    return drive.sample_times(), drive.data().T, gear.data().T


def shown_tick(t, lead_s, period_s=0.04):
    """The tick an encoder output shows at log time t (never one of its sample times)."""
    return np.floor((t + lead_s) / period_s)


def test_quantise_reads_the_centre_of_each_count():
    d = 2 * np.pi / 2 ** 14
    assert d == pytest.approx(3.835e-4, rel=1e-3)  # what a 14-bit encoder resolves
    x = np.random.default_rng(0).uniform(-3, 3, 10_000)
    e = quantise(x, d) - x
    assert np.all(e >= -d / 2 - 1e-15) and np.all(e < d / 2 + 1e-15)
    assert np.std(e) == pytest.approx(d / np.sqrt(12), rel=0.03)  # uniform over a count
    assert np.all(np.abs(quantise(quantise(x, d), d) - quantise(x, d)) < 1e-12)  # idempotent
    np.testing.assert_array_equal(quantise(x, 0.0), x)


def test_encoder_options_check_their_values():
    assert not Encoder().on and Encoder(bits=14).on and Encoder(noise_rad=1e-4).on
    assert Encoder(bits=12).resolution_rad == pytest.approx(1.534e-3, rel=1e-3)
    assert Encoder(bits=14, noise_rad=1e-4).reading_variance_rad2 == pytest.approx(
        1e-8 + (2 * np.pi / 2 ** 14) ** 2 / 12)
    assert Encoder(bits=14, gear=False).gear_reading_variance_rad2 == 0.0
    for bad in (dict(bits=9), dict(bits=21), dict(bits=14.0), dict(bits=True),
                dict(noise_rad=-1e-4), dict(noise_rad=np.nan), dict(period_s=0.0),
                dict(velocity_time_constant_s=-1.0)):
        with pytest.raises(ValueError):
            Encoder(**bad)
    assert check_encoder_bits(None) is None and check_encoder_bits(np.int64(16)) == 16
    with pytest.raises(UsageError, match=r"encoder bits must be a whole number in \[10, 20\]"):
        check_encoder_bits(8)


def test_readings_are_quantised_held_samples_of_each_tick():
    """A ramp read every 40 ms: tick j shows the angle of instant j P quantised, held until
    the next tick; nothing of the plant's velocity comes through."""
    rate = np.array([0.3, -0.7])
    d = 2 * np.pi / 2 ** 12
    t, drive, gear = run_encoders(Ramp([0.1, -1.2], rate), resolution_rad=d,
                                  velocity_time_constant_s=0.0)
    tick = shown_tick(t, 0.0025)
    # the lead: tick j's sample is taken at j P - lead and reads the ramp there
    sampled = np.array([0.1, -1.2]) + rate * np.maximum(tick * 0.04 - 0.0025, 0)[:, None]
    np.testing.assert_allclose(drive[:, :2], quantise(sampled, d), atol=1e-12)
    np.testing.assert_array_equal(drive, gear)
    # the velocity is the backward difference over the plant step of a blend of two quadratic
    # fits to the last readings (both exact on the ramp), off the rate by at most half a count
    # at each reading, times the larger of the fits' weights
    enc = Encoders(n_joints=2, period_s=0.04, lead_s=0.0025)
    bound = max(np.abs(enc.narrow_weights).sum(), np.abs(enc.wide_weights).sum()) * d / 2
    later = tick >= 5  # five readings of the ramp itself
    error = np.abs(drive[later, 2:] - rate)
    assert np.max(error) <= bound + 1e-12
    assert np.max(error) > 0.1 * d / 0.04  # not the plant's exact velocity: counts show


def test_velocity_is_the_plants_step_difference_without_lag():
    """Unquantised, noise free, no low-pass, a uniformly accelerated angle: from the third
    reading on the velocity is the backward difference over h = 2 lead (a discrete plant's
    step) of the quadratic through the readings, i.e. the rate h / 2 before the reading's
    instant, to 1e-12 -- on a discrete plant, whose reading shows the instant j P, the
    middle of its last step, whose velocity it holds; this continuous source is read at
    j P - lead, so the rate at j P - 2 lead. The bare difference would read it P / 2 back."""
    P, lead, accel = 0.04, 0.0025, np.array([3.0, -5.0])
    t, drive, _ = run_encoders(Ramp([0.2, 0.1], [0.5, 1.0], accel), t_end=0.6,
                               velocity_time_constant_s=0.0)
    tick = shown_tick(t, lead)
    later = tick >= 3
    want = np.array([0.5, 1.0]) + accel * (tick[later, None] * P - 2 * lead)
    np.testing.assert_allclose(drive[later, 2:], want, atol=1e-12)
    # the bare difference of these very readings lags by (P - 2 lead) / 2: 0.06 / 0.1 rad/s
    ticks, first = np.unique(tick, return_index=True)
    readings = drive[first, :2]
    bare = np.diff(readings, axis=0)[2:] / P
    lag = want[np.searchsorted(tick[later], ticks[3:])] - bare
    np.testing.assert_allclose(lag, np.tile(accel * (P - 2 * lead) / 2, (len(lag), 1)),
                               atol=1e-9)


def test_velocity_low_pass_lags_a_ramp_by_its_time_constant():
    """Unquantised, noise free: the filtered slope of a ramp converges to its rate as
    1 - a^j (a = exp(-P / tau)), the first-order low-pass of the three readings' slope (the
    readings before the first equal to it)."""
    P, tau, lead = 0.04, 0.1, 0.0025
    t, drive, _ = run_encoders(Ramp([0.0, 0.0], [1.0, 2.0]), t_end=1.0,
                               velocity_time_constant_s=tau)
    a = np.exp(-P / tau)
    w = fit_step_difference_weights([-2, -1, 0], 2, 2 * lead / P) / P
    r = [0.0, 0.0, 0.0] + [j * P - lead for j in range(1, 30)]  # rate 1: two before, then 0
    v = [0.0]
    for j in range(1, 30):
        v.append(a * v[-1] + (1 - a) * (w @ r[j:j + 3]))
    want = np.outer(np.array(v)[shown_tick(t, lead).astype(int)], [1.0, 2.0])
    np.testing.assert_allclose(drive[:, 2:], want, atol=1e-12)
    assert abs(v[-1] - (1 - a ** 29)) < 2e-3  # the lag of a first-order filter


def test_noise_streams_are_per_arm_and_tick_whatever_the_bank():
    """Each arm's noise is its own seed's stream, drawn per tick: an arm reads the same in a
    bank of one as in a bank of three, and the drive and gear sides draw apart."""
    def readings(n_arms, seeds):
        b = DiagramBuilder()
        enc = b.AddSystem(Encoders(n_joints=2, n_arms=n_arms, period_s=0.04, lead_s=0.005,
                                   noise_rad=1e-3, gear_noise_rad=2e-3))
        src = b.AddSystem(ConstantVectorSource(np.zeros(4 * n_arms)))
        b.Connect(src.get_output_port(), enc.drive_input)
        b.Connect(src.get_output_port(), enc.gear_input)
        logs = [LogVectorOutput(p, b, 0.04) for p in (enc.drive_output, enc.gear_output)]
        sim = Simulator(b.Build())
        enc.set_sensor(enc.GetMyMutableContextFromRoot(sim.get_mutable_context()), seeds=seeds)
        sim.Initialize()
        sim.AdvanceTo(4.0)
        return [lg.FindLog(sim.get_context()).data().T for lg in logs]
    one = readings(1, [7])
    three = readings(3, [5, 7, 9])
    np.testing.assert_array_equal(one[0][:, :2], three[0][:, 2:4])
    np.testing.assert_array_equal(one[1][:, :2], three[1][:, 2:4])
    drive, gear = one[0][:, :2], one[1][:, :2]
    assert np.std(drive) == pytest.approx(1e-3, rel=0.15)
    assert np.std(gear) == pytest.approx(2e-3, rel=0.15)
    assert abs(np.corrcoef(drive.ravel(), gear.ravel())[0, 1]) < 0.2


def test_derivative_weights_are_exact_for_quartics():
    # at the middle sample: the classic five-point central difference
    np.testing.assert_allclose(derivative_weights(NODES, 0.0), [1 / 12, -2 / 3, 0, 2 / 3, -1 / 12],
                               atol=1e-15)
    rng = np.random.default_rng(3)
    for u in (-0.125, -0.5, 0.3):
        coef = rng.normal(size=5)
        p = np.polynomial.Polynomial(coef)
        w = derivative_weights(NODES, u)
        assert w @ p(NODES) == pytest.approx(p.deriv()(u), abs=1e-12)
        assert w.sum() == pytest.approx(0.0, abs=1e-14)


def test_step_difference_weights_are_the_interpolants_backward_difference():
    """(p(0) - p(-s)) / s of the interpolant (as many nodes as coefficients), exact for quartics
    through five nodes and for quadratics through three; s = 1 on the nodes' spacing is the bare
    difference of the last two, s -> 0 the derivative at 0; what a discrete plant of step s
    holds as its velocity."""
    rng = np.random.default_rng(4)
    for nodes, degree in ((NODES, 4), (np.array([-2, -1, 0]), 2)):
        for step in (0.125, 0.5, 1.0):
            p = np.polynomial.Polynomial(rng.normal(size=degree + 1))
            w = fit_step_difference_weights(nodes, degree, step)
            assert w @ p(nodes) == pytest.approx((p(0) - p(-step)) / step, abs=1e-12)
    np.testing.assert_allclose(fit_step_difference_weights([-2, -1, 0], 2, 1.0), [0, -1, 1],
                               atol=1e-12)
    np.testing.assert_allclose(fit_step_difference_weights(NODES, 4, 1e-7),
                               derivative_weights(NODES, 0.0), atol=1e-5)
    np.testing.assert_allclose(fit_step_difference_weights(NODES, 4, 0.0),
                               derivative_weights(NODES, 0.0), atol=1e-12)


def test_sampled_estimator_is_exact_on_the_static_balance(arm):
    """Held at rest with k (q - theta) = G(theta, m), read through unquantised, noise-free
    encoders: the posterior mean is the prior's pull on m, the data's exact answer."""
    theta = np.array([-0.4, 1.1, 0.2, 0.7])
    loads = np.array([0.37, 0.58])
    q = np.concatenate([theta[:2] + arm.gravity_torque(theta[:2], loads[0]) / arm.stiffness,
                        theta[2:] + arm.gravity_torque(theta[2:], loads[1]) / arm.stiffness])
    gear_state, drive_state = np.concatenate([q, np.zeros(4)]), np.concatenate([theta, np.zeros(4)])
    for identify in (False, True):
        b = DiagramBuilder()
        est = b.AddSystem(SampledEstimator(arm, encoder=Encoder(noise_rad=1e-12),
                                           identify=identify, n_arms=2, period_s=0.04,
                                           hold_step_s=0.01))
        gear = b.AddSystem(ConstantVectorSource(gear_state))
        drive = b.AddSystem(ConstantVectorSource(drive_state))
        b.Connect(gear.get_output_port(), est.gear_input)
        b.Connect(gear.get_output_port(), est.measured_gear_input)
        b.Connect(drive.get_output_port(), est.drive_input)
        sim = Simulator(b.Build())
        sim.Initialize()
        ctx = est.GetMyContextFromRoot(sim.get_context())
        assert np.allclose(est.load_output.Eval(ctx), 0.45)  # the prior until data arrive
        sim.AdvanceTo(2.0)
        m, var = est.load_output.Eval(ctx), est.variance_output.Eval(ctx)
        if not identify:
            assert np.allclose(m, loads, atol=1e-6) and np.all(var < (0.5e-3) ** 2)
        else:  # at rest only m / k is seen: the prior on k (2 %) sets the scale
            k = est.stiffness_output.Eval(ctx).reshape(2, 2)
            ratio = m[:, None] / k
            np.testing.assert_allclose(ratio, loads[:, None] / np.array(arm.stiffness),
                                       rtol=1e-6)
            assert np.all(est.stiffness_variance_output.Eval(ctx) > 0)


def test_sampled_estimator_needs_a_discrete_plant_and_the_encoders_period(arm):
    with pytest.raises(ValueError, match="discrete plant"):
        SampledEstimator(arm, encoder=Encoder(bits=14), identify=False, period_s=0.04,
                         hold_step_s=None)
    with pytest.raises(ValueError, match="must agree"):
        SampledEstimator(arm, encoder=Encoder(bits=14, period_s=0.08), identify=False,
                         period_s=0.04, hold_step_s=0.01)


def test_fit_weights_and_their_truncation_coefficients():
    """The least-squares quadratic through five readings is exact for quadratics; step 0 gives
    its slope at 0; a truncation coefficient is the error on t^p / p! against the step
    difference, 0 below the fits' degree."""
    nodes = np.arange(-4, 1)
    wide = fit_step_difference_weights(nodes, 2, 0.5)
    p = np.polynomial.Polynomial([0.3, -1.2, 2.5])
    assert wide @ p(nodes) == pytest.approx((p(0) - p(-0.5)) / 0.5, abs=1e-12)
    np.testing.assert_allclose(fit_step_difference_weights(nodes, 2, 0.0),
                               np.linalg.pinv(np.vander(nodes, 3, True))[1], atol=1e-12)
    for degree in (1, 2):
        assert abs(truncation_coefficient(nodes, wide, 0.5, degree)) < 1e-12
    cubic = truncation_coefficient(nodes, wide, 0.5, 3)
    assert cubic == pytest.approx(wide @ (nodes ** 3 / 6.0) - (0.5 ** 2) / 6.0, abs=1e-12)


def test_min_mse_blend_takes_the_exact_fit_without_noise_and_the_quiet_one_in_noise():
    """Two estimates of one quantity from the same readings: without noise the one of the
    smaller truncation error (weight 0 on the other); in noise and agreeing within it, the
    least-variance combination, (var_b - cov) / (var_a + var_b - 2 cov) on the first; and the
    blend's expected squared error, by the formula, never above either estimate's alone."""
    wa, wb = np.array([0.25, 0.25, 0.25, 0.25]), np.array([0.0, 0.0, -1.0, 1.0])
    ea, eb = 4.0, 0.5
    v, a = min_mse_blend(np.array([1.3]), np.array([1.0]), wa, wb, ea, eb, 0.0)
    assert a[0] == 0.0 and v[0] == 1.0
    s2 = 0.01
    v, a = min_mse_blend(np.array([1.0]), np.array([1.0]), wa, wb, ea, eb, s2)
    var_a, var_b, cov = s2 * wa @ wa, s2 * wb @ wb, s2 * wa @ wb
    assert a[0] == pytest.approx((var_b - cov) / (var_a + var_b - 2 * cov))
    rng = np.random.default_rng(5)
    for _ in range(200):
        va, vb = rng.normal(1.0, 0.5, 1), rng.normal(1.0, 0.5, 1)
        _, a = min_mse_blend(va, vb, wa, wb, ea, eb, s2)
        noise = var_a + var_b - 2 * cov
        j2 = max(0.0, (va[0] - vb[0]) ** 2 - TRUNCATION_SIGMAS ** 2 * noise) / (ea - eb) ** 2

        def mse(x):
            return j2 * (x * ea + (1 - x) * eb) ** 2 + x * x * var_a + (1 - x) ** 2 * var_b + \
                2 * x * (1 - x) * cov
        assert mse(a[0]) <= min(mse(0.0), mse(1.0)) + 1e-15


def test_noisy_readings_of_a_still_angle_take_the_wide_fit():
    """A still angle read with 1e-3 rad of noise: the velocity's spread is the wide fit's
    noise |w_wide| sigma (to 15 %), half the narrow one's -- the blend reads no truncation."""
    b = DiagramBuilder()
    enc = b.AddSystem(Encoders(n_joints=2, period_s=0.02, lead_s=0.005, noise_rad=1e-3))
    src = b.AddSystem(ConstantVectorSource(np.zeros(4)))
    b.Connect(src.get_output_port(), enc.drive_input)
    b.Connect(src.get_output_port(), enc.gear_input)
    log = LogVectorOutput(enc.drive_output, b, 0.02)
    sim = Simulator(b.Build())
    sim.Initialize()
    sim.AdvanceTo(40.0)
    v = log.FindLog(sim.get_context()).data().T[10:, 2:]
    wide = np.sqrt(enc.wide_weights @ enc.wide_weights) * 1e-3
    narrow = np.sqrt(enc.narrow_weights @ enc.narrow_weights) * 1e-3
    assert np.std(v) == pytest.approx(wide, rel=0.15) and narrow > 1.9 * wide
