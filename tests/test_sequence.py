"""The search over sequences of cuts (``planning.sequence``) on a small made-up problem, where which cut
time each fruit gets, and in which order, decides how many fruit are cut."""

from __future__ import annotations

import numpy as np

from fruitninja.planning.motion import ArmState
from fruitninja.planning.sequence import Candidate, Node, Tail, Transition, search
from fruitninja.planning.types import FruitPrediction

REST = ArmState.at_rest(np.zeros(7))


def _fruit(fruit_id: int) -> FruitPrediction:
    return FruitPrediction(fruit_id=fruit_id, reference_time_s=0.0, position_W=np.zeros(3),
                           velocity_W=np.zeros(3))


class CutState:
    """Just what the search reads of a cut state."""

    def __init__(self, time_s: float):
        self.time_s = time_s
        self.q, self.qdot = np.zeros(7), np.zeros(7)
        self.speed_ratio = 1.5


class Problem:
    """Fruit 0 can be cut at 0.5 s (its best moment) or at 1.0 s; fruit 1 only at 1.3 s, and only right after
    fruit 0's cut at 1.0 s (from the start, or after the cut at 0.5 s, the arm cannot get there)."""

    def __init__(self):
        self.fruits = [_fruit(0), _fruit(1)]
        self.times = {0: [0.5, 1.0], 1: [1.3]}
        self.made: list[tuple[int, float]] = []

    def options(self, node: Node, fruit: FruitPrediction):
        for time_s in self.times[fruit.fruit_id]:
            if time_s > node.time_s:
                yield self._candidate(fruit, time_s)

    def alternatives(self, node: Node, fruit: FruitPrediction, around_s: float, gap_s: float):
        times = [t for t in self.times[fruit.fruit_id] if t > node.time_s and abs(t - around_s) >= gap_s]
        for time_s in sorted(times, key=lambda t: abs(t - around_s)):
            yield self._candidate(fruit, time_s)

    def _candidate(self, fruit: FruitPrediction, time_s: float) -> Candidate:
        self.made.append((fruit.fruit_id, time_s))
        return Candidate(fruit=fruit, cut=CutState(time_s), confidence=None, chance=1.0, key=(fruit.fruit_id, time_s))

    def transitions(self, node: Node, candidate: Candidate) -> list[Transition]:
        origin = node.last.key if node.steps else None
        reachable = candidate.fruit_id == 0 or origin == (0, 1.0)
        return [Transition(kind="direct", start_s=node.time_s, segments=(), stop_segments=0,
                           swing_start_s=node.time_s, conflicts=frozenset())] if reachable else []

    def tail(self, node: Node) -> Tail | None:
        return Tail(start_s=node.time_s, segments=(), conflicts=frozenset())

    def note(self, fruit_id: int, category: str, text: str) -> None:
        pass

    def describe(self, object_ids: list[int]) -> str:
        return ", ".join(f"fruit {i}" for i in object_ids)


def test_with_several_fruit_a_later_moment_of_one_fruit_is_weighed_for_the_others():
    """The first reachable cut of fruit 0 (0.5 s) leaves fruit 1 out of reach; the search also tries fruit
    0 at another moment of its flight (1.0 s), after which fruit 1 can be cut, and prefers that sequence."""
    problem = Problem()
    root = Node(steps=(), cut=frozenset(), state=REST, time_s=0.0, value=0.0)
    found = search(problem, root, problem.fruits)
    assert [(s.candidate.fruit_id, s.candidate.time_s) for s in found.best.steps] == [(0, 1.0), (1, 1.3)]
    # One fruit alone gets its first reachable moment, as before.
    alone = search(problem, root, problem.fruits[:1])
    assert [(s.candidate.fruit_id, s.candidate.time_s) for s in alone.best.steps] == [(0, 0.5)]


class TooSoonProblem(Problem):
    """Fruit 0 scores best at 1.0 s, then at 0.3, 0.35 and 0.4 s, which no motion reaches in time, then at 0.7 s;
    fruit 1 can be cut only at 1.3 s, right after fruit 0's cut at 0.7 s."""

    def __init__(self):
        super().__init__()
        self.times = {0: [1.0, 0.3, 0.35, 0.4, 0.7], 1: [1.3]}

    def transitions(self, node: Node, candidate: Candidate) -> list[Transition]:
        origin = node.last.key if node.steps else None
        reachable = (candidate.fruit_id == 0 and candidate.time_s >= 0.7
                     or candidate.fruit_id == 1 and origin == (0, 0.7))
        return [Transition(kind="direct", start_s=node.time_s, segments=(), stop_segments=0,
                           swing_start_s=node.time_s, conflicts=frozenset())] if reachable else []


def test_another_moment_is_tried_nearest_the_first_reachable_one_first():
    """The better-scoring moments of fruit 0 that no motion reaches (0.3–0.4 s) do not use up the tries of
    another moment: 0.7 s, the nearest to its first reachable cut (1.0 s) at least ALTERNATIVE_GAP_S away,
    is tried first, and with it fruit 1 is cut too."""
    problem = TooSoonProblem()
    root = Node(steps=(), cut=frozenset(), state=REST, time_s=0.0, value=0.0)
    found = search(problem, root, problem.fruits)
    assert [(s.candidate.fruit_id, s.candidate.time_s) for s in found.best.steps] == [(0, 0.7), (1, 1.3)]
    assert (0, 0.3) not in problem.made


class EitherProblem(Problem):
    """Fruit 0 (chance 0.8) and fruit 1 (chance 0.9) can each be cut from the start, never both; fruit 2 only
    right after fruit 1."""

    def __init__(self):
        self.fruits = [_fruit(0), _fruit(1), _fruit(2)]
        self.chances = {0: 0.8, 1: 0.9, 2: 0.9}

    def options(self, node: Node, fruit: FruitPrediction):
        time_s = {0: 0.5, 1: 0.6, 2: 0.9}[fruit.fruit_id]
        if time_s > node.time_s:
            yield Candidate(fruit=fruit, cut=CutState(time_s), confidence=None, chance=self.chances[fruit.fruit_id],
                            key=(fruit.fruit_id, time_s))

    def alternatives(self, node: Node, fruit: FruitPrediction, around_s: float, gap_s: float):
        return iter(())  # one moment per fruit

    def transitions(self, node: Node, candidate: Candidate) -> list[Transition]:
        origin = node.last.fruit_id if node.steps else None
        reachable = origin is None and candidate.fruit_id in (0, 1) or origin == 1 and candidate.fruit_id == 2
        return [Transition(kind="direct", start_s=node.time_s, segments=(), stop_segments=0,
                           swing_start_s=node.time_s, conflicts=frozenset())] if reachable else []


def test_the_fruit_the_swing_under_way_is_aimed_at_is_given_up_only_for_a_clearly_better_sequence():
    """Fruit 0 and fruit 1 are near equals: with a swing under way at fruit 0 the search keeps to it rather
    than braking for fruit 1; once fruit 1 brings fruit 2 with it (a whole slice more), it switches."""
    problem = EitherProblem()
    root = Node(steps=(), cut=frozenset(), state=REST, time_s=0.0, value=0.0)
    two = problem.fruits[:2]
    assert [s.candidate.fruit_id for s in search(problem, root, two).best.steps] == [1]
    assert [s.candidate.fruit_id for s in search(problem, root, two, under_way=frozenset({0})).best.steps] == [0]
    both = search(problem, root, problem.fruits, under_way=frozenset({0}))
    assert [s.candidate.fruit_id for s in both.best.steps] == [1, 2]
