"""Which periods the estimators count: ``until_s`` / ``identify_until_s`` and ``ignore_before_s``
at a sample's instant, the half-step lag of a load estimator sampling between the plant's ticks,
a simulation that starts late; the estimate after the freeze; the load estimator's defaults.

Held still in a lifted posture, every period gives the same row, exactly: phi = P G1 (G1 the
gravity torque per kg; planar2's segments are massless) and k P delta = m phi. The posterior
variance then counts the periods: 1 / var = 1 / P0 + n |phi|^2 / sigma^2 for the load
estimator, and for the identifier the (m, m) entry of the inverse of P0^-1 + (n / sigma^2)
sum_j h_j h_j^T, h_j = (-phi_j, P delta_j e_j, 0) (m, k, c of joint j; no damper impulse at
rest). n is counted here by hand from the sample instants."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dmp_drake.arm import load_model
from dmp_drake.online.identifier import PlantIdentifier
from dmp_drake.online.load_estimator import LoadEstimator, SpringImpulse

LOAD_KG, PRIOR_KG, PRIOR_VAR_KG2, SIGMA = 0.41, 0.3, 1.0, 1e-3
K_REL_STD, C_REL_STD = 0.01, 0.01  # the identifier's priors on k and c


@pytest.fixture(scope="module")
def arm():
    return load_model("planar2")


@pytest.fixture(scope="module")
def rest(arm):
    """(theta, delta = q - theta, G1): held still where the springs carry LOAD_KG."""
    theta = np.asarray(arm.start_rad) + np.array([0.4, -0.3])
    g1 = arm.gravity_torque(theta, 1.0) - arm.gravity_torque(theta, 0.0)
    return theta, LOAD_KG * g1 / np.asarray(arm.stiffness), g1


def play(system, rest, until_s, start_s=0.0, after=None):
    """``system`` fed the rest posture from ``start_s`` to ``until_s``; its context (and the
    simulator, to go on)."""
    theta, delta, _ = rest
    z = np.zeros(theta.size)
    builder = DiagramBuilder()
    est = builder.AddSystem(system)
    for port, value in ((est.gear_input, np.r_[theta + delta, z]),
                        (est.drive_input, np.r_[theta, z])):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(), port)
    sim = Simulator(builder.Build())
    sim.get_mutable_context().SetTime(start_s)
    sim.Initialize()
    sim.AdvanceTo(until_s)
    return est.GetMyMutableContextFromRoot(sim.get_mutable_context()), sim


def load_estimator_variance(n, period_s, g1):
    return 1.0 / (1.0 / PRIOR_VAR_KG2 + n * period_s ** 2 * np.sum(g1 ** 2) / SIGMA ** 2)


def identifier_variance(arm, n, period_s, rest):
    """var m after n periods at rest, from the unscaled information matrix."""
    _, delta, g1 = rest
    k, c = np.asarray(arm.stiffness), np.asarray(arm.damping)
    nj = k.size
    info = np.diag(np.r_[1 / PRIOR_VAR_KG2, 1 / (K_REL_STD * k) ** 2, 1 / (C_REL_STD * c) ** 2])
    for j in range(nj):
        h = np.zeros(1 + 2 * nj)
        h[0], h[1 + j] = -period_s * g1[j], period_s * delta[j]
        info += n / SIGMA ** 2 * np.outer(h, h)
    return np.linalg.inv(info)[0, 0]


# (period, until_s, ignore_before_s, run to, lag, periods counted), hand-counted:
LOAD_ESTIMATOR_CASES = [
    # on the plant's ticks (40 ms over 10 ms up to until_s): samples at 0, 0.04, ...; the first
    # only stores, those up to until_s = 0.2 add a period: 0.04-0.2
    (0.04, 0.2, 0.0, 0.5, 0.0, 5),
    # the period ending at ignore_before_s = 0.08 is left out: 0.12, 0.16, 0.2
    (0.04, 0.2, 0.08, 0.5, 0.0, 3),
    # 60 ms over 10 ms: sampled half a step after each tick, at 0.06 j + 0.005, the inputs show
    # the instant 0.06 j + 0.01, to which the limits apply: ignore_before_s = 0.12 keeps
    # j = 2..8 (0.13-0.49)
    (0.06, None, 0.12, 0.5, 0.005, 7),
    # until_s = 0.6 stops at the instant 0.61 (j = 10): j = 1..9
    (0.06, 0.6, 0.0, 1.0, 0.005, 9),
]


@pytest.mark.parametrize("period_s, until_s, ignore_before_s, run_s, lag_s, n",
                         LOAD_ESTIMATOR_CASES)
def test_the_load_estimator_counts_the_periods_between_its_limits(arm, rest, period_s, until_s,
                                                                   ignore_before_s, run_s, lag_s,
                                                                   n):
    est = LoadEstimator(arm, period_s=period_s, hold_step_s=0.01, prior_kg=PRIOR_KG,
                        prior_variance_kg2=PRIOR_VAR_KG2, sigma=SIGMA,
                        ignore_before_s=ignore_before_s, until_s=until_s)
    assert est.estimator._lag == lag_s  # the case is the one described
    ctx, _ = play(est, rest, run_s)
    var, m = est.variance_output.Eval(ctx)[0], est.load_output.Eval(ctx)[0]
    assert var == pytest.approx(load_estimator_variance(n, period_s, rest[2]), rel=1e-9)
    assert abs(var / load_estimator_variance(n + 1, period_s, rest[2]) - 1) > 0.05
    assert abs(var / load_estimator_variance(n - 1, period_s, rest[2]) - 1) > 0.05
    # exact rows: only the prior's pull is left
    assert m == pytest.approx(LOAD_KG + (PRIOR_KG - LOAD_KG) * var / PRIOR_VAR_KG2, abs=1e-12)


# (hold step, identify_until_s, ignore_before_s, run to, periods counted) of 40 ms periods:
IDENTIFIER_CASES = [
    # the windows ending at 0.04-0.2, the one ending at identify_until_s = 0.2 included
    (0.01, 0.2, 0.0, 0.5, 5),
    # and not the one ending at ignore_before_s = 0.08: 0.12, 0.16, 0.2
    (0.01, 0.2, 0.08, 0.5, 3),
    # a continuous gear, no limits: 0.04-0.48
    (None, None, 0.0, 0.5, 12),
]


@pytest.mark.parametrize("hold_step_s, until_s, ignore_before_s, run_s, n", IDENTIFIER_CASES)
def test_the_identifier_counts_the_windows_between_its_limits(arm, rest, hold_step_s, until_s,
                                                              ignore_before_s, run_s, n):
    ident = PlantIdentifier(arm, period_s=0.04, hold_step_s=hold_step_s, prior_kg=PRIOR_KG,
                            prior_variance_kg2=PRIOR_VAR_KG2, sigma=SIGMA, k_rel_std=K_REL_STD,
                            c_rel_std=C_REL_STD, ignore_before_s=ignore_before_s,
                            identify_until_s=until_s)
    ctx, _ = play(ident, rest, run_s)
    var, m = ident.variance_output.Eval(ctx)[0], ident.load_output.Eval(ctx)[0]
    assert var == pytest.approx(identifier_variance(arm, n, 0.04, rest), rel=1e-9)
    for other in (n - 1, n + 1):
        assert abs(var / identifier_variance(arm, other, 0.04, rest) - 1) > 0.05
    # exact rows at the model's k and c (the prior means): only the prior's pull on m is left
    assert m == pytest.approx(LOAD_KG + (PRIOR_KG - LOAD_KG) * var / PRIOR_VAR_KG2, abs=1e-9)


@pytest.mark.parametrize("kind", [LoadEstimator, PlantIdentifier])
def test_a_simulation_that_starts_late_counts_from_its_first_sample(arm, rest, kind):
    """Started at 1.01 s, 40 ms periods: the first sample (1.04 s) only stores, whatever the
    time; the samples to 1.48 s add 11 periods."""
    est = kind(arm, period_s=0.04, prior_kg=PRIOR_KG, prior_variance_kg2=PRIOR_VAR_KG2,
               sigma=SIGMA, **({} if kind is LoadEstimator else
                               dict(k_rel_std=K_REL_STD, c_rel_std=C_REL_STD)))
    ctx, _ = play(est, rest, 1.5, start_s=1.01)
    want = (load_estimator_variance(11, 0.04, rest[2]) if kind is LoadEstimator
            else identifier_variance(arm, 11, 0.04, rest))
    assert est.variance_output.Eval(ctx)[0] == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("kind", [LoadEstimator, PlantIdentifier])
def test_the_estimate_after_the_freeze_is_final(arm, rest, kind):
    """After until_s / identify_until_s (0.2 s) the estimate stays what it was, even when a
    new prior is set in the Context."""
    options = dict(period_s=0.04, hold_step_s=0.01, prior_kg=PRIOR_KG,
                   prior_variance_kg2=PRIOR_VAR_KG2, sigma=SIGMA)
    if kind is LoadEstimator:
        est = LoadEstimator(arm, until_s=0.2, **options)
    else:
        est = PlantIdentifier(arm, identify_until_s=0.2, k_rel_std=K_REL_STD,
                              c_rel_std=C_REL_STD, **options)
    ctx, sim = play(est, rest, 0.3)
    frozen = est.load_output.Eval(ctx)[0], est.variance_output.Eval(ctx)[0]
    est.set_prior(ctx, 0.9, 0.5)
    sim.AdvanceTo(0.6)
    assert (est.load_output.Eval(ctx)[0], est.variance_output.Eval(ctx)[0]) == frozen
    assert frozen[0] == pytest.approx(LOAD_KG, abs=1e-4)  # the data moved it from the prior


def test_the_defaults_of_the_load_estimator_and_its_spring_impulse(arm):
    """``default_prior`` (the controller restarts its estimators at it): the middle of planar2's
    trained loads, 0.3-0.6 kg, with the half-range squared as variance, per arm, or the prior
    given; a SpringImpulse sums one arm's 4 n states by default and is named spring_impulse."""
    mean, var = LoadEstimator(arm, n_arms=2, period_s=0.04).default_prior
    np.testing.assert_allclose(mean, [0.45, 0.45], rtol=1e-15)
    np.testing.assert_allclose(var, [0.0225, 0.0225], rtol=1e-15)
    mean, var = LoadEstimator(arm, period_s=0.04, prior_kg=0.52,
                              prior_variance_kg2=0.01).default_prior
    assert (mean.tolist(), var.tolist()) == ([0.52], [0.01])
    impulse = SpringImpulse(arm, hold_step_s=0.01)
    assert impulse.get_name() == "spring_impulse"
    assert impulse.integrals_output.size() == 4 * arm.n_joints
