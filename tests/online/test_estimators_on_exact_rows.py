"""The estimators on drive-side data for which every rule of the windowed-momentum rows is exact,
so that their posterior is known in closed form.

* planar2 without load: its segments are massless, so the drive side is the rotor inertia J
  alone, J theta'' = k (q - theta) + c (q' - theta'), linear and without gravity. On a discrete
  plant of step h (the gear's k q + c q' and the spring's -k theta held over each step, the
  damper -c theta' implicit, as SAP steps it) the momentum change J [theta'] over a period is
  exactly the impulse the rows take from the held sums, whatever the motion; on a continuous
  gear the end-corrected trapezoid (P / 2) sum(delta) - (P^2 / 12) [delta'] of the rows is the
  exact integral of a deflection delta = q - theta that is cubic in time.
* With a load, a discrete plant sampled at every step while the elbow stays put: planar2's mass
  matrix depends on the elbow only, so it is constant and [p] is the momentum change, and over
  one step the rows' rule for int r dt, trapezoid - (h / 2) [r], is h r at the step's start,
  what the plant holds.

Rows exact at the true parameters x give the posterior mean x + Lambda^-1 P0^-1 (x0 - x)
(Lambda the posterior information, P0 the prior covariance); where the prior means of k and c
are the true ones, the load's is m + (m0 - m) var / P0(m), var the posterior variance of m that
the estimator reports. No Drake plant: the data are built in numpy and played to the estimators
by a source system."""

import numpy as np
import pytest
from numpy.polynomial import Polynomial
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from dmp_drake.arm import load_model
from dmp_drake.arm.dynamics import ControllerModel
from dmp_drake.online.identifier import PlantIdentifier
from dmp_drake.online.load_estimator import LoadEstimator

H_S = 0.01  # the discrete plant's step
PRIOR_KG, PRIOR_VAR_KG2 = 0.3, 1.0  # every estimator's load prior here


@pytest.fixture(scope="module")
def arm():
    return load_model("planar2")


class Held(LeafSystem):
    """``gear_state`` and ``drive_state`` of a discrete plant of step h from its rows x_i: x_i at
    the tick t_i = i h (what every event at t_i sees), x_i+1 after it (the plant's update at t_i
    made it) until t_i+1."""

    def __init__(self, h, gear, drive):
        LeafSystem.__init__(self)
        self._h = h
        for name, rows in (("gear_state", gear), ("drive_state", drive)):
            self.DeclareVectorOutputPort(name, rows.shape[1], self._calc(rows))

    def _calc(self, rows):
        def calc(context, output):
            i = int(np.ceil(context.get_time() / self._h - 1e-6))
            output.SetFromVector(rows[min(i, len(rows) - 1)])
        return calc


class Polynomials(LeafSystem):
    """``gear_state`` and ``drive_state``: numpy polynomials of time (one per entry)."""

    def __init__(self, gear, drive):
        LeafSystem.__init__(self)
        for name, polys in (("gear_state", gear), ("drive_state", drive)):
            self.DeclareVectorOutputPort(name, len(polys), self._calc(polys))

    @staticmethod
    def _calc(polys):
        def calc(context, output):
            output.SetFromVector([p(context.get_time()) for p in polys])
        return calc


def play(system, source, until_s):
    """Simulate ``system`` fed by ``source`` to ``until_s``; the system's context."""
    builder = DiagramBuilder()
    est, src = builder.AddSystem(system), builder.AddSystem(source)
    builder.Connect(src.get_output_port(0), est.gear_input)
    builder.Connect(src.get_output_port(1), est.drive_input)
    sim = Simulator(builder.Build())
    sim.Initialize()
    sim.AdvanceTo(until_s)
    return est.GetMyContextFromRoot(sim.get_context())


def rotor_inertia(arm, n_arms=1):
    """J (N, N): planar2's load-free mass matrix, constant (massless segments, rotors only)."""
    M0, r0 = ControllerModel(arm, n_arms).constant_part0
    assert not np.any(r0)  # no gravity and no Coriolis without load
    J = np.zeros((M0.size // M0.shape[1],) * 2)
    for a, block in enumerate(M0):
        n = block.shape[0]
        J[a * n:(a + 1) * n, a * n:(a + 1) * n] = block
    return J


def unloaded_discrete_plant(arm, n_arms, duration_s):
    """Rows (gear [q, q'], drive [theta, theta']) of planar2 without load on a discrete plant of
    step H_S: every joint's gear on its own swing q = theta_s + a (1 - cos w t), the drive from
    rest at q(0) by (J + h c) v_i+1 = J v_i + h (k (q_i - theta_i) + c q'_i), theta_i+1 =
    theta_i + h v_i+1."""
    J = rotor_inertia(arm, n_arms)
    N = J.shape[0]
    k, c = np.tile(arm.stiffness, n_arms), np.tile(arm.damping, n_arms)
    amp, w = np.linspace(0.5, -0.4, N), 2 * np.pi * np.linspace(1.3, 2.9, N)
    t = H_S * np.arange(round(duration_s / H_S) + 1)[:, None]
    q = np.tile(arm.start_rad, n_arms) + amp * (1 - np.cos(w * t))
    qd = amp * w * np.sin(w * t)
    theta, v = np.empty_like(q), np.empty_like(q)
    theta[0], v[0] = q[0], 0.0
    A = J + H_S * np.diag(c)
    for i in range(len(t) - 1):
        v[i + 1] = np.linalg.solve(A, J @ v[i] + H_S * (k * (q[i] - theta[i]) + c * qd[i]))
        theta[i + 1] = theta[i] + H_S * v[i + 1]
    return np.hstack([q, qd]), np.hstack([theta, v])


def elbow_still_plant(arm, load_kg, duration_s):
    """Rows of a discrete plant of step H_S at ``load_kg`` whose shoulder swings while the elbow
    stays at 0.8 rad, and of the gear that makes it so: each step's M (v_i+1 - v_i) =
    h (k (q_i - theta_i) + c q'_i - r_i) - c (theta_i+1 - theta_i), with v_i+1 = (theta_i+1 -
    theta_i) / h and the gear's velocity its forward difference q'_i = (q_i+1 - q_i) / h; the
    gear starts at the static deflection, q_0 = theta_0 + r_0 / k."""
    t = H_S * np.arange(round(duration_s / H_S) + 2)
    theta = np.column_stack([arm.start_rad[0] + 0.6 * (1 - np.cos(2 * np.pi * 1.3 * t)),
                             np.full(t.size, 0.8)])
    return discrete_plant_rows(arm, theta, load_kg, np.asarray(arm.stiffness),
                               np.asarray(arm.damping))


def discrete_plant_rows(arm, theta, load_kg, k, c):
    """Rows (gear [q, q'], drive [theta, theta']) of the discrete plant of step H_S whose links
    follow ``theta`` (one row per step, from rest), springs k, dampers c: the gear from each
    step's equation (see ``elbow_still_plant``), the last row only closing the differences."""
    model = ControllerModel(arm, 1)
    v = np.vstack([np.zeros(theta.shape[1]), np.diff(theta, axis=0) / H_S])
    q = np.empty_like(theta)
    for i in range(len(theta) - 1):
        M, r = model.dynamics(theta[i], v[i], [load_kg])
        if i == 0:
            q[0] = theta[0] + r / k
        tau = M[0] @ (v[i + 1] - v[i]) / H_S + r + c * v[i + 1]  # k (q_i - theta_i) + c q'_i
        q[i + 1] = q[i] + H_S * (tau - k * (q[i] - theta[i])) / c
    qd = np.diff(q, axis=0) / H_S
    return np.hstack([q[:-1], qd]), np.hstack([theta[:-1], v[:-1]])


def cubic_deflection(arm):
    """Polynomials of time (gear [q, q'], drive [theta, theta']) of planar2 without load on a
    continuous gear: each joint's deflection delta = q - theta a cubic, the drive from rest at
    the start posture by J theta'' = k delta + c delta'."""
    J = np.diag(rotor_inertia(arm))
    deltas = [Polynomial([2e-4, -1e-3, 6e-3, -8e-3]), Polynomial([-1e-4, 2e-3, -4e-3, 5e-3])]
    gear, drive = [[], []], [[], []]
    for j, delta in enumerate(deltas):
        vel = ((arm.stiffness[j] * delta + arm.damping[j] * delta.deriv()) / J[j]).integ()
        theta = vel.integ(k=arm.start_rad[j])
        gear[0].append(theta + delta)
        gear[1].append(vel + delta.deriv())
        drive[0].append(theta)
        drive[1].append(vel)
    return Polynomials(gear[0] + gear[1], drive[0] + drive[1])


def _arm_columns(a, n, n_arms):
    """The columns of arm ``a`` in a bank's [positions, velocities] rows."""
    return np.r_[a * n:(a + 1) * n, (n_arms + a) * n:(n_arms + a + 1) * n]


@pytest.mark.parametrize("period_s, until_s", [(0.04, 1.0), (0.06, None)])
def test_the_load_estimator_on_an_unloaded_discrete_plant_has_exact_rows(arm, period_s, until_s):
    """Two arms swinging differently without load, sampled on the plant's ticks (40 ms over
    10 ms up to until_s) or half a step after them (60 ms; no until_s): y = 0 in every period,
    so only the prior's pull is left, m = m0 var / P0 (to the rounding of the sums, 1e-8); and
    the bank's estimate of each arm is that of an estimator of that arm alone."""
    gear, drive = unloaded_discrete_plant(arm, 2, 1.0)

    def estimate(n_arms, cols):
        est = LoadEstimator(arm, n_arms=n_arms, period_s=period_s, hold_step_s=H_S,
                            prior_kg=PRIOR_KG, prior_variance_kg2=PRIOR_VAR_KG2, until_s=until_s)
        ctx = play(est, Held(H_S, gear[:, cols], drive[:, cols]), 1.0)
        return est.load_output.Eval(ctx), est.variance_output.Eval(ctx)

    m, var = estimate(2, slice(None))
    assert np.all(var < 1e-6 * PRIOR_VAR_KG2)  # the data, not the prior, decide
    np.testing.assert_allclose(m, PRIOR_KG * var / PRIOR_VAR_KG2, rtol=1e-6)
    for a in range(2):
        m_a, var_a = estimate(1, _arm_columns(a, arm.n_joints, 2))
        np.testing.assert_allclose([m_a[0], var_a[0]], [m[a], var[a]], rtol=1e-12)


def test_the_identifier_on_an_unloaded_discrete_plant_has_exact_rows(arm):
    """The held sums h sum (q - theta), h sum q' - [theta] of the discrete plant, every 4 steps:
    exact rows at m = 0 and the model's k and c (the prior means), so m = m0 var / P0, and k and
    c stay at the model's to 1e-4."""
    gear, drive = unloaded_discrete_plant(arm, 2, 1.0)
    ident = PlantIdentifier(arm, n_arms=2, period_s=0.04, hold_step_s=H_S, prior_kg=PRIOR_KG,
                            prior_variance_kg2=PRIOR_VAR_KG2, k_rel_std=1.0, c_rel_std=1.0)
    ctx = play(ident, Held(H_S, gear, drive), 1.0)
    m, var = ident.load_output.Eval(ctx), ident.variance_output.Eval(ctx)
    assert np.all(var < 1e-5 * PRIOR_VAR_KG2)
    np.testing.assert_allclose(m, PRIOR_KG * var / PRIOR_VAR_KG2, rtol=1e-6)
    np.testing.assert_allclose(ident.stiffness_output.Eval(ctx), np.tile(arm.stiffness, 2),
                               rtol=1e-4)
    np.testing.assert_allclose(ident.damping_output.Eval(ctx), np.tile(arm.damping, 2),
                               rtol=1e-4)


@pytest.mark.parametrize("kind", [LoadEstimator, PlantIdentifier])
def test_a_cubic_deflection_on_a_continuous_gear_gives_exact_rows(arm, kind):
    """The end-corrected trapezoid of k int delta dt, exact for the cubic: with no load m = m0
    var / P0 (to 1e-7), from 10 periods of 40 ms."""
    options = {} if kind is LoadEstimator else dict(k_rel_std=1.0, c_rel_std=1.0)
    est = kind(arm, period_s=0.04, prior_kg=PRIOR_KG, prior_variance_kg2=PRIOR_VAR_KG2,
               **options)
    ctx = play(est, cubic_deflection(arm), 0.4)
    m, var = est.load_output.Eval(ctx)[0], est.variance_output.Eval(ctx)[0]
    assert var < 1e-4 * PRIOR_VAR_KG2
    assert m == pytest.approx(PRIOR_KG * var / PRIOR_VAR_KG2, rel=1e-7)


@pytest.mark.parametrize("kind", [LoadEstimator, PlantIdentifier])
def test_a_loaded_plant_sampled_every_step_with_the_elbow_still_gives_exact_rows(arm, kind):
    """0.47 kg, one period per step of 10 ms: the rows' int r dt is h r at each step's start,
    so m = m_true + (m0 - m_true) var / P0 (to 1e-10 kg) -- with the model's k and c as the
    identifier's prior means."""
    options = {} if kind is LoadEstimator else dict(k_rel_std=1.0, c_rel_std=1.0)
    est = kind(arm, period_s=H_S, hold_step_s=H_S, prior_kg=PRIOR_KG,
               prior_variance_kg2=PRIOR_VAR_KG2, **options)
    ctx = play(est, Held(H_S, *elbow_still_plant(arm, 0.47, 1.0)), 1.0)
    m, var = est.load_output.Eval(ctx)[0], est.variance_output.Eval(ctx)[0]
    assert var < 0.1 * PRIOR_VAR_KG2
    assert m == pytest.approx(0.47 + (PRIOR_KG - 0.47) * var / PRIOR_VAR_KG2, abs=1e-10)
