"""The arm's reference under a learned (or any) policy: actions in, the desired joint state the controller tracks.

The reference (q_ref, v_ref) is a discrete double integrator stepped with the physics (a Drake ``LinearSystem``:
its state is in the Context, nothing in Python runs between control steps). Each control step of length T it
moves at one constant acceleration, which is also the controller's feed-forward acceleration. An action is the
joint velocity the reference reaches at the end of the step, scaled from [-1, 1] to the iiwa 7's velocity
limits; the acceleration is (v_end − v_ref)/T, at most ``ACCELERATION_HEADROOM`` times the accelerations our
planners' swings use (a target farther away is approached at that rate). The reference stays
``REFERENCE_LIMIT_MARGIN`` inside the position limits: a velocity that could not stop in time braking at the
acceleration bound is cut to one that can. Joint angles in rad, times in s.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Context, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LinearSystem

from fruitninja.planning.motion import ACCELERATION_LIMITS
from fruitninja.planning.ninja import NinjaModel

ACCELERATION_HEADROOM = 1.5
"""The reference may accelerate this many times faster than our planners' swings (their ``ACCELERATION_LIMITS``),
so a policy that follows a planned swing has room to correct for the control step's sampling."""

REFERENCE_LIMIT_MARGIN = 0.05
"""The reference stays this far (rad) inside the iiwa 7's position limits."""


class JointReference:
    """The desired joint state of the arm, driven by actions, held in the diagram's Context.

    ``add_to(builder)`` adds the reference's systems and returns its desired-state (q, v) and desired-acceleration
    ports; ``apply(root_context, action, period_s)`` turns one action into the next control step's motion.
    """

    def __init__(self, ninja: NinjaModel, time_step_s: float, start_q: np.ndarray | None = None):
        self.nq = ninja.num_joints
        self.v_max = ninja.v_max.copy()
        self.a_max = ACCELERATION_HEADROOM * ACCELERATION_LIMITS
        self.lower = ninja.q_lower + REFERENCE_LIMIT_MARGIN
        self.upper = ninja.q_upper - REFERENCE_LIMIT_MARGIN
        # Where the arm rests when an episode starts (rad; default home): the reference starts there, at rest.
        self.start_q = ninja.home_q.copy() if start_q is None else np.asarray(start_q, dtype=float).copy()
        self.time_step_s = time_step_s
        self._integrator: LinearSystem | None = None
        self._acceleration: ConstantVectorSource | None = None

    def add_to(self, builder: DiagramBuilder) -> tuple:
        """Add the reference (at rest at ``start_q``) to ``builder``; return its desired-state and acceleration
        ports."""
        n, h = self.nq, self.time_step_s
        eye, zero = np.eye(n), np.zeros((n, n))
        # x = (q, v), u = a: x⁺ = (q + h·v + ½h²·a, v + h·a), exact for an acceleration held over the step.
        integrator = LinearSystem(A=np.block([[eye, h * eye], [zero, eye]]), B=np.vstack([0.5 * h * h * eye, h * eye]),
                                  C=np.eye(2 * n), D=np.zeros((2 * n, n)), time_period=h)
        integrator.configure_default_state(np.concatenate([self.start_q, np.zeros(n)]))
        self._integrator = builder.AddNamedSystem("joint_reference", integrator)
        self._acceleration = builder.AddNamedSystem("reference_acceleration", ConstantVectorSource(np.zeros(n)))
        builder.Connect(self._acceleration.get_output_port(), self._integrator.get_input_port())
        return self._integrator.get_output_port(), self._acceleration.get_output_port()

    def state(self, root_context: Context) -> tuple[np.ndarray, np.ndarray]:
        """The reference's joint positions (rad) and velocities (rad/s) in ``root_context``."""
        x = self._integrator.GetMyContextFromRoot(root_context).get_discrete_state_vector().value()
        return x[:self.nq].copy(), x[self.nq:].copy()

    def apply(self, root_context: Context, action: np.ndarray, period_s: float) -> None:
        """Set the motion of the next ``period_s`` (s) from ``action`` (one value in [-1, 1] per joint)."""
        action = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        q0, v0 = self.state(root_context)
        acceleration = (self.reachable_velocity(q0, v0, action * self.v_max, period_s) - v0) / period_s
        source_context = self._acceleration.GetMyMutableContextFromRoot(root_context)
        self._acceleration.get_mutable_source_value(source_context).SetFromVector(acceleration)

    def reachable_velocity(self, q0: np.ndarray, v0: np.ndarray, v_target: np.ndarray,
                           period_s: float) -> np.ndarray:
        """The end-of-step velocity (rad/s) nearest ``v_target`` within the velocity and acceleration limits,
        from which the reference can still stop inside the position limits braking at ``a_max``."""
        T, a = period_s, self.a_max
        v1 = np.clip(v_target, -self.v_max, self.v_max)
        slowest, fastest = v0 - a * T, v0 + a * T
        v1 = np.clip(v1, slowest, fastest)
        highest = _highest_stoppable_velocity(q0, v0, T, a, self.upper)
        lowest = -_highest_stoppable_velocity(-q0, -v0, T, a, -self.lower)
        v1 = np.minimum(v1, np.maximum(highest, slowest))
        return np.maximum(v1, np.minimum(lowest, fastest))


def _highest_stoppable_velocity(q0: np.ndarray, v0: np.ndarray, T: float, a: np.ndarray,
                                upper: np.ndarray) -> np.ndarray:
    """Largest end velocity v1 (rad/s) with q0 + T·(v0 + v1)/2 + max(v1, 0)²/(2a) ≤ upper (rad): the step ends
    where braking at ``a`` (rad/s²) still stops before ``upper``."""
    excess = q0 + 0.5 * T * v0 - upper
    braking_root = a * (-0.5 * T + np.sqrt(np.maximum(0.25 * T * T - 2.0 * excess / a, 0.0)))
    return np.where(excess <= 0.0, braking_root, -2.0 * excess / T)
