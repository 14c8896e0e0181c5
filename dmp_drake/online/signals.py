"""Goal and load as signals: the goal schedule, its IK, the mixing coefficients, the static
compensation of residual mixing, a probe torque."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import (BasicVector, LeafSystem)
from ..core._parameters import _memo_by_value, _port_or_parameter



def _goal_and_load(system, context):
    """(goal, load) of a system with goal and load ports: each port's value, or the parameter
    of the same name where the port is unconnected."""
    return (_port_or_parameter(context, system.goal_input, system.goal_parameter),
            _port_or_parameter(context, system.load_input, system.load_parameter))


def _check_finite(load) -> None:
    if not np.all(np.isfinite(load)):
        raise ValueError(f"load must be finite, got {np.asarray(load).tolist()}")

class GoalSchedule(LeafSystem):
    """Task-space goals of a bank of ``n_arms`` arms that may switch once: output ``goal_m``.

    Context parameters: ``goal_m`` (n_arms d, before the switch), ``switch_goal_m`` (n_arms d)
    and ``switch_at_s`` (n_arms; +inf: never). Output at time t: arm i's ``switch_goal_m`` once
    t >= its ``switch_at_s``, its ``goal_m`` before. ``switching=False`` ignores the switch
    parameters: the output then depends on no time, so nothing downstream (IK, mixing
    coefficients) is looked at again during a rollout.
    """

    def __init__(self, *, goal_dims: int, n_arms: int = 1, goal_m=None,
                 switching: bool = True):
        super().__init__()
        self.goal_dims, self.n_arms = int(goal_dims), int(n_arms)
        size = self.goal_dims * self.n_arms
        goal = np.zeros(size) if goal_m is None else np.asarray(goal_m, dtype=float).ravel()
        if goal.shape != (size,):
            raise ValueError(f"goal_m must have {size} numbers, got {goal.size}")
        self.goal_parameter = self.DeclareNumericParameter(BasicVector(goal))
        self.switch_goal_parameter = self.DeclareNumericParameter(BasicVector(goal))
        self.switch_at_parameter = self.DeclareNumericParameter(
            BasicVector(np.full(self.n_arms, np.inf)))
        self.switching = bool(switching)
        prerequisites = {self.all_parameters_ticket()}
        if self.switching:
            prerequisites.add(self.time_ticket())
        self.goal_output = self.DeclareVectorOutputPort(
            "goal_m", size, self._calc_goal, prerequisites_of_calc=prerequisites)

    def set_goals(self, context, goal_m, switch_goal_m=None, switch_at_s=None) -> None:
        p = context.get_mutable_numeric_parameter
        goal = np.asarray(goal_m, dtype=float).ravel()
        p(self.goal_parameter).SetFromVector(goal)
        p(self.switch_goal_parameter).SetFromVector(
            goal if switch_goal_m is None else np.asarray(switch_goal_m, dtype=float).ravel())
        at = np.full(self.n_arms, np.inf) if switch_at_s is None else np.broadcast_to(
            np.asarray(switch_at_s, dtype=float), (self.n_arms,))
        p(self.switch_at_parameter).SetFromVector(np.where(np.isfinite(at), at, np.inf))

    def _calc_goal(self, context, output):
        p = context.get_numeric_parameter
        if not self.switching:
            output.SetFromVector(p(self.goal_parameter).get_value())
            return
        d = self.goal_dims
        switched = np.repeat(context.get_time() >= p(self.switch_at_parameter).get_value() - 1e-12,
                             d)
        output.SetFromVector(np.where(switched, p(self.switch_goal_parameter).get_value(),
                                      p(self.goal_parameter).get_value()))


class GoalIK(LeafSystem):
    """Task-space goal -> joint-space DMP goal, by the arm's inverse kinematics.

    Input port ``goal_m`` (n_arms d; the ``goal_m`` parameter when unconnected); output port
    ``goal_rad`` (n_arms n) = ``arm.inverse_kinematics`` per arm. A goal that is unreachable or
    needs a joint past its limit raises the arm's ``UnreachableGoalError``: for the default goal
    at construction, for a new input value when the output is evaluated (Drake hands the
    exception through ``Simulator.AdvanceTo``). IK runs only when the goal changes.
    """

    def __init__(self, arm, *, n_arms: int = 1, goal_m=None):
        super().__init__()
        self.arm, self.n_arms = arm, int(n_arms)
        d, n = arm.goal_dims, arm.n_joints
        if goal_m is None:
            goal_m = np.tile(arm.forward_kinematics(arm.start_rad), self.n_arms)
        goal = np.asarray(goal_m, dtype=float).ravel()
        if goal.shape != (d * self.n_arms,):
            raise ValueError(f"goal_m must have {d * self.n_arms} numbers, got {goal.size}")
        self._solve(goal)  # refuse an unreachable default at construction
        self.goal_parameter = self.DeclareNumericParameter(BasicVector(goal))
        self.goal_input = self.DeclareVectorInputPort("goal_m", d * self.n_arms)
        self._memo = [None, None]
        self.goal_output = self.DeclareVectorOutputPort(
            "goal_rad", n * self.n_arms, self._calc_goal_rad,
            prerequisites_of_calc={self.goal_input.ticket(), self.all_parameters_ticket()})

    def _solve(self, goal: np.ndarray) -> np.ndarray:
        d = self.arm.goal_dims
        return np.concatenate([self.arm.inverse_kinematics(goal[d * i:d * (i + 1)])
                               for i in range(self.n_arms)])

    def _calc_goal_rad(self, context, output):
        if self.goal_input.HasValue(context):
            goal = self.goal_input.Eval(context)
        else:
            goal = context.get_numeric_parameter(self.goal_parameter).get_value()
        output.SetFromVector(_memo_by_value(self._memo, goal, lambda: self._solve(goal)))


class MixingCoefficients(LeafSystem):
    """(task-space goal, load) -> the multilinear mixing coefficients b of eq. (8), per arm.

    Input ports ``goal_m`` (n_arms d) and ``load_kg`` (n_arms), each the parameter of the same
    name when unconnected; output port ``coefficients`` (n_arms K, arm-major), for a Mixer
    with ``groups = n_arms``. b is multilinear in (goal, load), so it is the load's hat
    functions times the goal-only coefficients at each load node:
    b(g, m) = sum_j hat_j(m) b(g, m_j), with b(g, m_j) from ``NodeGrid.coefficients`` (the one
    implementation of eq. 8), computed when the goal changes; only the cheap hat functions
    follow a load that changes every step (an estimate). ``clamp_load`` (default) holds the load
    inside the trained range -- an early estimate may wander out of it -- and equals
    ``NodeGrid.coefficients`` for every load inside. Goals outside the grid raise
    ``OutsideGridError`` unless ``extrapolate``.
    """

    def __init__(self, grid, *, n_arms: int = 1, goal_m=None, load_kg=None,
                 extrapolate: bool = False, clamp_load: bool = True):
        super().__init__()
        self.grid, self.n_arms = grid, int(n_arms)
        self.extrapolate, self.clamp_load = bool(extrapolate), bool(clamp_load)
        d = grid.goal_dims
        loads = np.asarray(grid.loads_kg)
        if goal_m is None:
            goal_m = np.tile([a[0] for a in grid.goal_axes], self.n_arms)
        load_kg = np.full(self.n_arms, 0.5 * (loads[0] + loads[-1])) if load_kg is None \
            else np.broadcast_to(np.asarray(load_kg, dtype=float), (self.n_arms,))
        self._loads = loads
        self._unit_hats = np.eye(loads.size)
        self._goal_memo = [None, None]
        self._memo = [None, None]
        goal = np.asarray(goal_m, dtype=float).ravel()
        self._goal_part(goal)  # refuse a default goal outside the grid at construction
        self.goal_parameter = self.DeclareNumericParameter(BasicVector(goal))
        self.load_parameter = self.DeclareNumericParameter(BasicVector(np.array(load_kg)))
        self.goal_input = self.DeclareVectorInputPort("goal_m", d * self.n_arms)
        self.load_input = self.DeclareVectorInputPort("load_kg", self.n_arms)
        self.coefficients_output = self.DeclareVectorOutputPort(
            "coefficients", self.n_arms * grid.n_nodes, self._calc_coefficients,
            prerequisites_of_calc={self.goal_input.ticket(), self.load_input.ticket(),
                                   self.all_parameters_ticket()})

    def _goal_part(self, goal: np.ndarray) -> np.ndarray:
        """(n_arms, G): the goal weights of eq. (8) per arm, one per goal node (the
        coefficients at the first load node, ``NodeGrid.coefficients``, whose load axis is
        the fastest in the node order)."""
        def compute():
            d = self.grid.goal_dims
            if goal.size != d * self.n_arms:
                raise ValueError(f"goal_m must have {d * self.n_arms} numbers, got {goal.size}")
            L = self._loads.size
            b0 = self.grid.coefficients_many(goal.reshape(self.n_arms, d), self._loads[0],
                                             extrapolate=self.extrapolate)
            return np.ascontiguousarray(b0.reshape(self.n_arms, -1, L)[:, :, 0])
        return _memo_by_value(self._goal_memo, goal, compute)

    def load_hats(self, load_kg) -> np.ndarray:
        """(loads, L): the piecewise-linear hat functions of the load axis (eq. 8's load part)
        at each of the finite ``load_kg`` (the caller checks them: a NaN gives NaN hats when
        clamped, zeros when not).
        With ``clamp_load`` each hat is ``np.interp`` of its node's unit vector (the end
        nodes' values held outside); without, the end segments extend linearly."""
        m = np.asarray(load_kg, dtype=float).ravel()
        if self.clamp_load:  # one np.interp per load node: L is small (2 in the paper)
            hats = np.empty((m.size, self._loads.size))
            for j, e in enumerate(self._unit_hats):
                hats[:, j] = np.interp(m, self._loads, e)
            return hats
        a = self._loads
        L = a.size
        i = np.clip(np.searchsorted(a, m, side="right") - 1, 0, L - 2)
        rows = np.arange(m.size)
        hats = np.zeros((m.size, L))
        f = (m - a[i]) / (a[i + 1] - a[i])
        hats[rows, i] = 1.0 - f
        hats[rows, i + 1] += f
        return hats

    def _calc_coefficients(self, context, output):
        goal, load = _goal_and_load(self, context)

        def compute():
            _check_finite(load)
            # multilinear: b(g, m) at node (goal node, load node j) is the goal weight times
            # hat_j(m) (the load axis is the fastest in the node order); one product per load
            # node (numpy's broadcasting over a last axis of L = 2 is slower)
            goal_part, hats = self._goal_part(goal), self.load_hats(load)
            b = np.empty(goal_part.shape + (hats.shape[1],))
            for j in range(hats.shape[1]):
                np.multiply(goal_part, hats[:, j:j + 1], out=b[:, :, j])
            return b.ravel()
        # goal and load change rarely (a switch; the estimator's period): skip equal inputs
        output.SetFromVector(_memo_by_value(self._memo, (goal, load), compute))


class StaticCompensationF2(LeafSystem):
    """(joint-space goal, load) -> the static compensation S(g, m) per arm, residual mixing's
    exact part: f2 = S(g, m) + sum_k b_k R_k (``dmp_drake.learning.mixing``).

    Input ports ``goal_rad`` (n_arms n, theta* = IK(goal), what :class:`GoalIK` outputs) and
    ``load_kg`` (n_arms), each the parameter of the same name when unconnected; output port
    ``f2_static`` (n_arms n), to be added to the Mixer's f2 (f2's bases are normalised, so S,
    every basis weight equal, is S at every phase). S is affine in the load,
    S = S0(theta*) + m S1(theta*) with S0 = alpha_z beta_z G(theta*, 0) / k and S1 the same per
    kg of load (Drake's gravity forces), both computed when the goal changes; only the affine
    step follows a load that changes every estimator period. The load is held inside the grid's
    ``load_range_kg`` as the mixing coefficients hold it (an early estimate may wander out).
    """

    def __init__(self, arm, config, *, load_range_kg, n_arms: int = 1, goal_rad=None,
                 load_kg=None):
        super().__init__()
        from ..learning.mixing import StaticCompensation
        self.static, self.n_arms = StaticCompensation(arm, config), int(n_arms)
        n = arm.n_joints
        self._range = (float(load_range_kg[0]), float(load_range_kg[1]))
        goal = np.tile(arm.start_rad, self.n_arms) if goal_rad is None else \
            np.asarray(goal_rad, dtype=float).ravel()
        if goal.shape != (n * self.n_arms,):
            raise ValueError(f"goal_rad must have {n * self.n_arms} numbers, got {goal.size}")
        load = np.full(self.n_arms, 0.5 * sum(self._range)) if load_kg is None else \
            np.broadcast_to(np.asarray(load_kg, dtype=float), (self.n_arms,)).copy()
        self.goal_parameter = self.DeclareNumericParameter(BasicVector(goal))
        self.load_parameter = self.DeclareNumericParameter(BasicVector(load))
        self.goal_input = self.DeclareVectorInputPort("goal_rad", n * self.n_arms)
        self.load_input = self.DeclareVectorInputPort("load_kg", self.n_arms)
        self._goal_memo, self._memo = [None, None], [None, None]
        self.f2_output = self.DeclareVectorOutputPort(
            "f2_static", n * self.n_arms, self._calc_f2,
            prerequisites_of_calc={self.goal_input.ticket(), self.load_input.ticket(),
                                   self.all_parameters_ticket()})

    def affine_parts(self, goal_rad) -> tuple[np.ndarray, np.ndarray]:
        """(S0, S1), each (n_arms, n), at the joint-space goals ``goal_rad`` (n_arms n)."""
        goal = np.asarray(goal_rad, dtype=float).ravel()

        def compute():
            parts = [self.static.affine(t) for t in goal.reshape(self.n_arms, -1)]
            return np.array([p[0] for p in parts]), np.array([p[1] for p in parts])
        return _memo_by_value(self._goal_memo, goal, compute)

    def _calc_f2(self, context, output):
        goal, load = _goal_and_load(self, context)

        def compute():
            _check_finite(load)
            s0, s1 = self.affine_parts(goal)
            m = np.clip(load, *self._range)[:, None]
            return (s0 + m * s1).ravel()
        output.SetFromVector(_memo_by_value(self._memo, (goal, load), compute))


class StepTorque(LeafSystem):
    """A known external torque on the drive side: output ``tau`` = ``torque`` for t >= ``at_s``,
    zero before (for the plant's ``applied_generalized_force`` input; plant velocity order)."""

    def __init__(self, torque, at_s: float):
        super().__init__()
        self.torque = np.asarray(torque, dtype=float).ravel()
        self.at_s = float(at_s)
        self.DeclareVectorOutputPort(
            "tau", self.torque.size, lambda c, o: o.SetFromVector(
                self.torque if c.get_time() >= self.at_s - 1e-9 else 0 * self.torque),
            prerequisites_of_calc={self.time_ticket()})
