"""The encoders' sampled estimator on noise-free readings: its period ends' velocities (the
blend of two stencils) and its model terms (three period ends from the second period on), on
readings of known functions and of a discrete plant built in numpy as SAP steps it."""

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from dmp_drake.online.options import Encoder
from dmp_drake.online.sampled import READINGS, SampledEstimator, _SampledCore
from online.test_estimators_on_exact_rows import H_S, Held, discrete_plant_rows

LOAD_KG = 0.47


def core(arm, reading_period_s=0.02):
    return SampledEstimator(arm, encoder=Encoder(noise_rad=1e-12, period_s=reading_period_s),
                            identify=True, period_s=0.04, hold_step_s=H_S).estimator


def test_noise_free_readings_take_the_fine_stencil_and_noisy_ones_of_a_slow_motion_the_coarse(
        arm):
    """Nine readings 20 ms apart of a 2 Hz swing: without noise the velocity is the fine
    stencil's (R apart), whose error against the plant's step difference is under a tenth of the
    coarse one's (2 R apart); read with 1e-3 rad of noise on a slow ramp, where the stencils
    agree within their noise, the blend's noise is under half the fine stencil's."""
    est = core(arm)
    t = 0.02 * (np.arange(READINGS) - READINGS // 2)
    x = np.stack([np.sin(2 * np.pi * 2.0 * t + 0.3), 0.4 * np.sin(2 * np.pi * 1.5 * t)], axis=1)
    v, _, _ = est._velocity(x, 0.0)
    want = (x[READINGS // 2] - np.stack([np.sin(2 * np.pi * 2.0 * -H_S + 0.3),
                                         0.4 * np.sin(2 * np.pi * 1.5 * -H_S)])) / H_S
    np.testing.assert_allclose(v, est.w_fine @ x, atol=1e-12)
    fine, coarse = np.abs(v - want), np.abs(est.w_coarse @ x - want)
    assert np.all(fine < 0.1 * coarse) and np.all(coarse > 1e-3)
    ramp = np.outer(0.1 * t, [1.0, -2.0])
    v, w2, _ = est._velocity(ramp, 1e-6)
    np.testing.assert_allclose(v, [0.1, -0.2], atol=1e-12)  # both stencils exact on a ramp
    assert np.all(w2 < 0.5 * est.w_fine @ est.w_fine)


def slow_swing(arm, k, c, duration_s=3.0):
    """Rows of the discrete plant (step H_S) whose loaded links swing at 0.4 and 0.6 Hz."""
    t = H_S * np.arange(round(duration_s / H_S) + 2)[:, None]
    amp, w = np.array([0.5, -0.4]), 2 * np.pi * np.array([0.4, 0.6])
    return discrete_plant_rows(arm, np.asarray(arm.start_rad) + amp * (1 - np.cos(w * t)),
                               LOAD_KG, k, c)


def identified(arm, gear, drive, k, c, until_s=3.0):
    """Relative errors of (k, c) from noise-free encoder readings every 20 ms (40 ms periods),
    the load known, weak spring and damper priors."""
    est = SampledEstimator(arm, encoder=Encoder(noise_rad=1e-12), identify=True, period_s=0.04,
                           hold_step_s=H_S, prior_kg=LOAD_KG, prior_variance_kg2=1e-12,
                           k_rel_std=1.0, c_rel_std=1.0, sigma=1e-5)
    b = DiagramBuilder()
    e, src = b.AddSystem(est), b.AddSystem(Held(H_S, gear, drive))
    b.Connect(src.get_output_port(0), e.gear_input)
    b.Connect(src.get_output_port(0), e.measured_gear_input)
    b.Connect(src.get_output_port(1), e.drive_input)
    sim = Simulator(b.Build())
    sim.Initialize()
    sim.AdvanceTo(until_s)
    ctx = e.GetMyContextFromRoot(sim.get_context())
    return np.concatenate([e.stiffness_output.Eval(ctx) / k - 1,
                           e.damping_output.Eval(ctx) / c - 1])


def test_the_sampled_identifier_on_a_slowly_swinging_discrete_plant(arm, monkeypatch):
    """k x 0.92, c x 1.15, 0.47 kg known, noise-free readings: k and c within 3e-4 (the
    exact-state identifier is within 1.6e-4 on the same rows). The trapezoid for the model
    terms in every period (no end before them) is 1e-3 off c."""
    k, c = 0.92 * np.asarray(arm.stiffness), 1.15 * np.asarray(arm.damping)
    gear, drive = slow_swing(arm, k, c)
    assert np.abs(identified(arm, gear, drive, k, c)).max() < 3e-4
    three = _SampledCore._period
    monkeypatch.setattr(_SampledCore, "_period",
                        lambda self, old, new, before=None: three(self, old, new, None))
    assert np.abs(identified(arm, gear, drive, k, c)[2:]).max() > 1e-3
