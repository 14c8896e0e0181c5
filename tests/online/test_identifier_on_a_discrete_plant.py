"""The plant identifier on the data of a discrete plant, built in numpy as SAP steps it: both
joints swinging with a load, so the mass matrix, the gravity and the Coriolis terms change over
every period, and the springs and dampers off the model's.

Each step of h: M_i (v_i+1 - v_i) = h (k (q_i - theta_i) + c q'_i - r_i) - c (theta_i+1 -
theta_i), v_i+1 = (theta_i+1 - theta_i) / h (the gear's k q + c q' and the spring's -k theta held
over the step, the damper -c theta' implicit, r = C - tau_g at the step's start). The rows' held
sums are then exact and what is left is the model terms between the identifier's samples: the
quadratics through three samples (their left sums for r, the steps' sum of [M] v for the
momentum) against the trapezoid, whose error the identified parameters show. The swing is fast
(1.3 and 1.9 Hz, 0.4-0.5 rad), so the periods here are one and two steps (at 40 ms both
rules err by 0.4-1.6 % in k on it)."""

import numpy as np
import pytest

from dmp_drake.arm import load_model
from dmp_drake.online.identifier import PlantIdentifier
from dmp_drake.online.momentum import WindowedMomentum
from online.test_estimators_on_exact_rows import Held, discrete_plant_rows, play

H_S = 0.01
LOAD_KG = 0.47


@pytest.fixture(scope="module")
def arm():
    return load_model("planar2")


def swinging_discrete_plant(arm, load_kg, k, c, duration_s):
    """Rows (gear [q, q'], drive [theta, theta']) of the discrete plant of step H_S whose links
    swing as theta = theta_s + a (1 - cos w t), and of the gear that makes them (q from each
    step's equation, q' its forward difference, from the static deflection)."""
    t = H_S * np.arange(round(duration_s / H_S) + 2)[:, None]
    amp, w = np.array([0.5, -0.4]), 2 * np.pi * np.array([1.3, 1.9])
    return discrete_plant_rows(arm, np.asarray(arm.start_rad) + amp * (1 - np.cos(w * t)),
                               load_kg, k, c)


def identified(arm, gear, drive, k, c, period_s):
    """The relative errors of (k, c) identified every ``period_s`` over 10 ms steps with the
    load known (m pinned: the equation is homogeneous in (m, k, c) but for the rotor inertia,
    so only the load fixes the scale) and weak spring and damper priors at the model's."""
    ident = PlantIdentifier(arm, period_s=period_s, hold_step_s=H_S, prior_kg=LOAD_KG,
                            prior_variance_kg2=1e-12, k_rel_std=1.0, c_rel_std=1.0, sigma=1e-5)
    ctx = play(ident, Held(H_S, gear, drive), 1.0)
    return np.concatenate([ident.stiffness_output.Eval(ctx) / k - 1,
                           ident.damping_output.Eval(ctx) / c - 1])


def test_the_identifier_on_a_swinging_loaded_discrete_plant(arm, monkeypatch):
    """k x 0.92, c x 1.15, 0.47 kg known. One step per period: the three-sample rules are the
    plant's own sums (h r_i, (M_i+1 - M_i) v_i+1), so k and c to 1e-7; two steps: within
    0.1 %. The trapezoid in their place (the rows' first-period rule, forced on every period)
    is 0.5-0.8 % off k at both."""
    k, c = 0.92 * np.asarray(arm.stiffness), 1.15 * np.asarray(arm.damping)
    gear, drive = swinging_discrete_plant(arm, LOAD_KG, k, c, 1.0)
    assert np.abs(identified(arm, gear, drive, k, c, H_S)).max() < 1e-7
    assert np.abs(identified(arm, gear, drive, k, c, 2 * H_S)).max() < 1e-3
    first_period_only = PlantIdentifier._update

    def update(self, context, discrete_state):  # PREVIOUS never set: the trapezoid throughout
        first_period_only(self, context, discrete_state)
        discrete_state.get_mutable_vector(self.PREVIOUS).SetZero()
    monkeypatch.setattr(PlantIdentifier, "_update", update)
    for period_s in (H_S, 2 * H_S):
        trapezoid = identified(arm, gear, drive, k, c, period_s)
        assert np.abs(trapezoid[:2]).min() > 4e-3, trapezoid


def _lagrange(fm, f0, f1, s):
    """The quadratic through (-1, fm), (0, f0), (1, f1) at s."""
    return fm * s * (s - 1) / 2 - f0 * (s + 1) * (s - 1) + f1 * (s + 1) * s / 2


@pytest.mark.parametrize("steps", [1, 2, 4])
def test_the_mass_work_on_the_discrete_plant_is_the_steps_sum_of_the_quadratics(steps):
    """sum over the period's steps of (M(s_j) - M(s_j-1)) v(s_j), s_j = j / steps, M and v the
    quadratics through the three samples (Lagrange form), to 1e-13; one step: [M] v1."""
    rng = np.random.default_rng(11)
    M = rng.normal(size=(3, 1, 2, 2))
    v = rng.normal(size=(3, 2))
    w = WindowedMomentum(load_model("planar2"), n_arms=1, period_s=steps * H_S,
                         hold_step_s=H_S)
    got = w.mass_work3(tuple(M), tuple(v))
    want = np.zeros(2)
    for j in range(1, steps + 1):
        x, y = j / steps, (j - 1) / steps
        dM = _lagrange(*M, x)[0] - _lagrange(*M, y)[0]
        want += dM @ _lagrange(*v, x)
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-15)
    if steps == 1:
        np.testing.assert_allclose(got, (M[2][0] - M[1][0]) @ v[2], rtol=1e-13)
