"""The cut-state solver's quick check of a paired cut (two fruit on one stroke) before it is solved."""

from __future__ import annotations

import numpy as np
import pytest

from fruitninja.planning.intercept import (
    BLADE_REGION_Y_K,
    EDGE_CONE_DEG,
    PARTNER_DEPTH_M,
    PARTNER_INSET_M,
    PARTNER_PLANE_M,
    PLANE_TOLERANCE_M,
    TOUCH_TOLERANCE_M,
    CutStateSolver,
)
from fruitninja.planning.motion import MotionLimits


@pytest.fixture(scope="module")
def solver(ninja) -> CutStateSolver:
    return CutStateSolver(ninja, MotionLimits.for_arm(ninja, 0.9), 3.0)


def _tilted(axis: np.ndarray, angle: float, rng: np.random.Generator) -> np.ndarray:
    """A unit vector ``angle`` (rad) from the unit ``axis``, about a random perpendicular."""
    side = np.cross(axis, rng.normal(size=3))
    side /= np.linalg.norm(side)
    return np.cos(angle) * axis + np.sin(angle) * side


def _pair_on_blade(ninja, rng: np.random.Generator) -> tuple[np.ndarray, float, np.ndarray, tuple[np.ndarray, float]]:
    """A pair that a random blade pose meets exactly as a paired cut state must (so the pose solves it):
    fruit centre, radius, an edge direction within the cone of that pose's edge normal, and the partner."""
    q = ninja.home_q + rng.uniform(-0.6, 0.6, size=ninja.num_joints)
    X_WK = ninja.katana_pose(q)
    radius, partner_radius = rng.uniform(0.04, 0.1, size=2)
    edge_x = ninja.blade.edge_x
    fruit_K = np.array([edge_x + radius + rng.uniform(-TOUCH_TOLERANCE_M, TOUCH_TOLERANCE_M),
                        rng.uniform(*BLADE_REGION_Y_K), rng.uniform(-PLANE_TOLERANCE_M, PLANE_TOLERANCE_M)])
    partner_K = np.array([edge_x + partner_radius - rng.uniform(*PARTNER_DEPTH_M),
                          rng.uniform(BLADE_REGION_Y_K[0] + PARTNER_INSET_M, BLADE_REGION_Y_K[1] - PARTNER_INSET_M),
                          rng.uniform(-PARTNER_PLANE_M, PARTNER_PLANE_M)])
    edge_W = X_WK.rotation().matrix()[:, 0]
    direction = _tilted(edge_W, rng.uniform(0.0, np.radians(EDGE_CONE_DEG)), rng)
    return X_WK.multiply(fruit_K), radius, direction, (X_WK.multiply(partner_K), partner_radius)


def test_a_pair_some_blade_pose_meets_is_never_ruled_out(ninja):
    """The check is a necessary condition: every pair placed on a blade pose as the constraints ask passes."""
    rng = np.random.default_rng(7)
    for _ in range(300):
        p_cut, radius, direction, also = _pair_on_blade(ninja, rng)
        assert CutStateSolver._pair_fits_blade(p_cut, radius, direction, also)


def test_pairs_the_edge_cannot_meet_are_ruled_out_and_the_solver_agrees(ninja, solver, monkeypatch):
    """A partner straight ahead of the edge (along the swing) or farther apart than the blade is long: ruled
    out without a solve, and the full solve (the check bypassed) finds no configuration either; a pair side
    by side along the blade is solved."""
    p_cut = ninja.katana_pose(ninja.home_q).multiply(np.array([0.1, -0.25, 0.0]))
    direction = np.array([0.0, 0.0, 1.0])
    along_blade = -ninja.katana_pose(ninja.home_q).rotation().matrix()[:, 1]
    ahead = (p_cut + 0.15 * direction, 0.07)
    apart = (p_cut + 0.6 * along_blade, 0.07)
    for also in (ahead, apart):
        assert not CutStateSolver._pair_fits_blade(p_cut, 0.07, direction, also)
    beside = (p_cut + 0.16 * along_blade - 0.012 * direction, 0.07)
    assert CutStateSolver._pair_fits_blade(p_cut, 0.07, direction, beside)
    monkeypatch.setattr(CutStateSolver, "_pair_fits_blade", staticmethod(lambda *args: True))
    for also in (ahead, apart):
        assert solver._solve_cut_ik(p_cut, 0.07, direction, ninja.home_q, ninja.home_q, also) is None
    assert solver._solve_cut_ik(p_cut, 0.07, direction, ninja.home_q, ninja.home_q, beside) is not None
