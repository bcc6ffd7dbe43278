"""scripts/arcade_ceiling.py: the joints' least move times and the longest chain of cuts."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from fruitninja.planning.motion import MotionLimits

_SPEC = importlib.util.spec_from_file_location(
    "arcade_ceiling", Path(__file__).resolve().parents[1] / "scripts" / "arcade_ceiling.py")
ceiling = importlib.util.module_from_spec(_SPEC)
sys.modules.setdefault("arcade_ceiling", ceiling)  # its dataclasses look their module up
_SPEC.loader.exec_module(ceiling)


def _reachable_in(dq: float, v0: float, v1: float, v_limit: float, a_limit: float, duration: float) -> bool:
    """Brute force: whether a motion of ``duration`` s whose acceleration each step is +a_limit, 0 or -a_limit
    (speed kept within ``v_limit``) moves dq from v0 to v1 (to within a speed step and 5 mm): the least and
    most displacement that reaches each speed of the grid, stepped forward."""
    steps = 600
    dt = duration / steps
    step_speed = a_limit * dt
    speeds = np.arange(-v_limit, v_limit + 1e-12, step_speed)
    lowest = np.full(len(speeds), np.inf)
    highest = np.full(len(speeds), -np.inf)
    start = int(np.argmin(np.abs(speeds - v0)))
    lowest[start] = highest[start] = 0.0
    for _ in range(steps):
        new_low, new_high = np.full_like(lowest, np.inf), np.full_like(highest, -np.inf)
        for shift in (-1, 0, 1):
            source = np.arange(max(0, -shift), min(len(speeds), len(speeds) - shift))
            target = source + shift
            move = 0.5 * (speeds[source] + speeds[target]) * dt
            new_low[target] = np.minimum(new_low[target], lowest[source] + move)
            new_high[target] = np.maximum(new_high[target], highest[source] + move)
        lowest, highest = new_low, new_high
    end = int(np.argmin(np.abs(speeds - v1)))
    return bool(lowest[end] - 0.005 <= dq <= highest[end] + 0.005)


@pytest.mark.parametrize(("dq", "v0", "v1"), [(1.0, 0.0, 0.0), (2.0, 0.5, -0.5), (-0.4, 1.0, 1.0), (0.1, 1.4, 0.0)])
def test_the_least_move_time_is_the_least(dq, v0, v1):
    """No motion within the limits is quicker than ``joint_move_times_s``, and one takes barely longer."""
    v_limit, a_limit = 1.5, 6.0
    least = float(ceiling.joint_move_times_s(dq, v0, v1, v_limit, a_limit))
    assert np.isfinite(least) and least > 0.0
    assert _reachable_in(dq, v0, v1, v_limit, a_limit, 1.02 * least + 0.005)
    assert not _reachable_in(dq, v0, v1, v_limit, a_limit, 0.95 * least - 0.005)


@pytest.mark.parametrize(("dq", "v0", "v1", "duration"), [
    (1.0, 0.0, 0.0, 1.2), (1.0, 0.0, 0.0, 0.5), (2.0, 0.5, -0.5, 2.0), (0.1, 1.4, 1.4, 0.3), (0.1, 1.4, 1.4, 0.9),
    (-0.4, 1.0, 1.0, 0.8), (0.3, 1.2, -1.2, 0.45), (0.3, 1.2, -1.2, 0.3)])
def test_a_move_in_exactly_the_time_given_is_judged_as_brute_force_finds(dq, v0, v1, duration):
    """``joint_moves_in`` answers as a search over every course of full, zero or reversed acceleration does,
    also where the least time is shorter than the time given but no course arrives that late (a joint kept
    fast through a short move: 0.1 rad at 1.4 rad/s in 0.3 s)."""
    v_limit, a_limit = 1.5, 6.0
    expected = _reachable_in(dq, v0, v1, v_limit, a_limit, duration)
    assert bool(ceiling.joint_moves_in(np.array([dq]), np.array([v0]), np.array([v1]), np.array(duration),
                                       np.array([v_limit]), np.array([a_limit]))) == expected
    least = float(ceiling.joint_move_times_s(dq, v0, v1, v_limit, a_limit))
    if (dq, v0, v1, duration) == (0.1, 1.4, 1.4, 0.3):
        assert least < duration and not expected


def test_the_longest_chain_takes_one_cut_per_fruit_and_only_reachable_steps(ninja):
    """Three fruit: two whose cuts the arm can reach one after the other, a third too far from both in too
    little time; a fruit offered twice is cut once."""
    limits = MotionLimits.for_arm(ninja, 0.9)
    home = ninja.home_q
    still = np.zeros(7)
    near = home + np.array([0.3, 0, 0, 0, 0, 0, 0])
    far = home + np.array([-2.0, 0, 0, 0, 0, 0, 0])
    options = [ceiling.CutOption(0, 1.0, home.copy(), still), ceiling.CutOption(0, 1.5, home.copy(), still),
               ceiling.CutOption(1, 1.6, near, still), ceiling.CutOption(2, 1.7, far, still)]
    chain = ceiling.longest_chain(sorted(options, key=lambda o: o.time_s), home, {0: 0.0, 1: 0.0, 2: 0.0}, limits)
    assert [(o.fruit_id, o.time_s) for o in chain] in ([(0, 1.0), (1, 1.6)], [(0, 1.5), (1, 1.6)])
    late = ceiling.longest_chain(options, home, {0: 0.0, 1: 1.59, 2: 0.0}, limits)
    assert [o.fruit_id for o in late] == [0, 1]  # fruit 1 reached from fruit 0's cut, not from rest
    alone = ceiling.longest_chain(options[3:], home, {2: 0.0}, limits)
    assert [o.fruit_id for o in alone] == [2]


def test_a_chain_step_must_arrive_when_its_cut_is_due(ninja):
    """Two cuts 0.1 s apart with joint A1 at 1.4 rad/s through both: 0.05 rad between them is less than A1
    covers at that speed in 0.1 s even braking hard, so the second is out of the chain though its least time
    (0.036 s) fits; 0.14 rad is covered."""
    limits = MotionLimits.for_arm(ninja, 0.9)
    home = ninja.home_q
    moving = np.array([1.4, 0, 0, 0, 0, 0, 0])
    first = ceiling.CutOption(0, 1.0, home.copy(), moving)
    ready = {0: 0.0, 1: 0.0}
    too_near = ceiling.CutOption(1, 1.1, home + 0.05 * np.eye(7)[0], moving)
    in_step = ceiling.CutOption(1, 1.1, home + 0.14 * np.eye(7)[0], moving)
    assert [o.fruit_id for o in ceiling.longest_chain([first, too_near], home, ready, limits)] in ([0], [1])
    assert [o.fruit_id for o in ceiling.longest_chain([first, in_step], home, ready, limits)] == [0, 1]


def test_the_first_cut_is_reached_from_the_start_pose(ninja):
    """A cut at home 0.3 s after its fruit is ready: reached from rest at home, not from rest at the edge-up
    pose (the wrist turns the blade over first, most of a second), whose own cut there is reached instead."""
    from fruitninja.models import EDGE_UP_Q

    limits = MotionLimits.for_arm(ninja, 0.9)
    still = np.zeros(7)
    at_home = ceiling.CutOption(0, 0.4, ninja.home_q.copy(), still)
    edge_up = ceiling.CutOption(1, 0.45, np.array(EDGE_UP_Q), still)
    ready = {0: 0.1, 1: 0.1}
    from_home = ceiling.longest_chain([at_home, edge_up], ninja.home_q, ready, limits)
    from_edge_up = ceiling.longest_chain([at_home, edge_up], np.array(EDGE_UP_Q), ready, limits)
    assert [o.fruit_id for o in from_home] == [0]
    assert [o.fruit_id for o in from_edge_up] == [1]


def test_an_unknown_start_pose_is_refused(capsys):
    with pytest.raises(SystemExit) as refused:
        ceiling.main(["--start-pose", "sideways"])
    assert refused.value.code == 2
    assert "--start-pose" in capsys.readouterr().err
