"""The "ninja" plant (paper Fig. 3): the arm and katana alone, for planning and control.

Planners get kinematics and dynamics from here and never touch the simulated dojo.
World frame W, katana frame K (see ``fruitninja.models``), joint angles in rad.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces

from fruitninja.models import HOME_Q, KATANA_BLADE, ArmLimits, add_arm_and_katana, arm_limits

FIRST_LINK_RADIUS_M = 0.15
"""A bound (m) on how far the first link's geometry reaches from the line between the first two joints."""


class NinjaModel:
    """Arm + katana in a continuous ``MultibodyPlant`` with its own context (not thread-safe).

    ``limits`` (default the iiwa 7's) are the joint limits planners plan within: ``q_lower``/``q_upper``
    (rad), ``v_max`` (rad/s), ``tau_max`` (N·m, infinite when not limited).
    """

    def __init__(self, official_arm_model: bool = False, limits: ArmLimits | None = None):
        plant = MultibodyPlant(0.0)
        self.arm, self.katana = add_arm_and_katana(plant, official=official_arm_model)
        plant.Finalize()
        self.plant = plant
        self.context = plant.CreateDefaultContext()
        self.katana_frame = plant.GetFrameByName("katana", self.katana)
        self.world_frame = plant.world_frame()
        self.limits = limits if limits is not None else arm_limits("iiwa7")
        self.q_lower, self.q_upper = (np.asarray(x, dtype=float) for x in self.limits.position)
        self.v_max = np.asarray(self.limits.velocity, dtype=float)
        self.tau_max = np.asarray(self.limits.torque, dtype=float)
        self.home_q = np.asarray(HOME_Q, dtype=float)
        self.blade = KATANA_BLADE
        self._forces = MultibodyForces(plant)
        self.blade_lever_arms_m, origins = self._blade_lever_arms()
        self.reach_centre_W, self.reach_radius_m = self._reach_sphere(origins)

    def _reach_sphere(self, origins: list[np.ndarray]) -> tuple[np.ndarray, float]:
        """A sphere (centre in W, radius in m) every point of the moving arm and the katana stays in, whatever
        the configuration: about the second joint's origin when it lies on the first joint's axis (the iiwa's
        shoulder: then it never moves, and the first link, shorter than the rest of the arm, lies inside),
        else about the first joint's origin."""
        plant, context = self.plant, self.plant.CreateDefaultContext()
        first = plant.get_joint(plant.GetJointIndices(self.arm)[0])
        turned = plant.GetPositions(context)
        turned[0] += 1.0
        plant.SetPositions(context, turned)
        moved = self._revolute_joints()[1].frame_on_child().CalcPoseInWorld(context).translation()
        first_link = np.linalg.norm(origins[1] - origins[0]) + FIRST_LINK_RADIUS_M
        if first.num_velocities() == 1 and np.allclose(moved, origins[1], atol=1e-9) and (
                first_link <= self.blade_lever_arms_m[1]):
            return origins[1], float(self.blade_lever_arms_m[1])
        return origins[0], float(self.blade_lever_arms_m[0])

    def _revolute_joints(self) -> list:
        """The arm's joints that move (one velocity each), base to wrist."""
        plant = self.plant
        return [plant.get_joint(index) for index in plant.GetJointIndices(self.arm)
                if plant.get_joint(index).num_velocities() == 1]

    def _blade_lever_arms(self) -> tuple[np.ndarray, list[np.ndarray]]:
        """For each joint, a bound (m) on the distance from its axis to any point of the blade, whatever the
        configuration: the fixed distances from joint origin to joint origin down the chain (each pair is
        fixed in one link), then from the last joint's origin to the farthest corner of the blade box (the
        katana's farthest point: the blade reaches past its hilt). Also the joints' origins (W, m) at the
        default configuration."""
        context = self.plant.CreateDefaultContext()
        joints = self._revolute_joints()
        origins = [joint.frame_on_child().CalcPoseInWorld(context).translation() for joint in joints]
        blade = self.blade
        X_WK = self.katana_frame.CalcPoseInWorld(context)
        corners_K = np.array([[sx * 0.5 * blade.width, y, sz * 0.5 * blade.thickness]
                              for sx in (-1, 1) for y in (blade.y_min, blade.y_max) for sz in (-1, 1)])
        to_blade = max(np.linalg.norm(X_WK.multiply(c) - origins[-1]) for c in corners_K)
        links = [np.linalg.norm(b - a) for a, b in zip(origins[:-1], origins[1:], strict=True)]
        return np.array([sum(links[j:]) + to_blade for j in range(len(joints))]), origins

    def blade_speed_bound(self, joint_speeds: np.ndarray) -> float:
        """A bound (m/s) on the speed of every point of the blade when no joint moves faster than
        ``joint_speeds`` (rad/s): each joint adds at most its speed times its lever arm."""
        return float(np.abs(np.asarray(joint_speeds, dtype=float)) @ self.blade_lever_arms_m)

    @property
    def num_joints(self) -> int:
        """Number of arm joints (7)."""
        return self.plant.num_positions()

    def set_q(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        """Set joint positions (rad) and optionally velocities (rad/s) in the planning context."""
        self.plant.SetPositions(self.context, q)
        self.plant.SetVelocities(self.context, np.zeros(self.num_joints) if v is None else v)

    def katana_pose(self, q: np.ndarray) -> RigidTransform:
        """X_WK: the katana frame's pose in W at joint positions ``q``."""
        self.set_q(q)
        return self.katana_frame.CalcPoseInWorld(self.context)

    def katana_poses(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """R_WK (n, 3, 3) and p_WK (n, 3) (m) of the katana frame at each configuration of ``qs`` (n, 7)."""
        rotations = np.empty((len(qs), 3, 3))
        origins = np.empty((len(qs), 3))
        for i, q in enumerate(qs):
            self.plant.SetPositions(self.context, q)
            X = self.katana_frame.CalcPoseInWorld(self.context)
            rotations[i] = X.rotation().matrix()
            origins[i] = X.translation()
        return rotations, origins

    def point_jacobian(self, q: np.ndarray, p_KC: np.ndarray) -> np.ndarray:
        """6×7 spatial-velocity Jacobian [ω_W; v_WC] of point C fixed in K (p_KC in m), in W."""
        self.set_q(q)
        return self._jacobian_here(p_KC)

    def katana_motions(self, qs: np.ndarray, vs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The katana frame's spatial velocity [ω_W; v_WK] (n, 6; rad/s, m/s) and R_WK (n, 3, 3) at each arm
        state (``qs`` rad, ``vs`` rad/s, each (n, 7)): one Jacobian per state, as ``point_jacobian`` gives it
        (only the positions are set: a Jacobian does not read the velocities)."""
        twists = np.empty((len(qs), 6))
        rotations = np.empty((len(qs), 3, 3))
        origin = np.zeros(3)
        for i, (q, v) in enumerate(zip(qs, vs, strict=True)):
            self.plant.SetPositions(self.context, q)
            twists[i] = self._jacobian_here(origin) @ v
            rotations[i] = self.katana_frame.CalcPoseInWorld(self.context).rotation().matrix()
        return twists, rotations

    def _jacobian_here(self, p_KC: np.ndarray) -> np.ndarray:
        """``point_jacobian`` at the configuration already set in the planning context."""
        return self.plant.CalcJacobianSpatialVelocity(
            self.context, JacobianWrtVariable.kV, self.katana_frame, np.asarray(p_KC, dtype=float),
            self.world_frame, self.world_frame)

    def effective_mass(self, q: np.ndarray, p_KC: np.ndarray, direction_W: np.ndarray) -> float:
        """The arm's reflected mass (kg) at point C of K (p_KC, m) along unit ``direction_W``.

        m = 1 / (uᵀ J M⁻¹ Jᵀ u), with J the translational Jacobian of C and M the joint-space mass matrix:
        the mass a push along u at C feels, the motors left out.
        """
        row, response = self._push(q, p_KC, direction_W)
        return float(1.0 / (row @ response))

    def impulse_response(self, q: np.ndarray, p_KC: np.ndarray, direction_W: np.ndarray) -> np.ndarray:
        """Joint velocity change (rad/s per N·s) of a unit impulse along ``direction_W`` at point C of K
        (p_KC, m): M⁻¹ Jᵀ u, the motors left out (as the cutting model applies a cut's impulse)."""
        return self._push(q, p_KC, direction_W)[1]

    def _push(self, q: np.ndarray, p_KC: np.ndarray, direction_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """uᵀ J (the row that maps joint velocities to C's speed along u) and M⁻¹ Jᵀ u, for point C fixed in K
        (p_KC, m) and unit ``direction_W``."""
        self.set_q(q)
        jacobian = self.plant.CalcJacobianTranslationalVelocity(
            self.context, JacobianWrtVariable.kV, self.katana_frame, np.asarray(p_KC, dtype=float),
            self.world_frame, self.world_frame)
        row = np.asarray(direction_W, dtype=float) @ jacobian
        return row, np.linalg.solve(self.plant.CalcMassMatrix(self.context), row)

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Joint torques (N·m) that realise accelerations ``a`` (rad/s²) at state (q, v), gravity included."""
        self.set_q(q, v)
        self._forces.SetZero()
        self.plant.CalcForceElementsContribution(self.context, self._forces)
        return self.plant.CalcInverseDynamics(self.context, a, self._forces)
