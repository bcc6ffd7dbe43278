"""``kto``: one ``KinematicTrajectoryOptimization`` per swing, through every cut state of the swing.

The swing's duration is fixed (from the arm's state at its start to rest after its last cut), so each cut
state is pinned at its cut's normalised time s_i = (t_i − t_start)/T with Drake's path constraints:
position r(s_i) = q_i and velocity ṙ(s_i) = T·q̇_i. The start pins the arm's position, velocity and
acceleration (a re-target continues the motion without a jump); the end is at rest at the pose the search
found clear. With the duration fixed every constraint is linear in the control points: the speed and
acceleration limits bound the control points of the spline's derivatives (by the convex-hull property of
B-splines, the whole curve then keeps them), so with the path-energy cost the problem is a convex QP. No
constraint couples two joints, so it is solved joint by joint with an active-set method in well under a
millisecond (``spline_qp``; Drake's program, solved whole with Clarabel, is its definition and fallback). The
segment chain the search found (``ik``'s swing) is the fallback: a spline that would pass too close to a
fruit is pulled towards the chain where it strays, once; if it still fails a check the chain is used and
the plan says so.
"""

from __future__ import annotations

import numpy as np
from pydrake.trajectories import BsplineTrajectory

from fruitninja.planning.clearance import BladeSweep
from fruitninja.planning.motion import ArmState, Segment, chain_trajectory, sample_trajectory
from fruitninja.planning.sequence import Candidate
from fruitninja.planning.spline_qp import PathBound, SplineQp
from fruitninja.planning.wave import PlanningRound, WavePlanner

CONTROL_POINTS_PER_SECOND = 12.0
"""Control points per second of swing (plus two per cut, at least ``MIN_CONTROL_POINTS``)."""
MIN_CONTROL_POINTS = 10
MAX_CONTROL_POINTS = 40

LEAD_SHARES = (0.0, 0.3, 0.6, 1.0)
"""From rest, the spline may start earlier than the chain's swing by these shares of the chain's approach
(tried in turn, as far as the wait before the swing allows)."""

END_EXTENSION_SHARE = 0.5
END_EXTENSION_MIN_S = 0.1
END_POSE_TOLERANCE_RAD = 0.1
"""The spline takes this share of the chain's last segment longer (at least END_EXTENSION_MIN_S) to come to
rest, within END_POSE_TOLERANCE_RAD (rad) of the chain's resting pose."""

ANCHOR_TOLERANCE_RAD = 0.03
"""Where the spline strays too close to a fruit, it is held within this (rad) of the chain and solved again."""

CHECK_SAMPLES_PER_SECOND = 200.0
"""Density of the spline's limit and clearance checks (per s)."""


class KtoPlanner(WavePlanner):
    """Kinematic trajectory optimisation of each swing through its cut states."""

    name = "kto"

    def make_trajectory(self, problem: PlanningRound, start_s: float, segments: list[Segment],
                        cuts: list[Candidate], exact_end: bool = False) -> tuple[object, float, float, str]:
        """The optimised B-spline through the swing's cut states, with its start and end times (s); the
        segment chain when no spline passes every check. With ``exact_end`` (the chain ends at a ready pose)
        the spline must come to rest exactly there, as soon as the chain does.

        A spline has continuous acceleration where the chain steps it, so it may need more time: from rest it
        may start earlier (into the wait before the chain's swing) and it may take a little longer to come to
        rest, near the chain's resting pose.
        """
        chain = chain_trajectory(segments)
        chain_duration = float(sum(s.duration for s in segments))
        resting = problem.start.resting
        lead_room = max(start_s - problem.now_s, 0.0) if resting else 0.0
        approach = cuts[0].time_s - start_s
        settle = 0.0 if exact_end else max(END_EXTENSION_MIN_S, END_EXTENSION_SHARE * segments[-1].duration)
        tolerance = 0.0 if exact_end else END_POSE_TOLERANCE_RAD
        first = ArmState.at_rest(segments[0].start.q) if resting else segments[0].start
        found = "no spline within the limits passes its cut states"
        for share in LEAD_SHARES:
            lead = min(lead_room, share * approach)
            spline_start = start_s - lead
            duration = chain_duration + lead + settle
            anchors: list[float] = []
            for _ in range(2):
                spline = self._optimise(first, segments[-1].end.q, spline_start, duration, cuts, chain, start_s,
                                        anchors, tolerance)
                if spline is None:
                    break
                times, q, v, a = sample_trajectory(spline, duration, CHECK_SAMPLES_PER_SECOND)
                if not (self.limits.kinematics_ok(q, v, a)
                        and self.limits.torques_ok(self.ninja, q[::4], v[::4], a[::4])):
                    found = "the optimised spline broke a joint limit"
                    break
                too_close = self._too_close(problem, spline_start, times, q, cuts)
                if not len(too_close):
                    return spline, spline_start, spline_start + duration, ""
                found = "the optimised spline passed too close to a fruit"
                anchors = sorted(set(anchors) | {float(t) for t in too_close})
        note = f"{found}: the segment chain through the same cut states is used"
        return chain, start_s, start_s + chain_duration, note

    def _optimise(self, first: ArmState, rest_q: np.ndarray, spline_start_s: float, duration: float,
                  cuts: list[Candidate], chain, chain_start_s: float, anchors: list[float],
                  end_tolerance_rad: float = END_POSE_TOLERANCE_RAD) -> BsplineTrajectory | None:
        """Solve the swing's QP (see the module) from ``first`` at ``spline_start_s`` for ``duration`` s,
        ending at rest within ``end_tolerance_rad`` (rad) of ``rest_q``; None when it has no solution."""
        n = self.ninja.num_joints
        count = int(np.clip(np.ceil(CONTROL_POINTS_PER_SECOND * duration) + 2 * len(cuts) + 4,
                            MIN_CONTROL_POINTS, MAX_CONTROL_POINTS))
        bounds = []
        for cut in cuts:
            local = cut.time_s - spline_start_s
            bounds += [PathBound.pin(local, 0, cut.cut.q), PathBound.pin(local, 1, cut.cut.qdot)]
        bounds += [PathBound(duration, 0, rest_q - end_tolerance_rad, rest_q + end_tolerance_rad),
                   PathBound.pin(duration, 1, np.zeros(n)), PathBound.pin(duration, 2, np.zeros(n))]
        for t in anchors:
            q_chain = chain.value(np.clip(t - chain_start_s, 0.0, chain.end_time()))[:, 0]
            bounds.append(PathBound(t - spline_start_s, 0, q_chain - ANCHOR_TOLERANCE_RAD,
                                    q_chain + ANCHOR_TOLERANCE_RAD))
        return SplineQp(count, duration, first, tuple(bounds), self.limits).solve()

    def _too_close(self, problem: PlanningRound, start_s: float, times: np.ndarray, q: np.ndarray,
                   cuts: list[Candidate]) -> np.ndarray:
        """Sim times (s) where the spline's blade comes too close to an object it must keep clear of."""
        picked = slice(None, None, 2)
        rotations, origins = self.ninja.katana_poses(q[picked])
        sweep = BladeSweep(start_s + times[picked], rotations, origins)
        cut_time = {cut.fruit_id: cut.time_s for cut in cuts}
        bad = np.zeros(len(sweep.times), dtype=bool)
        for obj in problem.objects:
            if obj.fruit_id in cut_time:
                bad |= self.clearance.too_close_to_target(sweep, obj, cut_time[obj.fruit_id])
            else:
                bad |= self.clearance.gaps(sweep, obj) < self.clearance.margins(sweep, obj)
        return sweep.times[bad]
