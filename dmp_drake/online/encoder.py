r"""Joint encoders as hardware has them: quantised, noisy angles and velocities differentiated
from them.

:class:`Encoders` sits between a plant and the :class:`~dmp_drake.controller.DmpController`:
``drive_state`` (the plant's drive side) -> ``measured_drive_state`` (the controller's
``estimated_state``) and, with a gear-side encoder, ``gear_state`` (the gear, i.e. the
controller's ``desired_state``) -> ``measured_gear_state`` (the controller's
``measured_gear_state``). Nothing of the plant's velocity reaches its outputs.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from .stencils import fit_step_difference_weights, min_mse_blend, truncation_coefficient

#: The readings the velocity is fitted to: the last five.
HISTORY = 5


def quantise(x, resolution_rad: float) -> np.ndarray:
    """An absolute encoder's reading of the angles ``x``: the centre of the count each lies in,
    Delta (floor(x / Delta) + 1/2), Delta = ``resolution_rad`` (0: ``x`` unchanged). Its error
    lies in [-Delta / 2, Delta / 2), uniform over a count for a moving angle (variance
    Delta^2 / 12)."""
    x = np.asarray(x, dtype=float)
    if resolution_rad <= 0:
        return x
    return resolution_rad * (np.floor(x / resolution_rad) + 0.5)


class Encoders(LeafSystem):
    r"""One absolute encoder per joint on the drive side and (``gear=True``) one on the gear side,
    for ``n_arms`` arms of ``n_joints`` (arm-major, N = n_arms n_joints per side).

    Inputs ``drive_state`` [theta, dtheta/dt] and ``gear_state`` [q, dq/dt] (2 N each; only the
    angles are read). Outputs ``measured_drive_state`` and ``measured_gear_state``
    [reading, velocity] (2 N each).

    **Readings.** Discrete, period P = ``period_s``: on tick j each angle x_j is read as
    r_j = Q(x_j + sigma n_j), Q the quantiser of :func:`quantise` (resolution 2 pi / 2^bits,
    0: none), n_j white unit Gaussian noise, one stream per arm (``numpy.random
    .default_rng(seed)``, 2 N_arm numbers a tick: the drive side's, then the gear side's), the
    same whatever bank it runs in and whatever the simulation step; sigma is ``noise_rad`` on
    the drive side, ``gear_noise_rad`` on the gear side. The reading is held until the next
    tick.

    **Velocity.** Only from the readings: what a discrete plant of step h = 2 ``lead_s`` holds
    as its velocity at the tick -- the backward difference over its last step -- of a
    quadratic fitted to the last readings, through a first-order low-pass of time constant tau
    (exact discretisation),

        u_j = a_j u_wide + (1 - a_j) u_narrow,    v_j = b v_{j-1} + (1 - b) u_j,
        b = exp(-P / tau)  (tau = 0: b = 0),

    u_narrow of the quadratic through the last three readings, u_wide of the least-squares one
    through the last five (P = 40 ms over a 10 ms plant: standard deviations 2.26 and
    1.05 s / P for readings of variance s^2, truncation errors on a cubic 1 : 5.5), blended
    per joint to the least expected squared error from the readings' noise
    model (:func:`~dmp_drake.online.stencils.min_mse_blend`): noise-free readings take the
    narrow fit, noisy ones of a smooth motion the wide one. Both are exact for a quadratic
    angle, so neither has the lag (P - h) / 2 of the bare difference (r_j - r_{j-1}) / P, which
    the goal-change feed-forward would read when it plans from the link's state. The readings
    before the first are taken equal to it (at rest); the low-pass lowers the noise further at
    the price of the lag tau.

    **When.** Tick j reads the angles of the instant j P: the sample is taken ``lead_s`` before
    it (at j P - lead_s, and at initialisation for j = 0). A discrete plant of step h holds the
    state of instant j P from half a step before it (``lead_s`` = h / 2, strictly between the
    plant's ticks), so systems sampling at j P -- the estimators -- read that instant's
    readings; with ``lead_s`` = 0 they would read the previous tick's.

    Context parameters: ``resolution_rad`` and ``noise_rad`` (per side: drive, gear),
    ``velocity_time_constant_s`` and ``seeds`` (per arm), set by :meth:`set_sensor`.
    """

    def __init__(self, *, n_joints: int, n_arms: int = 1, period_s: float, lead_s: float = 0.0,
                 resolution_rad: float = 0.0, noise_rad: float = 0.0,
                 gear_noise_rad: float = 0.0, velocity_time_constant_s: float = 0.0,
                 gear: bool = True):
        super().__init__()
        self.n_joints, self.n_arms, self.period_s = int(n_joints), int(n_arms), float(period_s)
        self.lead_s, self.gear = float(lead_s), bool(gear)
        if not self.period_s > 0 or not 0 <= self.lead_s < self.period_s:
            raise ValueError(f"encoder period {period_s} s and lead {lead_s} s: need "
                             "0 <= lead < period")
        self.sides = 2 if self.gear else 1
        N = self.n_joints * self.n_arms
        self.resolution_parameter = self.DeclareNumericParameter(BasicVector(
            np.full(self.sides, float(resolution_rad))))
        self.noise_parameter = self.DeclareNumericParameter(BasicVector(
            np.array([noise_rad, gear_noise_rad][:self.sides], dtype=float)))
        self.time_constant_parameter = self.DeclareNumericParameter(BasicVector(
            [float(velocity_time_constant_s)]))
        self.seeds_parameter = self.DeclareNumericParameter(
            BasicVector(np.arange(self.n_arms, dtype=float)))
        self.drive_input = self.DeclareVectorInputPort("drive_state", 2 * N)
        self.gear_input = self.DeclareVectorInputPort("gear_state", 2 * N) if self.gear else None
        self._table = self.DeclareCacheEntry(
            "the arms' noise streams and the part of them drawn so far",
            ValueProducer(allocate=lambda: AbstractValue.Make(()), calc=self._calc_streams),
            prerequisites_of_calc={self.all_parameters_ticket()})
        # the two fits' weights on the readings j - 4 .. j, and their truncation errors
        P, step = self.period_s, 2 * self.lead_s / self.period_s
        self.narrow_weights, self.wide_weights = np.zeros(HISTORY), np.zeros(HISTORY)
        self.narrow_weights[-3:] = fit_step_difference_weights([-2, -1, 0], 2, step) / P
        self.wide_weights[:] = fit_step_difference_weights(np.arange(1 - HISTORY, 1), 2,
                                                           step) / P
        times = P * np.arange(1 - HISTORY, 1)
        self.narrow_error, self.wide_error = (
            truncation_coefficient(times, w, 2 * self.lead_s, 3)
            for w in (self.narrow_weights, self.wide_weights))
        # state: per side [readings (N), velocities (N), the HISTORY - 2 readings before them
        # (N each, the latest first)]
        self.DeclareDiscreteState(HISTORY * N * self.sides)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialise)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period_s, self.period_s - self.lead_s,
                                                self._tick)
        self.drive_output = self.DeclareVectorOutputPort(
            "measured_drive_state", 2 * N, lambda c, o: o.SetFromVector(self._side(c, 0)),
            prerequisites_of_calc={self.xd_ticket()})
        self.gear_output = None if not self.gear else self.DeclareVectorOutputPort(
            "measured_gear_state", 2 * N, lambda c, o: o.SetFromVector(self._side(c, 1)),
            prerequisites_of_calc={self.xd_ticket()})

    def set_sensor(self, context, *, resolution_rad=None, noise_rad=None,
                   velocity_time_constant_s=None, seeds=None) -> None:
        """Set the encoders' parameters in this system's ``context`` (None: unchanged);
        ``resolution_rad`` and ``noise_rad``: one number, or one per side (drive, gear)."""
        for value, parameter, size in ((resolution_rad, self.resolution_parameter, self.sides),
                                       (noise_rad, self.noise_parameter, self.sides),
                                       (velocity_time_constant_s, self.time_constant_parameter,
                                        1),
                                       (seeds, self.seeds_parameter, self.n_arms)):
            if value is None:
                continue
            v = np.broadcast_to(np.asarray(value, dtype=float), (size,))
            if not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"encoder parameters must be finite and >= 0, got {v.tolist()}")
            context.get_mutable_numeric_parameter(parameter).SetFromVector(v)

    def _side(self, context, side: int) -> np.ndarray:
        N = self.n_joints * self.n_arms
        size = HISTORY * N
        return context.get_discrete_state(0).get_value()[size * side:size * side + 2 * N]

    def _calc_streams(self, context, value) -> None:
        seeds = context.get_numeric_parameter(self.seeds_parameter).get_value()
        value.set_value({"rngs": [np.random.default_rng(int(s)) for s in seeds],
                         "table": np.zeros((0, self.sides, self.n_arms * self.n_joints))})

    def _noise(self, context, tick: int) -> np.ndarray:
        """Unit-variance noise (sides, N) of every angle on ``tick`` (drawn in order, in
        chunks)."""
        streams = self._table.Eval(context)
        table = streams["table"]
        if tick >= len(table):
            chunk = max(256, tick + 1 - len(table))
            n, S = self.n_joints, self.sides
            new = np.concatenate([g.normal(0.0, 1.0, (chunk, S, n)) for g in streams["rngs"]],
                                 axis=2)
            table = streams["table"] = np.concatenate([table, new])
        return table[tick]

    def _read(self, context, tick: int) -> np.ndarray:
        """(sides, N) readings of the inputs' angles on ``tick``."""
        N = self.n_joints * self.n_arms
        p = context.get_numeric_parameter
        resolution = p(self.resolution_parameter).get_value()
        sigma = p(self.noise_parameter).get_value()
        ports = (self.drive_input, self.gear_input)[:self.sides]
        noise = self._noise(context, tick)
        return np.stack([quantise(port.Eval(context)[:N] + sigma[s] * noise[s], resolution[s])
                         for s, port in enumerate(ports)])

    def _initialise(self, context, discrete_state):
        r = self._read(context, 0)
        discrete_state.get_mutable_vector(0).SetFromVector(
            np.stack([r, np.zeros_like(r)] + [r] * (HISTORY - 2), axis=1).ravel())

    def _tick(self, context, discrete_state):
        tick = int(round((context.get_time() + self.lead_s) / self.period_s))
        N = self.n_joints * self.n_arms
        old = context.get_discrete_state(0).get_value().reshape(self.sides, HISTORY, N)
        r = self._read(context, tick)
        p = context.get_numeric_parameter
        tau = p(self.time_constant_parameter).get_value()[0]
        a = np.exp(-self.period_s / tau) if tau > 0 else 0.0
        # the readings j - 4 .. j, oldest first, per side
        window = np.concatenate([old[:, HISTORY - 1:1:-1], old[:, :1], r[:, None]], axis=1)
        variance = p(self.resolution_parameter).get_value() ** 2 / 12 + \
            p(self.noise_parameter).get_value() ** 2
        fit, _ = min_mse_blend(self.wide_weights @ window, self.narrow_weights @ window,
                               self.wide_weights, self.narrow_weights, self.wide_error,
                               self.narrow_error, variance[:, None])
        velocity = a * old[:, 1] + (1.0 - a) * fit
        discrete_state.get_mutable_vector(0).SetFromVector(np.concatenate(
            [r[:, None], velocity[:, None], window[:, -2:0:-1]], axis=1).ravel())
