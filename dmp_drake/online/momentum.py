r"""The windowed-momentum form of the drive-side equation: what the load estimator and the
plant identifier share.

The drive side obeys M(theta) theta'' + C(theta, theta') theta' - tau_g(theta) = tau_s with the
spring-damper torque tau_s = k (q - theta) + c (q' - theta'). The point load enters linearly:
M = M0 + m M1, C v = c0 + m c1, tau_g = g0 + m g1 ("0": the arm with the load mass 0, "1": the
increase per kg; :class:`~dmp_drake.arm.dynamics.ControllerModel`).

**No acceleration.** With the generalised momentum p = M(theta) theta', M theta'' =
dp/dt - dM/dt theta', so integrating the equation of motion over one period [t_k, t_k+1]
gives an exact identity without theta'' (the "integral" or momentum form of identification)::

    k int(q - theta) dt + c [(q - theta)] - [p0] + int(dM0 theta' - c0 + g0) dt
        = m ([p1] - int(dM1 theta' - c1 + g1) dt)                   i.e.  y_k = m phi_k,

n equations per period, [.] the increment over the period. The damping term needs only
angles, so an encoder's noisy velocity enters only through p, weighted by the inertias. The
load estimator's integrals are trapezoidal (dM/dt theta' as [M] times the mean velocity),
exact for quantities linear in time over the period; the error is O(period^2) on the smooth
dynamic terms only and zero at rest, where the identity is the static balance
k (q - theta) = G0 + m G1. The plant identifier, whose k is read off these terms against the
springs' exact held sums, takes them from three samples from its second period on: the
quadratics through t0 - P, t0, t1, on the discrete plant summed over its steps as the plant
sums them (h r_i, and (M_i+1 - M_i) v_i+1, which its steps M_i (v_i+1 - v_i) leave of [M v]):
``integral3``, ``mass_work3``, exact with one step per period, else an error O(period^3).
With the trapezoid its identified elbow k was 0.16-0.28 % low at a 40 ms period on planar2,
which left 0.18-0.34 mm at T + 1 s with the load known.

:class:`WindowedMomentum` is the base of the load estimator's core, the plant identifier and
the encoders' sampled estimator: the ``gear_state`` and ``drive_state`` ports (arm-major, n
joints per arm), the controller's model, the load prior and the integral rules of a period.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from ..arm.dynamics import ControllerModel


def steps_per_period(period_s: float, hold_step_s: float) -> int:
    """How many plant steps make one period (which must be a whole multiple of the step)."""
    r = period_s / hold_step_s
    if abs(r - round(r)) > 1e-9 or round(r) < 1:
        raise ValueError(f"the estimator period {period_s} s must be a multiple of the hold "
                         f"step {hold_step_s} s")
    return int(round(r))


def ticks_coincide(period_s: float, step_s: float, until_s: float) -> bool:
    """Whether Drake's periodic events of ``period_s`` (j period_s) fall exactly on those of
    ``step_s`` (k step_s, k = j r) for every j up to ``until_s`` (False for an infinite one,
    or beyond 10^6 periods)."""
    n = until_s / period_s
    if not np.isfinite(n) or n > 1e6:  # no end, or one too far to check: between the ticks
        return False
    r = steps_per_period(period_s, step_s)
    j = np.arange(int(np.ceil(until_s / period_s)) + 2, dtype=float)
    return bool(np.all(j * period_s == (j * r) * step_s))


def load_prior(arm, prior_kg, prior_variance_kg2, n_arms: int):
    """(mean, variance) of a load prior per arm, (n_arms,) each: by default the middle of the
    trained loads, with the half-range as its standard deviation."""
    loads = arm.grid.loads_kg
    prior = 0.5 * (loads[0] + loads[-1]) if prior_kg is None else prior_kg
    var = (0.5 * (loads[-1] - loads[0])) ** 2 if prior_variance_kg2 is None else prior_variance_kg2
    return tuple(np.broadcast_to(np.asarray(v, dtype=float), (n_arms,)).copy()
                 for v in (prior, var))


class WindowedMomentum(LeafSystem):
    """The base of the load estimator's core and the plant identifier (see the module).

    Inputs ``gear_state`` [q, dq/dt] and ``drive_state`` [theta, dtheta/dt] (2 N each,
    arm-major). Context parameters ``prior_kg`` and ``prior_variance_kg2`` (per arm; default
    the middle of the trained loads and (half their range)^2) and ``sigma`` (N m s, the
    equation errors: it sets how fast the data outweigh the prior)."""

    def __init__(self, arm, *, n_arms: int, period_s: float, hold_step_s: float | None,
                 prior_kg=None, prior_variance_kg2=None, sigma: float = 1e-3):
        LeafSystem.__init__(self)
        self.arm, self.n_arms, self.period_s = arm, int(n_arms), float(period_s)
        self.hold_step_s = None if hold_step_s is None else float(hold_step_s)
        self._steps_per_period = None if self.hold_step_s is None else steps_per_period(
            self.period_s, self.hold_step_s)
        B, N = self.n_arms, arm.n_joints * self.n_arms
        prior, prior_var = load_prior(arm, prior_kg, prior_variance_kg2, B)
        self.default_prior = (prior, prior_var)  # per arm, as constructed
        self.model = ControllerModel(arm, B)  # the controller's model, never the plant
        self._k = np.tile(arm.stiffness, B)
        self._c = np.tile(arm.damping, B)
        self.prior_parameter = self.DeclareNumericParameter(BasicVector(prior))
        self.prior_variance_parameter = self.DeclareNumericParameter(BasicVector(prior_var))
        self.sigma_parameter = self.DeclareNumericParameter(BasicVector([float(sigma)]))
        self.gear_input = self.DeclareVectorInputPort("gear_state", 2 * N)
        self.drive_input = self.DeclareVectorInputPort("drive_state", 2 * N)

    def set_prior(self, context, prior_kg, prior_variance_kg2=None) -> None:
        """Set the load prior (per arm) in this system's ``context``."""
        B = self.n_arms
        context.get_mutable_numeric_parameter(self.prior_parameter).SetFromVector(
            np.broadcast_to(np.asarray(prior_kg, dtype=float), (B,)))
        if prior_variance_kg2 is not None:
            var = np.broadcast_to(np.asarray(prior_variance_kg2, dtype=float), (B,))
            if not np.all(var > 0):
                raise ValueError("prior variance must be > 0")
            context.get_mutable_numeric_parameter(self.prior_variance_parameter).SetFromVector(
                var)

    def integral3(self, fm, f0, f1):
        """int f dt over the period [t0, t1] from f at t0 - P, t0 and t1, f the quadratic
        through the three (error O(P^4), the trapezoid's O(P^3)): its integral,
        P (-fm + 8 f0 + 5 f1) / 12, or -- for a quantity the discrete plant holds over each of
        the period's s steps -- its left sum over them, exactly,
        P [f0 + A (s - 1) / (2 s) + C (s - 1)(2 s - 1) / (6 s^2)] with A = (f1 - fm) / 2,
        C = (f1 - 2 f0 + fm) / 2 (s = 1: P f0; s -> infinity: the integral)."""
        if self.hold_step_s is None:
            return self.period_s * (-fm + 8.0 * f0 + 5.0 * f1) / 12.0
        s = self._steps_per_period
        A, C = 0.5 * (f1 - fm), 0.5 * (f1 - 2.0 * f0 + fm)
        return self.period_s * (f0 + A * (s - 1) / (2 * s)
                                + C * (s - 1) * (2 * s - 1) / (6 * s * s))

    def mass_work3(self, M, v):
        """int (dM/dt) theta' dt over the period [t0, t1] from M and theta' at t0 - P, t0, t1
        (each a triple, arm blocks (B, n, n) and (N,)), M and theta' the quadratics through
        them: the cubic integrand by Simpson's rule (exact), or -- on the discrete plant, whose
        step M_i (v_i+1 - v_i) leaves sum (M_i+1 - M_i) v_i+1 of [M v] -- that sum over the
        period's steps, of the quadratics at the steps' ends (s = 1: [M] v1)."""
        (Mm, M0, M1), (vm, v0, v1) = M, v
        B, n = M0.shape[0], M0.shape[1]
        vm, v0, v1 = (x.reshape(B, n, 1) for x in (vm, v0, v1))
        A, C = 0.5 * (M1 - Mm), 0.5 * (M1 - 2.0 * M0 + Mm)  # M(s) = M0 + A s + C s^2
        a, c = 0.5 * (v1 - vm), 0.5 * (v1 - 2.0 * v0 + vm)
        if self.hold_step_s is None:
            def work(s):  # dM/ds v at s in [0, 1] (dt = P ds cancels)
                return (A + 2.0 * C * s) @ (v0 + a * s + c * s * s)
            return ((work(0.0) + 4.0 * work(0.5) + work(1.0)) / 6.0).ravel()
        steps = self._steps_per_period
        total = np.zeros_like(v0)
        for j in range(1, steps + 1):
            x, y = j / steps, (j - 1) / steps
            total += (A * (x - y) + C * (x * x - y * y)) @ (v0 + a * x + c * x * x)
        return total.ravel()

    def integral(self, f0, f1):
        """int f dt over one period from its ends: the trapezoid, or -- for a quantity the
        discrete plant holds over each step h (explicit) -- the left Riemann sum at step h,
        trapezoid - (h / 2) [f] (Euler-Maclaurin), both to O(period^2)."""
        T = 0.5 * self.period_s * (f0 + f1)
        return T if self.hold_step_s is None else T - 0.5 * self.hold_step_s * (f1 - f0)
