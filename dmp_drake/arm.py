"""The passive compliant 2-DOF arm: model file, parsing, kinematics and statics.

The model file ``models/arm.sdf`` is the single source of the arm's physical constants. This
module parses it with Drake's ``Parser`` (package ``dmp_drake``) and reads the constants back
from the resulting plant, so the analytic kinematics below cannot drift from the model.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from pydrake.multibody.parsing import Parser

from .errors import DmpDrakeError
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ForceElementIndex, RevoluteSpring

#: Gravity along -y (SPEC section 2). A model file cannot carry it; the builder applies it.
GRAVITY_M_S2 = 9.81
JOINTS = ("joint1", "joint2")
LOAD_BODY = "load"
ARM_URL = "package://dmp_drake/arm.sdf"


class UnreachableGoalError(DmpDrakeError, ValueError):
    """The Cartesian target cannot be reached by the arm (too far, too close, or past a limit)."""


def models_dir() -> Path:
    """Directory holding ``package.xml``, ``arm.sdf`` and ``weights/``."""
    return Path(str(resources.files("dmp_drake.models")))


def make_parser(plant: MultibodyPlant, model_name_prefix: str = "") -> Parser:
    """A Parser that knows ``package://dmp_drake``."""
    parser = Parser(plant, model_name_prefix)
    parser.package_map().Add("dmp_drake", str(models_dir()))
    return parser


@dataclass(frozen=True)
class ArmModel:
    """Constants of the arm as Drake parsed them from the model file."""

    link1_m: float
    link2_m: float
    stiffness: tuple[float, float]  # k per joint, N m / rad
    damping: tuple[float, float]  # c per joint, N m s / rad
    lower_rad: tuple[float, float]
    upper_rad: tuple[float, float]
    rotor_inertia: tuple[float, float]  # kg m^2, reflected
    gravity_m_s2: float = GRAVITY_M_S2

    @property
    def start_rad(self) -> np.ndarray:
        """Hanging at rest: theta = q = (-pi/2, 0)."""
        return np.array([-np.pi / 2, 0.0])

    # -- kinematics ------------------------------------------------------------------------------
    def forward_kinematics(self, theta) -> np.ndarray:
        """End-effector position(s) (x, y) in m for drive-side angles theta (..., 2)."""
        theta = np.asarray(theta, dtype=float)
        t1, t12 = theta[..., 0], theta[..., 0] + theta[..., 1]
        return np.stack([self.link1_m * np.cos(t1) + self.link2_m * np.cos(t12),
                         self.link1_m * np.sin(t1) + self.link2_m * np.sin(t12)], axis=-1)

    def inverse_kinematics(self, goal_m) -> np.ndarray:
        """Joint angles reaching ``goal_m`` on the elbow-down branch, theta2 in [0, 3 pi/4].

        Raises :class:`UnreachableGoalError` for a target out of reach or past a joint limit.
        """
        x, y = (float(v) for v in np.asarray(goal_m, dtype=float).ravel()[:2])
        if not (np.isfinite(x) and np.isfinite(y)) or np.asarray(goal_m).size != 2:
            raise UnreachableGoalError(f"goal must be two finite numbers (x, y) in m, got {goal_m}")
        l1, l2 = self.link1_m, self.link2_m
        r = np.hypot(x, y)
        if r > l1 + l2 or r < abs(l1 - l2):
            raise UnreachableGoalError(
                f"goal ({x:.4f}, {y:.4f}) m is unreachable: its distance {r:.4f} m from joint 1 "
                f"is outside [{abs(l1 - l2):.3f}, {l1 + l2:.3f}] m")
        cos2 = np.clip((r * r - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1.0, 1.0)
        t2 = float(np.arccos(cos2))
        t1 = float(np.arctan2(y, x) - np.arctan2(l2 * np.sin(t2), l1 + l2 * np.cos(t2)))
        theta = np.array([t1, t2])
        self.check_limits(theta, what=f"goal ({x:.4f}, {y:.4f}) m")
        return theta

    def check_limits(self, theta, *, what: str) -> None:
        lo, hi = np.array(self.lower_rad), np.array(self.upper_rad)
        bad = (theta < lo - 1e-12) | (theta > hi + 1e-12)
        if np.any(bad):
            j = int(np.argmax(bad))
            raise UnreachableGoalError(
                f"{what} needs {JOINTS[j]} = {theta[j]:.4f} rad, outside its limits "
                f"[{lo[j]:.4f}, {hi[j]:.4f}] rad")

    def limit_violation_rad(self, theta) -> np.ndarray:
        """How far angles (..., 2) lie outside the joint limits (0 inside), per sample."""
        theta = np.asarray(theta, dtype=float)
        over = np.maximum(theta - np.array(self.upper_rad), np.array(self.lower_rad) - theta)
        return np.maximum(over, 0.0).max(axis=-1)

    # -- statics (massless segments, point load) --------------------------------------------------
    def gravity_torque(self, theta, load_kg: float) -> np.ndarray:
        """Torque G(theta) the springs must supply to hold a point load ``load_kg`` at rest.

        G1 = m g x_ee (the load's horizontal lever about joint 1), G2 = m g l2 cos(t1 + t2).
        """
        theta = np.asarray(theta, dtype=float)
        mg = load_kg * self.gravity_m_s2
        return mg * np.stack([self.forward_kinematics(theta)[..., 0],
                              self.link2_m * np.cos(theta[..., 0] + theta[..., 1])], axis=-1)

    def static_drive_angles(self, gear_rad, load_kg: float) -> np.ndarray:
        """Drive-side rest angles theta for a gear held at ``gear_rad``: k (q - theta) = G(theta)."""
        q = np.asarray(gear_rad, dtype=float)
        k = np.array(self.stiffness)
        theta = q.copy()
        for _ in range(50):  # Newton on r(theta) = k (q - theta) - G(theta)
            r = k * (q - theta) - self.gravity_torque(theta, load_kg)
            eps = 1e-7
            jac = np.empty((2, 2))
            for j in range(2):
                d = np.zeros(2)
                d[j] = eps
                jac[:, j] = (k * (q - theta - d) - self.gravity_torque(theta + d, load_kg) - r) / eps
            step = np.linalg.solve(jac, -r)
            theta = theta + step
            if np.max(np.abs(step)) < 1e-13:
                break
        return theta


def _series_springs(plant: MultibodyPlant, instance) -> dict[str, RevoluteSpring]:
    """The RevoluteSprings Drake made from the model's <spring_stiffness>, by joint name."""
    springs = {}
    for i in range(plant.num_force_elements()):
        element = plant.get_force_element(ForceElementIndex(i))
        if isinstance(element, RevoluteSpring) and element.model_instance() == instance:
            if element.default_nominal_angle() != 0.0:
                raise ValueError(f"arm.sdf: {element.joint().name()} needs spring_reference 0 "
                                 "(the gear side supplies the reference)")
            springs[element.joint().name()] = element
    return springs


@functools.lru_cache(maxsize=1)
def load_arm_model() -> ArmModel:
    """Parse the model file once and read its constants back from Drake."""
    plant = MultibodyPlant(0.0)
    instance = make_parser(plant).AddModelsFromUrl(ARM_URL)[0]
    plant.Finalize()
    joints = [plant.GetJointByName(n, instance) for n in JOINTS]
    link1 = joints[1].frame_on_parent().GetFixedPoseInBodyFrame().translation()
    ee = plant.GetFrameByName("end_effector", instance)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, instance, [0.0, 0.0])
    ee_world = ee.CalcPoseInWorld(context).translation()
    springs = _series_springs(plant, instance)
    missing = [n for n in JOINTS if n not in springs]
    if missing:
        raise ValueError(f"arm.sdf: joints {missing} have no <spring_stiffness> (the series k)")
    actuators = [plant.GetJointActuatorByName(n, instance) for n in JOINTS]
    return ArmModel(
        link1_m=float(np.linalg.norm(link1)),
        link2_m=float(np.linalg.norm(ee_world - link1)),
        stiffness=tuple(springs[n].default_stiffness() for n in JOINTS),
        damping=tuple(j.default_damping() for j in joints),
        lower_rad=tuple(float(j.position_lower_limits()[0]) for j in joints),
        upper_rad=tuple(float(j.position_upper_limits()[0]) for j in joints),
        rotor_inertia=tuple(a.default_rotor_inertia() for a in actuators),
    )
