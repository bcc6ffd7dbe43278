"""kto's swing QP solved joint by joint (DAQP) gives Drake's KinematicTrajectoryOptimization answer."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.math import BsplineBasis
from pydrake.planning import KinematicTrajectoryOptimization
from pydrake.trajectories import BsplineTrajectory

import fruitninja.planning.motion as motion
from fruitninja.planning.motion import ArmState, MotionLimits, small_qp
from fruitninja.planning.spline_qp import PathBound, SplineQp, derivative_matrix


@pytest.fixture(scope="module")
def limits(ninja) -> MotionLimits:
    return MotionLimits.for_arm(ninja, 0.9)


def swing_problem(limits: MotionLimits, rng: np.random.Generator, cuts: int = 1, moving: bool = False,
                  cut_speed: float = 1.0, anchors: int = 0) -> SplineQp:
    """A swing like kto's: from the arm's state, through ``cuts`` pinned cut states, to rest near a pose. The
    cut states lie on a smooth reference spline within the limits, so a spline exists (unless ``cut_speed``
    scales their speeds past what the arm has)."""
    whole = float(rng.uniform(1.2, 2.2))
    q0 = rng.uniform(0.5 * limits.q_lower, 0.5 * limits.q_upper)
    count = int(np.clip(np.ceil(12 * whole) + 2 * cuts + 4, 10, 40))
    s = np.linspace(0.0, 1.0, count)[:, None]
    points = q0 + rng.uniform(-0.4, 0.4, 7) * (1.0 - np.cos(np.pi * s)) / 2
    points[:3], points[-3:] = points[0], points[-1]
    reference = BsplineTrajectory(BsplineBasis(4, (np.array(_knots(count)) * whole).tolist()),
                                  [p.reshape(-1, 1) for p in points])
    velocity, acceleration = reference.MakeDerivative(1), reference.MakeDerivative(2)
    # A moving start: the swing takes over the reference a fifth of the way along.
    begin = 0.2 * whole if moving else 0.0
    duration = whole - begin
    start = ArmState(reference.value(begin)[:, 0], velocity.value(begin)[:, 0], acceleration.value(begin)[:, 0])
    bounds = []
    for i in range(cuts):
        t = begin + duration * (0.3 + 0.4 * i / max(cuts - 1, 1))
        bounds += [PathBound.pin(t - begin, 0, reference.value(t)[:, 0]),
                   PathBound.pin(t - begin, 1, cut_speed * velocity.value(t)[:, 0])]
    rest = reference.value(whole)[:, 0]
    bounds += [PathBound(duration, 0, rest - 0.1, rest + 0.1), PathBound.pin(duration, 1, np.zeros(7)),
               PathBound.pin(duration, 2, np.zeros(7))]
    for _ in range(anchors):
        t = begin + float(rng.uniform(0.1, 0.9)) * duration
        q = reference.value(t)[:, 0]
        bounds.append(PathBound(t - begin, 0, q - 0.03, q + 0.03))
    count = int(np.clip(np.ceil(12 * duration) + 2 * cuts + 4, 10, 40))
    return SplineQp(count, duration, start, tuple(bounds), limits)


def _knots(count: int) -> list[float]:
    return list(KinematicTrajectoryOptimization(1, count, 4).basis().knots())


def control_points(spline) -> np.ndarray:
    return np.array(spline.control_points())[:, :, 0]


@pytest.mark.parametrize("case", range(12))
def test_joint_by_joint_gives_the_same_spline_as_drakes_program(limits, case):
    rng = np.random.default_rng(case)
    problem = swing_problem(limits, rng, cuts=1 + case % 3, moving=case % 2 == 1, anchors=case % 4 // 2)
    found, spline = problem.solve_per_joint()
    reference = problem.solve_with_kto()
    assert found is True
    assert reference is not None
    if reference is not None:
        assert control_points(spline) == pytest.approx(control_points(reference), abs=1e-4)
        assert spline.end_time() == pytest.approx(reference.end_time())
        times = np.linspace(0.0, problem.duration_s, 50)
        assert spline.vector_values(times) == pytest.approx(reference.vector_values(times), abs=1e-4)


def test_the_spline_keeps_every_constraint(limits):
    problem = swing_problem(limits, np.random.default_rng(7), cuts=2, moving=True)
    found, spline = problem.solve_per_joint()
    assert found
    T = problem.duration_s
    start_v, start_a = spline.MakeDerivative(1), spline.MakeDerivative(2)
    assert spline.value(0.0)[:, 0] == pytest.approx(problem.start.q, abs=1e-9)
    assert start_v.value(0.0)[:, 0] == pytest.approx(problem.start.v, abs=1e-7)
    assert start_a.value(0.0)[:, 0] == pytest.approx(problem.start.a, abs=1e-6)
    derivatives = (spline, start_v, start_a)
    for bound in problem.bounds:
        value = derivatives[bound.order].value(bound.time_s)[:, 0]
        assert np.all(value >= bound.lower - 1e-6) and np.all(value <= bound.upper + 1e-6)
    points = control_points(spline)
    assert np.all(points >= limits.q_lower - 1e-9) and np.all(points <= limits.q_upper + 1e-9)
    for order, limit in ((1, T * limits.v_limit), (2, T**2 * limits.a_limit)):
        assert np.all(np.abs(derivative_matrix(problem.count, order) @ points) <= limit + 1e-6)


def test_a_cut_faster_than_the_arm_has_no_spline(limits):
    problem = swing_problem(limits, np.random.default_rng(3), cut_speed=8.0)
    assert problem.solve_per_joint() == (False, None)
    assert problem.solve_with_kto() is None
    assert problem.solve() is None


def test_a_start_outside_the_speed_limits_has_no_spline(limits):
    """The start's speed fixes the first control points: a start already over a limit is no spline, as
    Drake's program says, although no joint's free variables enter that constraint."""
    problem = swing_problem(limits, np.random.default_rng(4))
    fast_start = ArmState(problem.start.q, 1.5 * limits.v_limit, np.zeros(7))
    problem = SplineQp(problem.count, problem.duration_s, fast_start, problem.bounds, limits)
    assert problem.solve_per_joint() == (False, None)
    assert problem.solve_with_kto() is None


def test_without_a_clear_answer_from_daqp_drakes_program_decides(limits, monkeypatch):
    problem = swing_problem(limits, np.random.default_rng(5), cuts=2)
    expected = problem.solve_with_kto()
    assert expected is not None
    iteration_limit = -4
    monkeypatch.setattr(motion.daqp, "solve", lambda *args, **kwargs: (None, None, iteration_limit, {}))
    assert problem.solve_per_joint() == (None, None)
    assert control_points(problem.solve()) == pytest.approx(control_points(expected), abs=1e-9)


@pytest.mark.parametrize("count", [10, 23, 40])
def test_the_derivative_matrix_gives_drakes_derivative_control_points(count):
    rng = np.random.default_rng(count)
    points = rng.normal(size=count)
    spline = BsplineTrajectory(KinematicTrajectoryOptimization(1, count, 4).basis(),
                               [np.array([[p]]) for p in points])
    for order in (1, 2):
        expected = [float(p[0, 0]) for p in spline.MakeDerivative(order).control_points()]
        assert derivative_matrix(count, order) @ points == pytest.approx(expected, abs=1e-9)


def test_small_qp_answers_as_clarabel_does():
    """A random strictly convex QP with two-sided rows, equalities and simple bounds."""
    from pydrake.solvers import ClarabelSolver, MathematicalProgram

    rng = np.random.default_rng(11)
    n = 12
    root = rng.normal(size=(n, n))
    hessian, linear = root @ root.T + np.eye(n), rng.normal(size=n)
    matrix = rng.normal(size=(8, n))
    lower, upper = -np.abs(rng.normal(size=8)), np.abs(rng.normal(size=8))
    equal = np.zeros(8, dtype=bool)
    equal[:2] = True
    upper[:2] = lower[:2]
    x = small_qp(hessian, linear, matrix, lower, upper, equal, np.full(n, -0.5), np.full(n, 0.5))
    prog = MathematicalProgram()
    z = prog.NewContinuousVariables(n)
    prog.AddQuadraticCost(hessian, linear, z, is_convex=True)
    prog.AddLinearConstraint(matrix, lower, upper, z)
    prog.AddBoundingBoxConstraint(-0.5, 0.5, z)
    result = ClarabelSolver().Solve(prog)
    assert result.is_success()
    assert x == pytest.approx(result.GetSolution(z), abs=1e-6)
    # Rows no x can keep.
    assert small_qp(hessian, linear, np.vstack([matrix[:1], -matrix[:1]]), np.array([1.0, 1.0]),
                    np.array([2.0, 2.0])) is None
