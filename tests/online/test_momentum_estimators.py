"""The load estimator and the plant identifier on drive-side data that satisfy the equation of
motion by construction, without a plant: the link angle is a chosen smooth function, the spring
torque it needs is M(theta) theta'' + C - tau_g (the controller's model at the true load), and
the gear follows from k e + c e' = tau_s, e = q - theta, integrated by RK4 at 0.1 ms. A table
source feeds the estimator alone, so these run in the unit tier.

What they check is the estimators' own algebra -- the rows of the windowed-momentum identity,
the trapezoid and Euler-Maclaurin rules, the Gaussian posterior and its variance -- against the
parameters that made the data, and the posterior against its closed form."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from dmp_drake.arm import load_model
from dmp_drake.arm.dynamics import ControllerModel
from dmp_drake.online.identifier import PlantIdentifier
from dmp_drake.online.load_estimator import LoadEstimator
from estimator_data import run as _run, trajectory as _trajectory

@pytest.fixture(scope="module")
def arm():
    return load_model("planar2")


@pytest.fixture(scope="module")
def heavy_table(arm):
    """The true plant: 0.47 kg, springs and dampers off the model's by -8 % and +15 %."""
    k = 0.92 * np.asarray(arm.stiffness)
    c = 1.15 * np.asarray(arm.damping)
    return _trajectory(arm, 0.47, k, c), k, c


def test_the_load_estimator_finds_the_load_that_made_the_data(arm):
    """Springs as modelled, 0.52 kg: the data's estimate from 200 windows of 5 ms is the load
    to 5e-5 kg (the trapezoid's O(period^2) on the dynamic terms is the rest). Its variance is
    1 / (1 / P0 + sum |phi|^2 / sigma^2): far below the prior's, and -- the data outweighing
    the prior 3,000 to 1 -- four times larger for twice the equation error sigma."""
    table = _trajectory(arm, 0.52, np.asarray(arm.stiffness), np.asarray(arm.damping))
    out = []
    for sigma in (1e-3, 2e-3):
        est, ctx = _run(LoadEstimator(arm, period_s=5e-3, prior_kg=0.3,
                                      prior_variance_kg2=0.01, sigma=sigma), table)
        out.append((est.load_output.Eval(ctx)[0], est.variance_output.Eval(ctx)[0]))
    (m, var), (m2, var2) = out
    assert 0 < var < 1e-3 * 0.01
    assert var2 / var == pytest.approx(4.0, rel=2e-3)
    # the posterior mean is var (m0 / P0 + b / sigma^2): take the prior's share out, and both
    # runs give the same least-squares load, the true one
    m0, p0 = 0.3, 0.01
    data = [(mi - vi * m0 / p0) / (1 - vi / p0) for mi, vi in out]
    assert data[0] == pytest.approx(data[1], rel=1e-9)
    assert data[0] == pytest.approx(0.52, abs=5e-5)
    assert m == pytest.approx(0.52, abs=2e-4) and m2 < m  # the prior (0.3) pulls harder


def test_the_load_estimator_without_data_is_its_prior(arm):
    table = _trajectory(arm, 0.52, np.asarray(arm.stiffness), np.asarray(arm.damping))
    est, ctx = _run(LoadEstimator(arm, period_s=5e-3, prior_kg=0.35, prior_variance_kg2=0.02,
                                  ignore_before_s=2.0), table, until_s=0.2)
    assert est.load_output.Eval(ctx)[0] == pytest.approx(0.35, abs=1e-12)
    assert est.variance_output.Eval(ctx)[0] == pytest.approx(0.02, rel=1e-12)


def test_the_identifier_finds_load_springs_and_dampers_that_made_the_data(arm, heavy_table):
    """The plant off the model (k x 0.92, c x 1.15, 0.47 kg against a 0.3 kg prior), weak
    priors: every parameter found to 0.2 % from 200 windows of 5 ms."""
    table, k, c = heavy_table
    ident, ctx = _run(PlantIdentifier(arm, period_s=5e-3, prior_kg=0.3, prior_variance_kg2=1.0,
                                      k_rel_std=1.0, c_rel_std=1.0, sigma=1e-4), table)
    assert ident.load_output.Eval(ctx)[0] == pytest.approx(0.47, rel=2e-3)
    np.testing.assert_allclose(ident.stiffness_output.Eval(ctx), k, rtol=2e-3)
    np.testing.assert_allclose(ident.damping_output.Eval(ctx), c, rtol=2e-3)
    assert 0 < ident.variance_output.Eval(ctx)[0] < 1e-3  # the prior's: 1.0


def test_the_identifier_frozen_at_the_start_is_its_prior(arm, heavy_table):
    """Nothing identified (``identify_until_s`` before the first window): the model's k and c
    and the load prior, with the prior's variance."""
    table, _, _ = heavy_table
    ident, ctx = _run(PlantIdentifier(arm, period_s=5e-3, prior_kg=0.3, prior_variance_kg2=0.04,
                                      identify_until_s=0.0), table, until_s=0.2)
    assert ident.load_output.Eval(ctx)[0] == pytest.approx(0.3, abs=1e-12)
    np.testing.assert_allclose(ident.stiffness_output.Eval(ctx), arm.stiffness, rtol=1e-12)
    np.testing.assert_allclose(ident.damping_output.Eval(ctx), arm.damping, rtol=1e-12)
    assert ident.variance_output.Eval(ctx)[0] == pytest.approx(0.04, rel=1e-12)


def test_the_identifier_weighs_its_prior_against_the_data(arm, heavy_table):
    """The tighter the prior on k, the nearer the identified springs stay to the model's (the
    data say 0.92 k): at a 1 % prior within 0.1 % of the model, at a 100 % prior more than
    1 % away from it."""
    table, k, _ = heavy_table
    errs = []
    for k_rel_std in (1.0, 0.05, 0.01):
        ident, ctx = _run(PlantIdentifier(arm, period_s=5e-3, prior_kg=0.3,
                                          prior_variance_kg2=1.0, k_rel_std=k_rel_std,
                                          c_rel_std=1.0, sigma=1e-2), table)
        errs.append(np.abs(ident.stiffness_output.Eval(ctx) / np.asarray(arm.stiffness) - 1))
    errs = np.array(errs)
    assert np.all(np.diff(errs, axis=0) < 0)  # tighter prior: nearer the model's k
    assert errs[-1].max() < 1e-3 < errs[0].min()


@pytest.mark.parametrize("period_s, hold_step_s", [(0.04, 0.01), (0.04, None), (0.06, 0.01)])
def test_the_load_estimator_at_rest_solves_the_static_balance(arm, period_s, hold_step_s):
    """Held still in a lifted posture, every rule of the identity is exact (nothing varies in
    a window): k (q - theta) = G0 + m G1 gives the load to 1e-9 kg, on the discrete plant's
    held sums (SpringImpulse, sampled on or between its ticks) as on a continuous gear."""
    model = ControllerModel(arm, 1)
    theta = np.asarray(arm.start_rad) + np.array([0.4, -0.3])
    _, r = model.dynamics(theta, np.zeros(2), [0.41])
    e = r / np.asarray(arm.stiffness)  # at rest the springs carry C - tau_g = -tau_g
    t = np.array([0.0, 2.0])
    table = (t, np.tile(np.concatenate([theta + e, np.zeros(2)]), (2, 1)),
             np.tile(np.concatenate([theta, np.zeros(2)]), (2, 1)))
    est, ctx = _run(LoadEstimator(arm, period_s=period_s, hold_step_s=hold_step_s,
                                  prior_kg=0.3, prior_variance_kg2=1e6, until_s=1.0), table)
    assert est.load_output.Eval(ctx)[0] == pytest.approx(0.41, abs=1e-9)


def test_the_identifiers_three_sample_rows_hold_at_periods_the_trapezoid_does_not(
        arm, heavy_table):
    """From the second period on the identifier's model terms are the quadratics through
    three samples (the module's claim): at 20 ms every parameter within 0.05 % of the plant's
    (the trapezoid there: 1.5-1.8 %), at 10 ms within 0.02 % (the trapezoid: 0.4 %)."""
    table, k, c = heavy_table
    for period_s, tol in ((2e-2, 5e-4), (1e-2, 2e-4)):
        ident, ctx = _run(PlantIdentifier(arm, period_s=period_s, prior_kg=0.3,
                                          prior_variance_kg2=1.0, k_rel_std=1.0, c_rel_std=1.0,
                                          sigma=1e-4), table)
        errors = np.concatenate([[ident.load_output.Eval(ctx)[0] / 0.47 - 1],
                                 ident.stiffness_output.Eval(ctx) / k - 1,
                                 ident.damping_output.Eval(ctx) / c - 1])
        assert np.abs(errors).max() < tol, (period_s, errors)


def _quadrature(hold_step_s, period_s=0.04):
    """A WindowedMomentum of planar2 (its quadratures only)."""
    from dmp_drake.online.momentum import WindowedMomentum
    return WindowedMomentum(load_model("planar2"), n_arms=1, period_s=period_s,
                            hold_step_s=hold_step_s)


def test_the_three_sample_integral_is_exact_for_quadratics_and_fourth_order():
    """int f dt over [0, P] from f(-P), f(0), f(P): exact for a quadratic (to 1e-13); on a
    cubic c3 t^3 + ... the error is c3 P^4 / 4, so halving P divides it by 16."""
    rng = np.random.default_rng(3)
    c0, c1, c2, c3 = rng.normal(size=4)
    for P in (0.04, 0.02):
        w = _quadrature(None, P)
        f = np.polynomial.Polynomial([c0, c1, c2])
        F = f.integ()
        got = w.integral3(f(-P), f(0.0), f(P))
        assert got == pytest.approx(F(P) - F(0.0), rel=1e-13)
    errors = []
    for P in (0.04, 0.02):
        w = _quadrature(None, P)
        f = np.polynomial.Polynomial([c0, c1, c2, c3])
        F = f.integ()
        errors.append(w.integral3(f(-P), f(0.0), f(P)) - (F(P) - F(0.0)))
        assert errors[-1] == pytest.approx(c3 * P ** 4 / 4, rel=1e-9)
    assert errors[0] / errors[1] == pytest.approx(16.0, rel=1e-9)


@pytest.mark.parametrize("steps", [1, 2, 4, 8])
def test_the_three_sample_integral_on_the_discrete_plant_is_the_left_sum_of_its_steps(steps):
    """Over a period of ``steps`` plant steps of h: the quadratic's left sum h sum f(i h),
    i = 0 .. steps - 1, to 1e-13 (one step: h f(0), the plant's held value)."""
    h = 0.01
    P = steps * h
    w = _quadrature(h, P)
    f = np.polynomial.Polynomial([0.3, -1.7, 4.2])
    left = h * sum(f(i * h) for i in range(steps))
    assert w.integral3(f(-P), f(0.0), f(P)) == pytest.approx(left, rel=1e-13, abs=1e-16)


def test_the_mass_work_of_quadratic_inertia_and_velocity_is_exact():
    """int (dM/dt) theta' dt over [0, P] for M(t) and theta'(t) quadratics (2 x 2 blocks):
    the three-sample rule against the integral of the exact cubic integrand."""
    rng = np.random.default_rng(5)
    P = 0.04
    Mc = rng.normal(size=(3, 2, 2))  # M(t) = Mc0 + Mc1 t + Mc2 t^2
    vc = rng.normal(size=(3, 2))
    M = [Mc[0] + Mc[1] * t + Mc[2] * t * t for t in (-P, 0.0, P)]
    v = [vc[0] + vc[1] * t + vc[2] * t * t for t in (-P, 0.0, P)]
    got = _quadrature(None, P).mass_work3(tuple(m[None] for m in M), tuple(v))
    # the integrand (Mc1 + 2 Mc2 t)(vc0 + vc1 t + vc2 t^2), integrated term by term
    want = sum((Mc[1] if i == 0 else 2 * Mc[2]) @ vc[j] * P ** (i + j + 1) / (i + j + 1)
               for i in range(2) for j in range(3))
    np.testing.assert_allclose(got, want, rtol=1e-12)


# -- the estimators' parts, on fixed or synthetic signals ---------------------------------
@pytest.mark.parametrize("model, fast", [("planar2", True), ("planar2_heavy", False),
                                         ("articulated3", True)])
def test_controller_bank_terms_both_ways(model, fast):
    """C - tau_g by inverse dynamics with gravity as constant forces (point masses) equals
    Drake's bias term minus its gravity forces; a model with massive segments keeps the latter."""
    arm = load_model(model)
    bank = ControllerModel(arm, 4)
    assert [bank._forces[id(c)] is not None for c in (bank.ctx1, bank.ctx0)] == [fast, fast]
    rng = np.random.default_rng(2)
    N = 4 * arm.n_joints
    for _ in range(3):
        theta, theta_dot = rng.uniform(-1.5, 1.5, N), rng.uniform(-3, 3, N)
        for ctx in (bank.ctx1, bank.ctx0):
            _, r = bank.terms(ctx, theta, theta_dot)
            _, r_ref = bank.terms(ctx, theta, theta_dot, general=True)
            assert np.max(np.abs(r - r_ref)) <= 1e-13 * max(1.0, np.max(np.abs(r_ref)))
    # another context (a clone) takes the general way instead of failing
    clone = bank.ctx1.Clone()
    _, r = bank.terms(clone, theta, theta_dot)
    assert np.max(np.abs(r - bank.terms(bank.ctx1, theta, theta_dot)[1])) <= 1e-13 * 10


def _run_on_moving_signals(builder, estimators, size: int, t_s: float = 1.0):
    """Feed every estimator the same sines as gear and drive states (``size`` each), build,
    simulate to ``t_s``; the root context."""
    from pydrake.systems.primitives import Sine
    gear = builder.AddSystem(Sine(np.full(size, 0.3), np.linspace(1, 3, size),
                                  np.linspace(0, 1, size), size))
    drive = builder.AddSystem(Sine(np.full(size, 0.25), np.linspace(1.1, 2.9, size),
                                   np.zeros(size), size))
    for est in estimators:
        builder.Connect(gear.get_output_port(0), est.gear_input)
        builder.Connect(drive.get_output_port(0), est.drive_input)
    sim = Simulator(builder.Build())
    sim.Initialize()
    sim.AdvanceTo(t_s)
    return sim.get_context()


def test_estimator_shortcut_for_a_constant_load_free_part_is_the_general_update(arm):
    """planar2's load-free part (rotor inertias) is constant, so the estimator skips it; fed the
    same moving signals, an estimator made to take the general update gives the same estimates."""
    b = DiagramBuilder()
    ests = [b.AddNamedSystem(f"estimator{i}", LoadEstimator(arm, n_arms=2, period_s=0.04,
                                                             hold_step_s=0.01))
            for i in range(2)]
    ests[1].estimator.model.constant_part0 = None
    assert ests[0].estimator.model.constant_part0 is not None
    ctx = _run_on_moving_signals(b, ests, 8)
    loads = [est.load_output.Eval(est.GetMyContextFromRoot(ctx)) for est in ests]
    assert np.max(np.abs(loads[0] - 0.45)) > 1e-3  # the data moved the estimate
    assert np.max(np.abs(loads[0] - loads[1])) <= 1e-12


def test_spring_impulse_sums_what_a_discrete_plant_holds(arm):
    """SpringImpulse's Drake integrators: h sum of the inputs over the steps before now, and
    reset() restarts the sums."""
    from dmp_drake.online.load_estimator import SpringImpulse
    h = 0.01
    b = DiagramBuilder()
    spring = b.AddSystem(SpringImpulse(arm, n_arms=2, hold_step_s=h))
    gear = np.array([0.3, -0.2, 0.5, 0.1, 1.0, -1.0, 0.5, 2.0])
    drive = np.array([0.4, 0.0, 0.25, -0.25, 3.0, 3.0, 3.0, 3.0])
    for port, value in ((spring.gear_input, gear), (spring.drive_input, drive)):
        src = b.AddSystem(ConstantVectorSource(value))
        b.Connect(src.get_output_port(), port)
    sim = Simulator(b.Build())
    sim.Initialize()
    ctx = spring.GetMyMutableContextFromRoot(sim.get_mutable_context())
    readings = []
    for t in (0.04, 0.10):
        sim.AdvanceTo(t)
        readings.append(spring.integrals_output.Eval(ctx).copy())
    steps = np.array([4, 10])  # the updates at 0, h, ..., t - h
    for n_steps, reading in zip(steps, readings):
        np.testing.assert_allclose(reading, n_steps * h * np.concatenate([gear, drive]),
                                   rtol=1e-14)
    spring.reset(ctx)
    assert not np.any(spring.integrals_output.Eval(ctx))


def test_estimator_samples_on_the_ticks_only_where_they_coincide():
    """Drake's period ticks j P equal the plant's (j r) h to the bit for 40 ms over 10 and
    20 ms steps, not for 60 ms over 10 ms (j = 11 is an ulp early): the estimator then samples
    half a step later, strictly between the plant's ticks; an estimator that never freezes
    always does."""
    from dmp_drake.online.momentum import ticks_coincide as _ticks_coincide
    assert _ticks_coincide(0.04, 0.01, 3.0) and _ticks_coincide(0.04, 0.02, 3.0)
    assert not _ticks_coincide(0.06, 0.01, 3.0)
    assert 11 * 0.06 != 66 * 0.01  # the reason (ulp), as Drake computes the two ticks
    assert not _ticks_coincide(0.04, 0.01, np.inf)
    arm = load_model("planar2")
    lags = [LoadEstimator(arm, period_s=p, hold_step_s=0.01, until_s=u).estimator._lag
            for p, u in ((0.04, 2.0), (0.06, 2.0), (0.04, None))]
    assert lags == [0.0, 0.005, 0.005]


def test_estimator_is_exact_on_the_static_balance(arm):
    """Held at rest with k (q - theta) = G(theta) (Drake's gravity for m kg): y = m phi."""
    theta = np.array([-0.4, 1.1, 0.2, 0.7])
    loads = [0.37, 0.58]
    q = np.concatenate([theta[:2] + arm.gravity_torque(theta[:2], loads[0]) / arm.stiffness,
                        theta[2:] + arm.gravity_torque(theta[2:], loads[1]) / arm.stiffness])
    t = np.array([0.0, 1.0])
    table = (t, np.tile(np.concatenate([q, np.zeros(4)]), (2, 1)),
             np.tile(np.concatenate([theta, np.zeros(4)]), (2, 1)))
    est, ctx = _run(LoadEstimator(arm, n_arms=2, period_s=0.04), table, until_s=0.0)
    assert np.allclose(est.load_output.Eval(ctx), 0.45)  # the prior until data arrive
    est, ctx = _run(LoadEstimator(arm, n_arms=2, period_s=0.04), table, until_s=0.2)
    # exact data: the posterior mean is m + (prior - m) var / P0 (the prior's remaining pull)
    var = est.variance_output.Eval(ctx)
    want = np.array(loads) + (0.45 - np.array(loads)) * var / 0.15**2
    assert np.allclose(est.load_output.Eval(ctx), want, rtol=0, atol=1e-12)
    assert np.allclose(est.load_output.Eval(ctx), loads, atol=1e-4) and np.all(var < 1e-5)


