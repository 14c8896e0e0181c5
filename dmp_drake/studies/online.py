"""Many rollouts with goal and load as signals: the load hidden, goals switched, the plant
identified (``reproduce --unknown-load / --adapt``, the measurements of docs/online.md), read
through the plant's exact state or through joint encoders (docs/sensors.md).

Every rollout runs on the engine's online bank: a :class:`~dmp_drake.controller.DmpController`
mixes f2 inside the Diagram for each arm's goal and load; with ``unknown_load`` nothing the
controller reads depends on the plant's true load (the mixing takes the estimate, clamped to
the trained loads, which starts at a prior -- default the middle of the trained loads -- and is
refined from the springs while the arm moves). The engine's Richardson pair (h, 2h) runs the
whole closed loop twice; positions and estimates are both extrapolated.
"""

from __future__ import annotations

import numpy as np

from ..arm.model import ArmModel
from ..checks import finite, number_in, seed as check_seed
from ..errors import UsageError
from ..io.files import json_float
from ..online.options import (DEFAULT_ESTIMATOR_PERIOD_S, MAX_ENCODER_BITS, MIN_ENCODER_BITS,
                              Encoder, GoalChanges, LoadEstimation, OnlineOptions,
                              SelfCalibration)
from ..sim.engine import Batch, Outcome
from ..sim.parallel import ParallelEngine, check_workers
from .checks import check_goal, check_load, check_plant, check_weights, seeds

MAX_ENCODER_NOISE_RAD = 0.1
MAX_HOLD_S = 3600.0


def online_options(weights, *, unknown_load: bool = False, adapt: bool = False,
                   encoder_noise_rad: float = 0.0, encoder_bits: int | None = None,
                   extrapolate: bool = False, feedforward: bool = True,
                   period_s: float = DEFAULT_ESTIMATOR_PERIOD_S) -> OnlineOptions:
    """The online bank for trained ``weights``: the load estimated if ``unknown_load``, the
    plant identified if ``adapt``; with ``encoder_bits`` or ``encoder_noise_rad`` the
    controller reads joint encoders -- both angles of each joint quantised to that many bits
    per turn, the drive side's with Gaussian noise of that standard deviation, velocities from
    the readings (``Encoder``) -- else the plant's exact state; ``feedforward``: a goal change
    is followed by the planned gear command (False: the DMP alone); ``period_s``: the
    estimator's, identifier's and encoders' period."""
    return OnlineOptions.from_weights(
        weights, load_estimation=LoadEstimation(period_s=period_s) if unknown_load else None,
        self_calibration=SelfCalibration(period_s=period_s) if adapt else None,
        encoder=Encoder(noise_rad=encoder_noise_rad, bits=encoder_bits, period_s=period_s),
        goals=GoalChanges(feedforward=feedforward), extrapolate=extrapolate)


def check_encoder_bits(bits) -> int | None:
    """None, or a whole number of bits per turn in the range an encoder model takes."""
    if bits is None:
        return None
    if isinstance(bits, bool) or not isinstance(bits, (int, np.integer)) or \
            not MIN_ENCODER_BITS <= bits <= MAX_ENCODER_BITS:
        raise UsageError(f"encoder bits must be a whole number in [{MIN_ENCODER_BITS}, "
                         f"{MAX_ENCODER_BITS}], got {bits!r}")
    return int(bits)


def check_online(arm, weights, *, hold_s, encoder_noise_rad, seed, unknown_load, adapt,
                 load_prior_kg, encoder_bits=None, switching: bool = False
                 ) -> tuple[float, float]:
    """(hold, noise), checked with everything an online study checks up front (encoders
    need a part of the controller that reads them: the load estimator, the identifier, or
    the feed-forward of a goal ``switching``)."""
    check_weights(arm, weights)
    hold = number_in(hold_s, "hold", 0.0, MAX_HOLD_S, " s")
    noise = number_in(encoder_noise_rad, "encoder noise", 0.0, MAX_ENCODER_NOISE_RAD, " rad")
    bits = check_encoder_bits(encoder_bits)
    check_seed(seed)
    if not unknown_load and load_prior_kg is not None:
        raise UsageError("a load prior needs the unknown-load estimator (unknown_load=True)")
    if (noise > 0 or bits is not None) and not (unknown_load or adapt or switching):
        raise UsageError("encoders need a part of the controller that reads them: the "
                         "unknown-load estimator, self-calibration (adapt) or a goal switch")
    return hold, noise


def _switches(arm, weights, goals, switch_goals_m, switch_at_s, hold, extrapolate):
    if (switch_goals_m is None) != (switch_at_s is None):
        raise UsageError("a goal switch needs both the new goals and the switch time(s)")
    if switch_goals_m is None:
        return None, None
    switch = np.broadcast_to(finite(switch_goals_m, "switch goals"), goals.shape).copy()
    for g in np.unique(switch, axis=0):
        check_goal(arm, weights.grid, g, extrapolate=extrapolate, what="switch goal")
    at = np.broadcast_to(finite(switch_at_s, "switch time"), (len(goals),)).copy()
    T = weights.config.duration_s
    if np.any(at < 0) or np.any(at >= T + hold):
        raise UsageError(f"switch times must lie in [0, {T + hold:g}) s (before the end of the "
                         f"hold), got {np.unique(at).tolist()}")
    return switch, at


def evaluate_online(arm: ArmModel, weights, goals, loads, *, unknown_load: bool = True,
                    adapt: bool = False, encoder_noise_rad: float = 0.0,
                    encoder_bits: int | None = None, load_prior_kg=None,
                    switch_goals_m=None, switch_at_s=None, plant: ArmModel | None = None,
                    hold_s: float = 1.0, seed: int = 0, extrapolate: bool = False,
                    workers: int | None = None, feedforward: bool = True,
                    period_s: float = DEFAULT_ESTIMATOR_PERIOD_S) -> Outcome:
    """Rollouts to ``goals`` (B, d) m with the plants' true ``loads`` (B,) kg, f2 mixed inside
    the Diagram; banks over worker processes.

    ``unknown_load``: the mixing takes the load estimate (the Outcome then has
    ``load_estimate_kg`` at T, ``load_estimate_hold_kg`` at T + hold and ``load_variance_kg2``),
    starting from ``load_prior_kg`` (per rollout; default the middle of the trained loads);
    False mixes the true load inside the Diagram. ``adapt``: the plant's m, k and c identified
    online and the last quarter of each movement planned with them (the Outcome also has
    ``stiffness_estimate`` and ``damping_estimate`` (B, n) at T + hold). A goal switch:
    ``switch_goals_m`` (B, d) at ``switch_at_s`` (B,); errors are then to the new goals.
    ``plant``: the simulated arm (``arm.with_plant_scales``); the controller keeps ``arm``.
    ``encoder_bits``, ``encoder_noise_rad``: the encoders the controller reads (see
    :func:`online_options`); rollout i's encoder noise has seed ``seed * 10^6 + i``, whatever
    the bank or worker.
    ``feedforward`` and ``period_s``: see :func:`online_options`."""
    hold, noise = check_online(arm, weights, hold_s=hold_s, encoder_noise_rad=encoder_noise_rad,
                               seed=seed, unknown_load=unknown_load, adapt=adapt,
                               load_prior_kg=load_prior_kg, encoder_bits=encoder_bits,
                               switching=feedforward and switch_at_s is not None)
    check_workers(workers)
    plant = check_plant(arm, plant)
    goals = finite(goals, "goals")
    if goals.ndim != 2 or goals.shape[1] != arm.goal_dims or len(goals) == 0:
        raise UsageError(f"goals must be a non-empty (B, {arm.goal_dims}) array, got shape "
                         f"{goals.shape}")
    b = len(goals)
    loads = np.broadcast_to(finite(loads, "loads"), (b,)).copy()
    for g in np.unique(goals, axis=0):
        check_goal(arm, weights.grid, g, extrapolate=extrapolate)
    for m in np.unique(loads):
        check_load(weights.grid, m, extrapolate=extrapolate)
    prior = None
    if load_prior_kg is not None:
        prior = np.broadcast_to(finite(load_prior_kg, "load prior"), (b,)).copy()
        if np.any(prior <= 0):
            raise UsageError("load priors must be > 0 kg")
    switch, at = _switches(arm, weights, goals, switch_goals_m, switch_at_s, hold, extrapolate)
    batch = Batch(goals, loads, weights.f1, np.zeros((b,) + weights.f2.shape[1:]),
                  switch_goals_m=switch, switch_at_s=at, load_prior_kg=prior,
                  seeds=seeds(seed, b))
    options = online_options(weights, unknown_load=unknown_load, adapt=adapt,
                             encoder_noise_rad=noise, encoder_bits=encoder_bits,
                             extrapolate=extrapolate,
                             feedforward=feedforward, period_s=period_s)
    with ParallelEngine(workers=workers, arm=arm, config=weights.config, hold_s=hold,
                        online=options, plant=plant) as engine:
        return engine.run(batch)


def summarise_online(loads, out: Outcome) -> dict:
    """What ``reproduce --unknown-load`` adds to its summary (strict-JSON-able)."""
    est = out.load_estimate_kg
    loads = np.asarray(loads)
    return dict(
        max_load_estimate_error_kg=None if est is None else json_float(
            np.max(np.abs(est - loads))),
        max_load_estimate_hold_error_kg=None if est is None else json_float(
            np.max(np.abs(out.load_estimate_hold_kg - loads))))
