"""The builder: CanonicalSystem -> DmpSystem (+ Mixer) -> compliant arm(s), and ``simulate``.

One Diagram can hold a *bank* of ``n_arms`` independent arms, driven by one 2 n_arms-DOF DMP
(rows 2i, 2i+1 drive arm i) that shares one phase. A single rollout is a bank of one. The arms
never touch each other, so every arm of a bank evolves exactly as it would alone.

Series elasticity (SPEC section 2): the gear follows the DMP exactly (an ideal position source:
q = y, dq/dt = dy/dt). The torque on the drive side is tau = k (q - theta) + c (dq/dt - dtheta/dt).
The model file gives Drake the drive-side half as its own force elements (a RevoluteSpring
-k theta and joint damping -c dtheta/dt, the latter implicit in SAP, which is what makes this
stiff system, c / rotor inertia = 6000 1/s, cheap to step). The gear-side half, k q + c dq/dt,
reaches the actuators from a ``MatrixGain`` on the DMP's ``desired_state``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, MatrixGain

from .arm import JOINTS, LOAD_BODY, ARM_URL, ArmModel, load_arm_model, make_parser
from .config import DmpConfig
from .systems import CanonicalSystem, DmpSystem, Mixer

#: Step of the discrete plant and the DMP used by the rollout engine (which pairs it with a run
#: at twice the step, see engine.py). Chosen by the accuracy study in tests/test_engine.py and
#: tests/test_reproduce.py: terminal end effector within 0.25 mm of a fine continuous run.
DEFAULT_TIME_STEP_S = 0.01


@dataclass
class RolloutLog:
    """Sampled trajectories of every arm of a bank: arrays (n_samples, n_arms, 2)."""

    t: np.ndarray
    gear: np.ndarray
    gear_velocity: np.ndarray
    drive: np.ndarray
    drive_velocity: np.ndarray

    def index_at(self, t_s: float) -> int:
        """Index of the sample at ``t_s`` (which must lie on the sample grid)."""
        i = int(np.argmin(np.abs(self.t - t_s)))
        if abs(self.t[i] - t_s) > 1e-9:
            raise ValueError(f"no sample at t = {t_s} s (log covers {self.t[0]}..{self.t[-1]} s)")
        return i

    def drive_at(self, t_s: float) -> np.ndarray:
        """Drive-side angles (n_arms, 2) at ``t_s``, linear between samples."""
        if not self.t[0] - 1e-9 <= t_s <= self.t[-1] + 1e-9:
            raise ValueError(f"t = {t_s} s is outside the log ({self.t[0]}..{self.t[-1]} s)")
        i = int(np.clip(np.searchsorted(self.t, t_s) - 1, 0, self.t.size - 2))
        a = (t_s - self.t[i]) / (self.t[i + 1] - self.t[i])
        return (1 - a) * self.drive[i] + a * self.drive[i + 1]

    def extrapolated_with(self, coarse: "RolloutLog") -> "RolloutLog":
        """Richardson extrapolation 2 x(h) - x(2h) on the coarse log's sample times.

        ``self`` is a run at step h, ``coarse`` the same rollouts at 2h. The discrete plant is
        first order in the step, so the combination cancels the leading error term.
        """
        fine = RolloutLog(self.t[::2], *(a[::2] for a in (self.gear, self.gear_velocity,
                                                          self.drive, self.drive_velocity)))
        n = min(fine.t.size, coarse.t.size)
        if not np.allclose(fine.t[:n], coarse.t[:n], atol=1e-9):
            raise ValueError("Richardson pair: sample times of the two runs do not align")
        return RolloutLog(coarse.t[:n].copy(), *(2 * f[:n] - c[:n] for f, c in zip(
            (fine.gear, fine.gear_velocity, fine.drive, fine.drive_velocity),
            (coarse.gear, coarse.gear_velocity, coarse.drive, coarse.drive_velocity))))


@dataclass
class RolloutDiagram:
    """A built Diagram plus the handles needed to run rollouts on it (see ``build_diagram``)."""

    diagram: object
    plant: object
    canonical: CanonicalSystem
    dmp: DmpSystem
    mixer: Mixer
    instances: list
    gear_logger: object
    drive_logger: object
    n_arms: int
    time_step: float | None
    config: DmpConfig
    arm: ArmModel
    simulator: Simulator | None = None
    _order: np.ndarray = field(default=None, repr=False)  # plant q index of (arm, joint)
    _loads: list = field(default=None, repr=False)  # the load body of each arm

    def __post_init__(self):
        self.simulator = Simulator(self.diagram)
        if self.time_step is None:
            # Continuous reference runs: an error-controlled implicit integrator copes with the
            # stiff joint damping; accuracy is set by the caller (see ``set_accuracy``).
            ResetIntegratorFromFlags(self.simulator, "radau3", 0.01)
        order = []
        for inst in self.instances:
            order.append([self.plant.GetJointByName(n, inst).position_start() for n in JOINTS])
        self._order = np.array(order)
        self._loads = [self.plant.GetBodyByName(LOAD_BODY, inst) for inst in self.instances]

    def set_accuracy(self, accuracy: float, integrator: str = "radau3") -> None:
        ResetIntegratorFromFlags(self.simulator, integrator, 0.01)
        self.simulator.get_mutable_integrator().set_target_accuracy(accuracy)

    def run(self, *, goals_rad, loads_kg, f1_weights, f2_weights, duration_s: float,
            simulator: Simulator | None = None) -> RolloutLog:
        """One rollout of every arm of the bank, from the hanging start at rest.

        goals_rad (n_arms, 2) gear-side DMP goals; loads_kg (n_arms,); f1_weights
        (n_arms, 2, N); f2_weights (n_arms, 2, M) -- the (already mixed) f2 of each arm.
        ``simulator``: another Simulator of this Diagram (default: the one built with it).
        """
        n = self.n_arms
        sim = self.simulator if simulator is None else simulator
        root = sim.get_mutable_context()
        root.SetTime(0.0)
        start = np.tile(self.arm.start_rad, n)
        dmp_ctx = self.dmp.GetMyMutableContextFromRoot(root)
        self.dmp.set_goal(dmp_ctx, np.asarray(goals_rad, dtype=float).reshape(2 * n))
        self.dmp.set_start(dmp_ctx, start)
        self.dmp.set_weights(dmp_ctx, np.asarray(f1_weights, dtype=float).reshape(2 * n, -1))
        mix_ctx = self.mixer.GetMyMutableContextFromRoot(root)
        self.mixer.set_node_weights(mix_ctx, np.asarray(f2_weights, dtype=float).reshape(1, 2 * n, -1))
        self.mixer.set_coefficients(mix_ctx, [1.0])
        plant_ctx = self.plant.GetMyMutableContextFromRoot(root)
        loads = np.broadcast_to(np.asarray(loads_kg, dtype=float), (n,))
        for body, m in zip(self._loads, loads):
            body.SetMass(plant_ctx, float(m))
        q0 = np.empty(self.plant.num_positions())
        q0[self._order.ravel()] = start
        self.plant.SetPositions(plant_ctx, q0)
        self.plant.SetVelocities(plant_ctx, np.zeros(self.plant.num_velocities()))
        for logger in (self.gear_logger, self.drive_logger):
            logger.FindMutableLog(root).Clear()
        sim.Initialize()
        sim.AdvanceTo(duration_s)
        return self._read_logs(root)

    def _read_logs(self, root) -> RolloutLog:
        n = self.n_arms
        gear = self.gear_logger.FindLog(root)
        drive = self.drive_logger.FindLog(root)
        g, d = gear.data().T, drive.data().T
        nq = self.plant.num_positions()
        idx = self._order.ravel()
        return RolloutLog(
            t=drive.sample_times().copy(),
            gear=g[:, :2 * n].reshape(-1, n, 2),
            gear_velocity=g[:, 2 * n:].reshape(-1, n, 2),
            drive=d[:, idx].reshape(-1, n, 2),
            drive_velocity=d[:, nq + idx].reshape(-1, n, 2),
        )


def build_diagram(n_arms: int = 1, *, config: DmpConfig = DmpConfig(),
                  time_step: float | None = DEFAULT_TIME_STEP_S, meshcat=None,
                  log_period_s: float | None = None,
                  enforce_joint_limits: bool = False) -> RolloutDiagram:
    """Build CanonicalSystem -> DmpSystem (+ Mixer) -> ``n_arms`` compliant arms.

    ``time_step=None`` gives a continuous plant and continuous DMP states (reference runs);
    a number gives a discrete SAP plant and discrete DMP updates of the same period.
    The Mixer holds one node: ``RolloutDiagram.run`` takes each arm's f2 already mixed (the
    mixture of K nodes is the f2 of the mixed weights; a K-node Mixer is wired by hand in
    ``notebooks/compose_dmp.ipynb``). ``meshcat`` adds a MeshcatVisualizer. Gear and drive states are logged every
    ``log_period_s`` (default: the time step, or 5 ms for continuous runs).

    Joint limits are declared in the model file but, by default, *not* enforced by the plant:
    Drake enforces them only in discrete mode, so enforcing them would make discrete and
    continuous runs differ, and a hard stop would hide what evaluation must report (the largest
    drive-side violation). The learner penalises violations instead (SPEC section 2).
    """
    arm = load_arm_model()
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(plant_config(time_step), builder)
    instances = add_compliant_arms(plant, n_arms, enforce_joint_limits=enforce_joint_limits)
    plant.Finalize()

    n = 2 * n_arms
    f1_c, f1_h = config.f1_basis()
    f2_c, f2_h = config.f2_basis()
    start = np.tile(arm.start_rad, n_arms)
    canonical = builder.AddNamedSystem("canonical", CanonicalSystem(
        tau=config.tau, alpha_x=config.alpha_x, time_step=time_step))
    dmp = builder.AddNamedSystem("dmp", DmpSystem(
        start=start, goal=start, tau=config.tau, alpha_z=config.alpha_z, beta_z=config.beta_z,
        centers=f1_c, widths=f1_h, time_step=time_step))
    mixer = builder.AddNamedSystem("mixer", Mixer(node_weights=np.zeros((1, n, f2_c.size)),
                                                  centers=f2_c, widths=f2_h))
    builder.Connect(canonical.phase_output, dmp.phase_input)
    builder.Connect(canonical.phase_output, mixer.phase_input)
    builder.Connect(mixer.f2_output, dmp.f2_input)
    connect_gear_side(builder, plant, instances, dmp.desired_state_output)

    period = log_period_s or time_step or 0.005
    gear_logger = LogVectorOutput(dmp.desired_state_output, builder, period)
    gear_logger.set_name("gear_logger")
    drive_logger = LogVectorOutput(plant.get_state_output_port(), builder, period)
    drive_logger.set_name("drive_logger")
    if meshcat is not None:
        from pydrake.visualization import AddDefaultVisualization
        AddDefaultVisualization(builder, meshcat)
    diagram = builder.Build()
    diagram.set_name(f"dmp_drake_{n_arms}_arms")
    return RolloutDiagram(diagram=diagram, plant=plant, canonical=canonical, dmp=dmp, mixer=mixer,
                          instances=instances, gear_logger=gear_logger, drive_logger=drive_logger,
                          n_arms=n_arms, time_step=time_step, config=config, arm=arm)


def plant_config(time_step: float | None) -> MultibodyPlantConfig:
    """The plant settings dmp_drake uses: continuous (None) or discrete SAP at ``time_step``."""
    return MultibodyPlantConfig(time_step=0.0 if time_step is None else time_step,
                                discrete_contact_approximation="sap",
                                # outputs follow the state (no sampled copy): 25 % faster here
                                use_sampled_output_ports=False)


def add_compliant_arms(plant, n_arms: int = 1, *, enforce_joint_limits: bool = False) -> list:
    """Parse ``n_arms`` copies of ``package://dmp_drake/arm.sdf`` into ``plant`` (not finalised).

    Sets gravity to -y. Returns the model instances (named ``arm0``... when n_arms > 1).
    """
    if n_arms < 1:
        raise ValueError(f"n_arms must be >= 1, got {n_arms}")
    arm = load_arm_model()
    plant.mutable_gravity_field().set_gravity_vector([0.0, -arm.gravity_m_s2, 0.0])
    instances = [make_parser(plant, f"arm{i}" if n_arms > 1 else "").AddModelsFromUrl(ARM_URL)[0]
                 for i in range(n_arms)]
    if not enforce_joint_limits:
        for inst in instances:
            for name in JOINTS:
                plant.GetJointByName(name, inst).set_position_limits([-np.inf], [np.inf])
    return instances


def connect_gear_side(builder, plant, instances, gear_state_port):
    """Close the series elasticity: actuation = k q + c dq/dt per joint, from [q, dq/dt].

    ``gear_state_port`` is a DMP's ``desired_state`` (2 DOFs per arm, arm-major); the drive-side
    half, -k theta - c dtheta/dt, is already in the model (RevoluteSpring + joint damping).
    """
    arm = load_arm_model()
    n = 2 * len(instances)
    gain = np.zeros((plant.num_actuators(), 2 * n))
    for i, inst in enumerate(instances):
        for j, name in enumerate(JOINTS):
            row = plant.GetJointActuatorByName(name, inst).input_start()
            gain[row, 2 * i + j] = arm.stiffness[j]
            gain[row, n + 2 * i + j] = arm.damping[j]
    spring = builder.AddNamedSystem("series_elasticity_gear_side", MatrixGain(gain))
    builder.Connect(gear_state_port, spring.get_input_port())
    builder.Connect(spring.get_output_port(), plant.get_actuation_input_port())
