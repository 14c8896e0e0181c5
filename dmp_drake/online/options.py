"""What an online controller holds, one typed option object per concern.

* :class:`NodeWeights` -- the trained f2 of every grid node, mixed inside the Diagram;
* :class:`LoadEstimation` -- the load hidden from the controller, estimated from the springs;
* :class:`SelfCalibration` -- the load, springs and dampers identified online, the rest of
  each movement planned with them;
* :class:`GoalChanges` -- goals that may switch while the arm moves, and what follows them;
* :class:`Encoder` -- the joint encoders the online parts read;
* :class:`TorqueProbe` -- a known torque on the links (stiffness measurements).

:class:`OnlineOptions` gathers them for the rollout engine. All are frozen values: they
compare by value and pickle to worker processes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.grid import NodeGrid

#: Period of the load estimator, the identifier and the encoder model: a multiple of both
#: steps of the engine's Richardson pair (10 and 20 ms) whose ticks Drake puts exactly on
#: theirs, so both runs sample the arm at the same instants, on the plant's ticks.
DEFAULT_ESTIMATOR_PERIOD_S = 0.04

#: Prior variance of the identifier's m when the load is known (it pins m at the load).
KNOWN_LOAD_VARIANCE_KG2 = 1e-12

#: Time constant of the DMP's goal filter when the goal is a signal (see ``DmpSystem``).
DEFAULT_GOAL_TIME_CONSTANT_S = 0.03

#: GoalChangeFeedforward's period in continuous Diagrams (discrete ones use their step).
DEFAULT_FEEDFORWARD_PERIOD_S = 0.005


@dataclass(frozen=True, eq=False)
class NodeWeights:
    """The trained f2 of every node of ``grid``: ``f2`` (K, n_joints, M), read-only."""

    grid: NodeGrid
    f2: np.ndarray

    def __post_init__(self):
        f2 = np.array(self.f2, dtype=float)
        if f2.ndim != 3 or f2.shape[0] != self.grid.n_nodes:
            raise ValueError(f"node f2 weights must be ({self.grid.n_nodes}, n_joints, M), got "
                             f"{f2.shape}")
        f2.setflags(write=False)
        object.__setattr__(self, "f2", f2)

    @classmethod
    def from_weights(cls, weights) -> "NodeWeights":
        """The nodes of trained weights (``dmp_drake.learning.weights.TrainedWeights``)."""
        return cls(weights.grid, weights.f2)

    def __eq__(self, other) -> bool:
        return (isinstance(other, NodeWeights) and self.grid == other.grid
                and self.f2.shape == other.f2.shape and np.array_equal(self.f2, other.f2))

    def __hash__(self) -> int:
        return hash((self.grid, self.f2.shape, self.f2.tobytes()))


@dataclass(frozen=True)
class LoadEstimation:
    """The load hidden from the controller: a ``LoadEstimator`` sampling every ``period_s``
    (equation errors of ``sigma`` N m s), its data from ``ignore_before_s`` on; it stops at
    the movement's end T unless ``freeze_at_end`` is False (a push in the hold would be taken
    for load and stiffen the joint)."""

    period_s: float = DEFAULT_ESTIMATOR_PERIOD_S
    sigma: float = 1e-3
    ignore_before_s: float = 0.0
    freeze_at_end: bool = True


@dataclass(frozen=True)
class SelfCalibration:
    """A ``PlantIdentifier`` of (m, k, c) beside the load estimate; from ``replan_fraction``
    of T, ``GoalChangeFeedforward`` plans the rest of the movement with the identified plant.

    With the load known, the load pins m and k, c are identifiable absolutely; hidden, only
    k / m and c / m are (docs/self_calibration.md). ``k_rel_std`` picks the scale the data
    leave open, ``load_std_kg`` is the weak prior on m; with the load known the data fix k
    and c themselves, and the springs' prior is the wide ``known_load_k_rel_std`` (a tight
    one would hold k near the model's against them). The identifier stops at
    ``identify_until_s`` (None: T; a push in the hold is not learnt as a model change)."""

    period_s: float = DEFAULT_ESTIMATOR_PERIOD_S
    sigma: float = 1e-3
    ignore_before_s: float = 0.0
    k_rel_std: float = 0.02
    c_rel_std: float = 0.3
    known_load_k_rel_std: float = 0.5
    load_std_kg: float = 1.0
    identify_until_s: float | None = None
    #: 0.5 T gave 0.52 / 0.072 mm at T / T + 1 s on the exact plant, 0.75 T 0.079 / 0.008 mm
    #: (load hidden, every 3rd of the 1,430 rollouts)
    replan_fraction: float = 0.75


@dataclass(frozen=True)
class GoalChanges:
    """Goals as signals: ``switching`` (a goal may change during a rollout; False keeps each
    rollout's goal constant, a faster Diagram), the DMP's goal filter ``time_constant_s``,
    and ``feedforward``: after a change the gear follows ``GoalChangeFeedforward``'s plan
    (False: the DMP alone)."""

    switching: bool = True
    time_constant_s: float | None = DEFAULT_GOAL_TIME_CONSTANT_S
    feedforward: bool = True


#: Time constant of the encoders' velocity low-pass (see ``Encoders``).
DEFAULT_VELOCITY_TIME_CONSTANT_S = 0.0

#: Encoder resolutions a sensor model takes, in bits per turn.
MIN_ENCODER_BITS, MAX_ENCODER_BITS = 10, 20


@dataclass(frozen=True)
class Encoder:
    """The joint encoders the online parts read, sampled every ``period_s``.

    Off (the default: no ``bits``, no noise) the online parts read the plant's exact state.
    On, an :class:`~dmp_drake.online.encoder.Encoders` model sits between the plant and the
    controller: each joint's drive-side (link) angle is read with white Gaussian noise
    ``noise_rad`` and its gear-side (motor) angle (``gear``) with ``gear_noise_rad``, both
    quantised to ``bits`` per turn (None: not quantised); velocities are fitted to the last
    readings without lag (a blend of two quadratic fits, see ``Encoders``) and pass a
    first-order low-pass of ``velocity_time_constant_s`` (0: none). The estimators then take
    only the readings, and weight them by this noise model (docs/sensors.md). ``gear=False``:
    the gear side is the controller's own command, read by no encoder."""

    noise_rad: float = 0.0
    period_s: float = DEFAULT_ESTIMATOR_PERIOD_S
    bits: int | None = None
    velocity_time_constant_s: float = DEFAULT_VELOCITY_TIME_CONSTANT_S
    gear: bool = True
    gear_noise_rad: float = 0.0

    def __post_init__(self):
        for noise in (self.noise_rad, self.gear_noise_rad):
            if not (np.isfinite(noise) and noise >= 0):
                raise ValueError(f"encoder noise must be a finite number >= 0, got {noise}")
        if self.bits is not None and (isinstance(self.bits, bool) or not isinstance(
                self.bits, (int, np.integer)) or not
                MIN_ENCODER_BITS <= self.bits <= MAX_ENCODER_BITS):
            raise ValueError(f"encoder bits must be an integer in [{MIN_ENCODER_BITS}, "
                             f"{MAX_ENCODER_BITS}], got {self.bits!r}")
        if not (np.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"encoder period must be > 0 s, got {self.period_s}")
        if not (np.isfinite(self.velocity_time_constant_s) and
                self.velocity_time_constant_s >= 0):
            raise ValueError("the velocity time constant must be a finite number >= 0 s, got "
                             f"{self.velocity_time_constant_s}")

    @property
    def on(self) -> bool:
        """Whether the controller reads encoders (else the plant's exact state)."""
        return self.bits is not None or self.noise_rad > 0 or self.gear_noise_rad > 0

    @property
    def resolution_rad(self) -> float:
        """One count, 2 pi / 2^bits (0 without quantisation)."""
        return 0.0 if self.bits is None else 2 * np.pi / 2 ** int(self.bits)

    @property
    def reading_variance_rad2(self) -> float:
        """Variance of one drive-side reading's error: noise^2 + resolution^2 / 12 (the
        quantisation error uniform over a count)."""
        return self.noise_rad ** 2 + self.resolution_rad ** 2 / 12

    @property
    def gear_reading_variance_rad2(self) -> float:
        """The same of a gear-side reading (0 without a gear encoder)."""
        return self.gear_noise_rad ** 2 + self.resolution_rad ** 2 / 12 if self.gear else 0.0


@dataclass(frozen=True)
class TorqueProbe:
    """A known torque ``torque_nm`` (per joint, N m) on every arm's links from ``at_s``."""

    torque_nm: tuple
    at_s: float


@dataclass(frozen=True)
class OnlineOptions:
    """What the rollout engine puts inside an online bank: f2 of every node mixed inside the
    Diagram for each arm's goal and load, and the optional parts above (None: absent)."""

    nodes: NodeWeights
    load_estimation: LoadEstimation | None = None
    self_calibration: SelfCalibration | None = None
    goals: GoalChanges = field(default_factory=GoalChanges)
    encoder: Encoder = field(default_factory=Encoder)
    probe: TorqueProbe | None = None
    extrapolate: bool = False

    @classmethod
    def from_weights(cls, weights, **kwargs) -> "OnlineOptions":
        """Options for trained weights (``dmp_drake.learning.weights.TrainedWeights``)."""
        return cls(nodes=NodeWeights.from_weights(weights), **kwargs)

    @property
    def grid(self) -> NodeGrid:
        return self.nodes.grid

    @property
    def estimates(self) -> bool:
        """Whether the controller reports estimates (of the load, and with self-calibration of
        k and c)."""
        return self.load_estimation is not None or self.self_calibration is not None
