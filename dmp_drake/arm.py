"""The compliant arm as a value: a model file parsed by Drake, plus a small sidecar.

A robot is **a model file** (SDF or URDF, parsed by Drake's ``Parser``) **plus a sidecar**
``NAME.toml`` beside it, for what a model file cannot carry. :func:`load_model` turns either a
built-in name (``planar2``, ``planar2_heavy``, ``articulated3``) or a path into an
:class:`ArmModel`, which every layer below the CLI takes as an argument.

From the model file (read back from Drake's plant, so nothing can drift):

* the **series joints**: every revolute joint of the model with a ``<spring_stiffness>`` k
  (reference 0; Drake makes it a ``RevoluteSpring``), its ``<damping>`` c, its limits and its
  reflected rotor inertia (``drake:rotor_inertia``) -- in the order of the tree;
* link masses and inertias (segments may have mass), the load body and end-effector frame
  named in the sidecar.

From the sidecar (``NAME.toml``, all keys documented in ``models/README.md``)::

    model_file = "arm.sdf"          # default: NAME.sdf, then NAME.urdf, beside the sidecar
    end_effector_frame = "end_effector"
    load_body = "load"
    gravity_m_s2 = [0.0, -9.81, 0.0]
    task_axes = ["x", "y"]          # world coordinates the goal sets (d = 2 or 3)
    start_rad = [-1.5707963, 0.0]   # hanging at rest; checked: a static equilibrium, q = theta
    ik_seed_rad = [-0.6, 1.2]       # where numeric IK starts (picks the elbow branch)
    default_weights = "weights/paper_grid.npz"
    [grid]                          # goal axes (one per task axis) x trained loads
    x = [0.25, 0.30, ...]
    y = [-0.05, 0.0, 0.05]
    loads_kg = [0.3, 0.6]
    [evaluation]
    step_m = 0.010
    loads_kg = [0.3, 0.375, 0.45, 0.525, 0.6]

Kinematics, Jacobians and gravity come from Drake's plant. For the many end-effector
positions the engine needs per rollout, :meth:`ArmModel.forward_kinematics` evaluates the
chain of fixed and joint transforms that Drake parsed (vectorised numpy), checked against
Drake's own ``CalcPointsPositions`` to 1e-12 m when the model is loaded. IK is damped Newton on
Drake's kinematics from the sidecar's seed posture; a solution must respect the joint limits.
An arm with more series joints than task dimensions is refused (no redundancy resolution).
"""

from __future__ import annotations

import functools
import hashlib
import json
import re
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import (ForceElementIndex, JacobianWrtVariable, JointIndex,
                                    RevoluteJoint, RevoluteSpring, WeldJoint)

from .errors import DmpDrakeError
from .mixing import NodeGrid

BUILTIN_MODELS = ("planar2", "planar2_heavy", "articulated3")
DEFAULT_MODEL = "planar2"
AXIS_NAMES = ("x", "y", "z")


class UnreachableGoalError(DmpDrakeError, ValueError):
    """The Cartesian target cannot be reached by the arm (too far, too close, or past a limit)."""


class ModelError(DmpDrakeError, ValueError):
    """A model file or sidecar that does not describe a usable compliant arm."""


def models_dir() -> Path:
    """Directory holding ``package.xml``, the shipped model files and ``weights/``."""
    return Path(str(resources.files("dmp_drake.models")))


def configure_parser(parser: Parser) -> Parser:
    """Register ``package://dmp_drake`` on a caller's Parser."""
    if not parser.package_map().Contains("dmp_drake"):
        parser.package_map().Add("dmp_drake", str(models_dir()))
    return parser


def make_parser(plant: MultibodyPlant, model_name_prefix: str = "") -> Parser:
    """A Parser that knows ``package://dmp_drake``."""
    return configure_parser(Parser(plant, model_name_prefix))


def _rotation(axis: np.ndarray, angle) -> np.ndarray:
    """Rotation matrices about a unit ``axis`` by ``angle`` (...,): shape (..., 3, 3)."""
    a = np.asarray(angle, dtype=float)[..., None, None]
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * (k @ k)


@dataclass(frozen=True)
class ArmModel:
    """A compliant serial arm: constants read back from Drake's parse of its model file.

    Joint-indexed tuples follow ``joint_names`` (the tree order of the series joints).
    Instances are values: they compare equal field by field, pickle (the Drake plant is
    rebuilt on demand), and carry a :meth:`fingerprint` of everything physical and the grid.
    """

    name: str
    model_file: str
    joint_names: tuple[str, ...]
    stiffness: tuple[float, ...]  # k per joint, N m / rad
    damping: tuple[float, ...]  # c per joint, N m s / rad
    lower_rad: tuple[float, ...]
    upper_rad: tuple[float, ...]
    rotor_inertia: tuple[float, ...]  # kg m^2, reflected
    end_effector_frame: str
    load_body: str
    task_axes: tuple[int, ...]  # world coordinates of the goal
    start: tuple[float, ...]
    ik_seed: tuple[float, ...]
    gravity_vector: tuple[float, float, float]
    grid: NodeGrid
    evaluation_loads_kg: tuple[float, ...]
    evaluation_step_m: float
    default_weights: str | None = None
    bodies: tuple = ()  # (name, mass_kg, com (3), inertia about com (6)) per body
    chain: tuple = field(default=(), repr=False)  # fixed/joint transforms, see _chain_of

    # -- basic properties ------------------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def goal_dims(self) -> int:
        return len(self.task_axes)

    @property
    def axis_names(self) -> tuple[str, ...]:
        return tuple(AXIS_NAMES[a] for a in self.task_axes)

    @property
    def start_rad(self) -> np.ndarray:
        """The start posture (drive side = gear side, at rest)."""
        return np.array(self.start)

    @property
    def gravity_m_s2(self) -> float:
        return float(np.linalg.norm(self.gravity_vector))

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_drake", None)  # Drake objects do not pickle; rebuilt on demand
        state.pop("_ik_cache", None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)

    def with_plant_scales(self, k_scale=1.0, c_scale=1.0) -> "ArmModel":
        """This arm with its springs' k and dampers' c scaled (one number or one per joint):
        a *plant* that differs from the model a controller was trained on. Kinematics, masses
        and gravity are unchanged; the builder applies the scaled k and c to the plant."""
        k_s = np.broadcast_to(np.asarray(k_scale, dtype=float), (self.n_joints,))
        c_s = np.broadcast_to(np.asarray(c_scale, dtype=float), (self.n_joints,))
        for what, v in (("k", k_s), ("c", c_s)):
            if not np.all(np.isfinite(v)) or np.any(v < 0.5) or np.any(v > 2.0):
                raise ModelError(f"plant {what} scales must lie in [0.5, 2], got {v.tolist()}")
        if np.all(k_s == 1.0) and np.all(c_s == 1.0):
            return self
        from dataclasses import replace
        label = ",".join(f"{v:g}" for v in k_s) + ";" + ",".join(f"{v:g}" for v in c_s)
        return replace(self, name=f"{self.name}[k,c x {label}]",
                       stiffness=tuple(float(k * s) for k, s in zip(self.stiffness, k_s)),
                       damping=tuple(float(c * s) for c, s in zip(self.damping, c_s)))

    def fingerprint(self) -> str:
        """sha256 of everything physical (joints, masses, geometry, gravity, start) and the
        trained grid: weights record it, and weights of another fingerprint are refused."""
        doc = dict(joints=self.joint_names, k=self.stiffness, c=self.damping,
                   lower=self.lower_rad, upper=self.upper_rad, rotor=self.rotor_inertia,
                   ee=self.end_effector_frame, load=self.load_body, axes=self.task_axes,
                   start=self.start, gravity=self.gravity_vector,
                   bodies=[(n, m, list(c), list(i)) for n, m, c, i in self.bodies],
                   chain=self.chain, grid=[list(a) for a in self.grid.goal_axes],
                   loads=list(self.grid.loads_kg))
        text = json.dumps(_rounded(doc), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def record(self) -> dict:
        """What weights metadata stores about their model."""
        return dict(name=self.name, file=_display(self.model_file),
                    fingerprint=self.fingerprint(), joints=list(self.joint_names),
                    goal_dims=self.goal_dims)

    # -- Drake ---------------------------------------------------------------------------------
    @functools.cached_property
    def _drake(self):
        """A bare plant of one arm (gravity set) and its context, for kinematics and statics."""
        plant = MultibodyPlant(0.0)
        instance = parse_into(plant, self.model_file)
        plant.mutable_gravity_field().set_gravity_vector(list(self.gravity_vector))
        plant.Finalize()
        ctx = plant.CreateDefaultContext()
        joints = [plant.GetJointByName(n, instance) for n in self.joint_names]
        index = np.array([j.position_start() for j in joints])
        if sorted(index) != list(range(plant.num_positions())):
            raise ModelError(f"{self.model_file}: the model has positions that are not series "
                             "joints (every joint must be a sprung revolute joint or a weld)")
        return dict(plant=plant, ctx=ctx, ee=plant.GetFrameByName(self.end_effector_frame,
                                                                  instance),
                    load=plant.GetBodyByName(self.load_body, instance), index=index)

    def _set(self, theta, load_kg: float | None = None):
        d = self._drake
        q = np.empty(self.n_joints)
        q[d["index"]] = np.asarray(theta, dtype=float)
        d["plant"].SetPositions(d["ctx"], q)
        if load_kg is not None:
            d["load"].SetMass(d["ctx"], float(load_kg))
        return d

    def forward_kinematics_drake(self, theta) -> np.ndarray:
        """End-effector position (3,) in world from Drake, for one posture."""
        d = self._set(theta)
        return d["plant"].CalcPointsPositions(d["ctx"], d["ee"], np.zeros(3),
                                              d["plant"].world_frame())[:, 0]

    def jacobian(self, theta) -> np.ndarray:
        """d(task position)/d(theta), (goal_dims, n_joints), from Drake."""
        d = self._set(theta)
        plant = d["plant"]
        jac = plant.CalcJacobianTranslationalVelocity(
            d["ctx"], JacobianWrtVariable.kQDot, d["ee"], np.zeros(3), plant.world_frame(),
            plant.world_frame())
        return jac[np.array(self.task_axes)][:, d["index"]]

    def gravity_torque(self, theta, load_kg: float) -> np.ndarray:
        """Torque G(theta) the springs must supply to hold the arm and load at rest (Drake)."""
        theta = np.asarray(theta, dtype=float)
        if theta.ndim > 1:
            return np.array([self.gravity_torque(t, load_kg) for t in theta])
        d = self._set(theta, load_kg)
        return -d["plant"].CalcGravityGeneralizedForces(d["ctx"])[d["index"]]

    # -- kinematics ------------------------------------------------------------------------------
    def forward_kinematics(self, theta) -> np.ndarray:
        """Task-space end-effector position(s) (..., goal_dims) for angles theta (..., n_joints)."""
        theta = np.asarray(theta, dtype=float)
        shape = theta.shape[:-1]
        rot = np.broadcast_to(np.eye(3), shape + (3, 3))
        pos = np.zeros(shape + (3,))
        for kind, a, b in self.chain:
            if kind == "fixed":
                r, p = np.array(a).reshape(3, 3), np.array(b)
                pos = pos + rot @ p
                rot = rot @ r
            else:  # ("joint", axis, j)
                rot = rot @ _rotation(np.array(a), theta[..., b])
        return pos[..., np.array(self.task_axes)]

    def inverse_kinematics(self, goal_m) -> np.ndarray:
        """Drive-side angles that put the end effector at ``goal_m`` (goal_dims,), within limits.

        Damped Newton on Drake's kinematics from the sidecar's seed posture (which picks the
        branch, e.g. elbow down); converged to 1e-13 m. Raises :class:`UnreachableGoalError` for
        a target out of reach or one whose solution lies past a joint limit.
        """
        goal = np.asarray(goal_m, dtype=float).ravel()
        key = tuple(goal.tolist())
        hit = self._ik_cache.get(key)
        if hit is not None:
            return hit.copy()
        if goal.size != self.goal_dims or not np.all(np.isfinite(goal)):
            raise UnreachableGoalError(f"goal must be {self.goal_dims} finite numbers "
                                       f"({', '.join(self.axis_names)}) in m, got "
                                       f"{np.asarray(goal_m).tolist()}")
        what = "goal (" + ", ".join(f"{v:.4f}" if abs(v) < 1e6 else f"{v:.4g}"
                                    for v in goal) + ") m"
        seeds = [np.array(self.ik_seed)]
        seeds.append(0.5 * (np.clip(self.lower_rad, -np.pi, np.pi)
                            + np.clip(self.upper_rad, -np.pi, np.pi)))
        best = None
        for seed in seeds:
            theta, residual = self._newton(goal, seed)
            if residual <= 1e-10:
                violation = float(self.limit_violation_rad(theta))
                if violation <= 1e-12:
                    if len(self._ik_cache) > 100_000:
                        self._ik_cache.clear()
                    self._ik_cache[key] = theta
                    return theta.copy()
                if best is None or violation < best[1]:
                    best = (theta, violation)
        if best is not None:
            self.check_limits(best[0], what=what)
        raise UnreachableGoalError(f"{what} is unreachable: damped Newton on the arm's "
                                   "kinematics found no posture that reaches it")

    @functools.cached_property
    def _ik_cache(self) -> dict:
        return {}

    def _newton(self, goal, theta, iterations: int = 60):
        theta = theta.astype(float).copy()
        residual = np.inf
        for _ in range(iterations):
            err = goal - self.forward_kinematics(theta)
            with np.errstate(over="ignore", invalid="ignore"):
                residual = float(np.linalg.norm(err))
            if not np.isfinite(residual):  # a goal so far away that its distance overflows
                return theta, np.inf
            if residual < 1e-13:
                break
            jac = self.jacobian(theta)
            lam = 1e-9 if residual < 1e-3 else 1e-4
            with np.errstate(over="ignore", invalid="ignore"):
                step = np.linalg.solve(jac.T @ jac + lam * np.eye(self.n_joints), jac.T @ err)
                norm = np.linalg.norm(step)
            if not np.isfinite(norm):  # never hand Drake a non-finite posture
                return theta, np.inf
            if norm > 0.5:  # a trust region keeps it on the seed's branch
                step *= 0.5 / norm
            theta = theta + step
        return theta, residual

    def check_limits(self, theta, *, what: str) -> None:
        lo, hi = np.array(self.lower_rad), np.array(self.upper_rad)
        bad = (theta < lo - 1e-12) | (theta > hi + 1e-12)
        if np.any(bad):
            j = int(np.argmax(bad))
            raise UnreachableGoalError(
                f"{what} needs {self.joint_names[j]} = {theta[j]:.4f} rad, outside its limits "
                f"[{lo[j]:.4f}, {hi[j]:.4f}] rad")

    def limit_violation_rad(self, theta) -> np.ndarray:
        """How far angles (..., n_joints) lie outside the joint limits (0 inside), per sample."""
        theta = np.asarray(theta, dtype=float)
        over = np.maximum(theta - np.array(self.upper_rad), np.array(self.lower_rad) - theta)
        return np.maximum(over, 0.0).max(axis=-1)

    # -- statics -----------------------------------------------------------------------------------
    def static_drive_angles(self, gear_rad, load_kg: float) -> np.ndarray:
        """Drive-side rest angles theta for a gear held at ``gear_rad``: k (q - theta) = G(theta)."""
        q = np.asarray(gear_rad, dtype=float)
        k = np.array(self.stiffness)
        n = self.n_joints
        theta = q.copy()
        for _ in range(50):  # Newton on r(theta) = k (q - theta) - G(theta)
            r = k * (q - theta) - self.gravity_torque(theta, load_kg)
            eps = 1e-7
            jac = np.empty((n, n))
            for j in range(n):
                d = np.zeros(n)
                d[j] = eps
                jac[:, j] = (k * (q - theta - d) - self.gravity_torque(theta + d, load_kg) - r) / eps
            step = np.linalg.solve(jac, -r)
            theta = theta + step
            if np.max(np.abs(step)) < 1e-13:
                break
        return theta


def _rounded(v):
    if isinstance(v, float):
        return float(f"{v:.12g}")
    if isinstance(v, (list, tuple)):
        return [_rounded(x) for x in v]
    if isinstance(v, dict):
        return {k: _rounded(x) for k, x in v.items()}
    return v


def _display(path: str) -> str:
    p = Path(path)
    try:
        return str(p.resolve().relative_to(models_dir().resolve().parent))
    except ValueError:
        return str(p)


# -- parsing -------------------------------------------------------------------------------------
def _parser_for(plant: MultibodyPlant, model_file: str, prefix: str) -> Parser:
    """A Parser that knows ``package://dmp_drake`` and the package ``model_file`` lies in."""
    parser = make_parser(plant, prefix)
    if not model_file.startswith("package://"):
        folder = Path(model_file).parent
        for up in (folder, *folder.parents):
            if (up / "package.xml").exists():
                try:
                    parser.package_map().AddPackageXml(str(up / "package.xml"))
                except RuntimeError:
                    pass  # already known under its name
                break
    return parser


def _one_instance(instances, model_file: str):
    if len(instances) != 1:
        raise ModelError(f"{model_file} must hold exactly one model, got {len(instances)}")
    return instances[0]


def parse_into(plant: MultibodyPlant, model_file: str, prefix: str = ""):
    """Add one copy of ``model_file`` (path or package:// URL) to ``plant``; its instance."""
    parser = _parser_for(plant, model_file, prefix)
    if model_file.startswith("package://"):
        return _one_instance(parser.AddModelsFromUrl(model_file), model_file)
    return _one_instance(parser.AddModels(model_file), model_file)


# A reference inside a model file (a URI or file name): only package:// URLs resolve the same from
# a string (Drake refuses file paths, relative or absolute, inside a string).
_REFERENCE = re.compile(r"""<uri>\s*([^<\s]+)\s*</uri>|filename\s*=\s*["']([^"']+)["']""")


def _self_contained_text(path: str) -> tuple[str, str] | None:
    """(text, "sdf" | "urdf") of an SDFormat or URDF file whose only references (URIs, file
    names) are package:// URLs, else None: such a text parses from a string exactly as from
    its file."""
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in ("sdf", "urdf"):
        return None
    text = Path(path).read_text()
    for match in _REFERENCE.finditer(text):
        ref = match.group(1) or match.group(2)
        if not ref.startswith("package://"):
            return None
    return text, suffix


def parse_copies_into(plant: MultibodyPlant, model_file: str, prefixes) -> list:
    """Add one copy of ``model_file`` per name prefix to ``plant``; their model instances.

    The first copy is parsed from the file. SDFormat re-reads its own specification on every
    *file* parse but not for a string (``benchmarks/engine_parts.py`` times both), so the other
    copies are parsed from the file's text when it refers to nothing but package:// URLs, which
    gives the same model (tests/test_models.py); otherwise each copy is parsed from the file.
    """
    prefixes = list(prefixes)
    if not prefixes:
        return []
    first = parse_into(plant, model_file, prefixes[0])
    if len(prefixes) == 1:
        return [first]
    path = model_file
    if model_file.startswith("package://"):
        path = _parser_for(plant, model_file, "").package_map().ResolveUrl(model_file)
    contained = _self_contained_text(path)
    if contained is None:
        return [first] + [parse_into(plant, model_file, p) for p in prefixes[1:]]
    text, file_type = contained
    return [first] + [_one_instance(_parser_for(plant, model_file, p).AddModelsFromString(
        text, file_type), model_file) for p in prefixes[1:]]


def _series_springs(plant: MultibodyPlant, instance, model_file) -> dict[str, RevoluteSpring]:
    springs = {}
    for i in range(plant.num_force_elements()):
        element = plant.get_force_element(ForceElementIndex(i))
        if isinstance(element, RevoluteSpring) and element.model_instance() == instance:
            if element.default_nominal_angle() != 0.0:
                raise ModelError(f"{model_file}: {element.joint().name()} needs "
                                 "spring_reference 0 (the gear side supplies the reference)")
            springs[element.joint().name()] = element
    return springs


def _chain_of(plant, ee_frame, joint_order) -> tuple:
    """The transforms from world to the end-effector frame: ("fixed", R (9), p (3)) and
    ("joint", axis (3), index of the joint in ``joint_order``), in order."""
    inboard = {}
    for i in range(plant.num_joints()):
        j = plant.get_joint(JointIndex(i))
        inboard[j.child_body().index()] = j
    steps = []
    X_ee = ee_frame.GetFixedPoseInBodyFrame()
    steps.append(("fixed", X_ee))
    body = ee_frame.body()
    while body.index() != plant.world_body().index():
        j = inboard.get(body.index())
        if j is None:
            raise ModelError(f"body {body.name()} is not connected to the world")
        X_CM = j.frame_on_child().GetFixedPoseInBodyFrame()
        steps.append(("fixed", X_CM.inverse()))
        if isinstance(j, RevoluteJoint):
            if j.name() not in joint_order:
                raise ModelError(f"joint {j.name()} lies between the world and the end effector "
                                 "but carries no series spring (<spring_stiffness>)")
            steps.append(("joint", j.revolute_axis(), joint_order.index(j.name())))
        elif isinstance(j, WeldJoint):
            steps.append(("fixed", j.X_FM()))
        else:
            raise ModelError(f"joint {j.name()} is a {type(j).__name__}: only revolute series "
                             "joints and welds are supported")
        steps.append(("fixed", j.frame_on_parent().GetFixedPoseInBodyFrame()))
        body = j.parent_body()
    chain = []
    for kind, value, *rest in reversed(steps):
        if kind == "fixed":
            chain.append(("fixed", tuple(value.rotation().matrix().ravel().tolist()),
                          tuple(value.translation().tolist())))
        else:
            chain.append(("joint", tuple(np.asarray(value, dtype=float).tolist()), rest[0]))
    # merge runs of fixed transforms (X_a X_b) so evaluation is cheap
    merged = []
    for step in chain:
        if step[0] == "fixed" and merged and merged[-1][0] == "fixed":
            r1, p1 = np.array(merged[-1][1]).reshape(3, 3), np.array(merged[-1][2])
            r2, p2 = np.array(step[1]).reshape(3, 3), np.array(step[2])
            merged[-1] = ("fixed", tuple((r1 @ r2).ravel().tolist()), tuple((p1 + r1 @ p2).tolist()))
        else:
            merged.append(step)
    return tuple(merged)


def _sidecar_path(name_or_path: str) -> Path:
    if name_or_path in BUILTIN_MODELS:
        return models_dir() / f"{name_or_path}.toml"
    p = Path(name_or_path)
    if p.suffix == ".toml":
        return p
    if p.suffix.lower() in (".sdf", ".urdf"):
        return p.with_suffix(".toml")
    raise ModelError(f"--model {name_or_path!r}: give a built-in name ({', '.join(BUILTIN_MODELS)}), "
                     "a model file (.sdf, .urdf) with its NAME.toml sidecar, or the sidecar")


def _floats(value, what: str, n: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                              for v in value):
        raise ModelError(f"sidecar: {what} must be a list of numbers, got {value!r}")
    if n is not None and len(value) != n:
        raise ModelError(f"sidecar: {what} needs {n} numbers, got {len(value)}")
    if not all(np.isfinite(value)):
        raise ModelError(f"sidecar: {what} must be finite")
    return tuple(float(v) for v in value)


def load_model(name_or_path: str = DEFAULT_MODEL) -> ArmModel:
    """The :class:`ArmModel` of a built-in name or a model file / sidecar path (cached)."""
    path = _sidecar_path(str(name_or_path))
    return _load_model(str(path.resolve()) if path.exists() else str(path))


@functools.lru_cache(maxsize=16)
def _load_model(sidecar: str) -> ArmModel:
    path = Path(sidecar)
    if not path.is_file():
        raise ModelError(f"model sidecar {path} does not exist (a model file needs a NAME.toml "
                         "beside it: see models/README.md)")
    try:
        side = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ModelError(f"model sidecar {path} is not valid TOML: {e}") from None
    name = side.get("name", path.stem)
    model_file = side.get("model_file")
    if model_file is None:
        for ext in (".sdf", ".urdf"):
            if path.with_suffix(ext).exists():
                model_file = path.with_suffix(ext).name
                break
    if not isinstance(model_file, str):
        raise ModelError(f"model sidecar {path}: no model file (set model_file, or put "
                         f"{path.stem}.sdf beside it)")
    if not model_file.startswith("package://"):
        model_file = str((path.parent / model_file).resolve())
        if not Path(model_file).is_file():
            raise ModelError(f"model file {model_file} does not exist")
    return build_arm_model(name, model_file, side, sidecar_dir=path.parent)


def build_arm_model(name: str, model_file: str, side: dict, *, sidecar_dir: Path) -> ArmModel:
    """Parse ``model_file`` with Drake and combine it with the sidecar data ``side``."""
    try:
        plant = MultibodyPlant(0.0)
        instance = parse_into(plant, model_file)
        plant.Finalize()
    except RuntimeError as e:
        raise ModelError(f"Drake cannot parse {model_file}: {str(e).splitlines()[0]}") from None
    springs = _series_springs(plant, instance, model_file)
    joints = [plant.get_joint(i) for i in plant.GetJointIndices(instance)
              if plant.get_joint(i).name() in springs]
    if not joints:
        raise ModelError(f"{model_file}: no revolute joint with <spring_stiffness> (the series k)")
    names = tuple(j.name() for j in joints)
    for key in ("end_effector_frame", "load_body"):
        if not isinstance(side.get(key), str):
            raise ModelError(f"sidecar of {name}: {key!r} must name a frame/body of the model")
    try:
        ee = plant.GetFrameByName(side["end_effector_frame"], instance)
        load = plant.GetBodyByName(side["load_body"], instance)
    except RuntimeError as e:
        raise ModelError(f"sidecar of {name}: {str(e).splitlines()[0]}") from None
    try:
        actuators = [plant.GetJointActuatorByName(n, instance) for n in names]
    except RuntimeError:
        raise ModelError(f"{model_file}: every series joint needs an actuator (the gear side)") from None
    axes = side.get("task_axes", ["x", "y"])
    if not isinstance(axes, list) or not axes or any(a not in AXIS_NAMES for a in axes) or \
            len(set(axes)) != len(axes):
        raise ModelError(f"sidecar of {name}: task_axes must be distinct names from x, y, z")
    task_axes = tuple(AXIS_NAMES.index(a) for a in axes)
    if len(names) > len(task_axes):
        raise ModelError(f"{name}: {len(names)} series joints for {len(task_axes)} task "
                         "dimensions is redundant; dmp_drake needs as many joints as goal "
                         "coordinates (no redundancy resolution)")
    if len(names) < len(task_axes):
        raise ModelError(f"{name}: {len(names)} joints cannot place the end effector in "
                         f"{len(task_axes)} dimensions")
    n = len(names)
    grid_side = side.get("grid")
    if not isinstance(grid_side, dict):
        raise ModelError(f"sidecar of {name}: needs a [grid] table")
    try:
        grid = NodeGrid(tuple(_floats(grid_side.get(a), f"grid.{a}") for a in axes),
                        _floats(grid_side.get("loads_kg"), "grid.loads_kg"))
    except ValueError as e:
        raise ModelError(f"sidecar of {name}: {e}") from None
    ev = side.get("evaluation", {})
    eval_loads = _floats(ev.get("loads_kg", list(grid.loads_kg)), "evaluation.loads_kg")
    step = ev.get("step_m", 0.010)
    if not isinstance(step, (int, float)) or not step > 0:
        raise ModelError(f"sidecar of {name}: evaluation.step_m must be > 0")
    gravity = _floats(side.get("gravity_m_s2", [0.0, -9.81, 0.0]), "gravity_m_s2", 3)
    weights = side.get("default_weights")
    bodies = []
    for b in plant.GetBodyIndices(instance):
        body = plant.get_body(b)
        m = body.default_mass()
        inertia = body.default_rotational_inertia()
        com = body.default_com()
        mom, prod = inertia.get_moments(), inertia.get_products()
        bodies.append((body.name(), float(m), tuple(np.asarray(com).tolist()),
                       tuple(np.concatenate([mom, prod]).tolist())))
    arm = ArmModel(
        name=str(name), model_file=model_file, joint_names=names,
        stiffness=tuple(float(springs[nm].default_stiffness()) for nm in names),
        damping=tuple(float(j.default_damping()) for j in joints),
        lower_rad=tuple(float(j.position_lower_limits()[0]) for j in joints),
        upper_rad=tuple(float(j.position_upper_limits()[0]) for j in joints),
        rotor_inertia=tuple(float(a.default_rotor_inertia()) for a in actuators),
        end_effector_frame=side["end_effector_frame"], load_body=side["load_body"],
        task_axes=task_axes, start=_floats(side.get("start_rad"), "start_rad", n),
        ik_seed=_floats(side.get("ik_seed_rad", side.get("start_rad")), "ik_seed_rad", n),
        gravity_vector=gravity, grid=grid, evaluation_loads_kg=eval_loads,
        evaluation_step_m=float(step),
        default_weights=None if weights is None else str((sidecar_dir / weights).resolve()),
        bodies=tuple(bodies), chain=_chain_of(plant, ee, list(names)))
    _self_check(arm)
    return arm


def _self_check(arm: ArmModel) -> None:
    """The vectorised chain equals Drake's kinematics; the start is a static equilibrium."""
    rng = np.random.default_rng(0)
    lo = np.clip(arm.lower_rad, -np.pi, np.pi)
    hi = np.clip(arm.upper_rad, -np.pi, np.pi)
    for theta in [arm.start_rad, *rng.uniform(lo, hi, (4, arm.n_joints))]:
        mine = arm.forward_kinematics(theta)
        drake = arm.forward_kinematics_drake(theta)[np.array(arm.task_axes)]
        if np.max(np.abs(mine - drake)) > 1e-12:
            raise ModelError(f"{arm.model_file}: the kinematic chain read from Drake disagrees "
                             "with Drake's own kinematics (unsupported joint layout)")
    for load in (arm.grid.loads_kg[0], arm.grid.loads_kg[-1]):
        g = arm.gravity_torque(arm.start_rad, load)
        if np.max(np.abs(g)) > 1e-9:
            raise ModelError(f"{arm.name}: the start posture {arm.start} is not a static "
                             f"equilibrium with the gear at the link angles (gravity torque "
                             f"{np.round(g, 6).tolist()} N m with {load} kg)")
