"""Which fruit to cut, and in which order: a beam search over sequences of cuts.

A sequence starts at the arm's state and visits cut states in time order. Between two cuts the arm either
moves straight on (``direct``: one continuous swing through both, a combo) or comes to rest, waits, and
swings again (``fresh``). A motion may also pass through other fruit on its way, edge first and fast
enough to cut them (swept cuts: several fruit in one stroke, as a player swipes through fruit side by side);
those count as cut by that step. Each partial sequence is extended by every fruit not yet in it, at that fruit's
best-scoring cut time that is still reachable; the best ``BEAM_WIDTH`` partial sequences of each length are
kept. A sequence's value is its expected number of slices (each cut's chance from its speed and angle
margins and how well its cut point is known), with the margins and an early finish as tie-breakers.

The search does not know how motions are made or checked: ``SequenceProblem`` answers that (our planners
implement it), so the search itself is a small piece of code that can be read on its own.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from fruitninja.planning.clearance import CLEAR, BladeSweep, Harm
from fruitninja.planning.commit import CutConfidence
from fruitninja.planning.intercept import CutState
from fruitninja.planning.motion import ArmState, Segment
from fruitninja.planning.types import FruitPrediction, ReadyCut

BEAM_WIDTH = 6
"""Partial sequences kept at each length."""

MIN_CUT_GAP_S = 0.06
"""Two cuts of one sequence lie at least this far apart in time (s)."""

MAX_TRANSITION_TRIES = 6
MAX_FIRST_CUT_TRIES = 7
"""Cut times of one fruit tried (each with a feasible cut state) when extending a partial sequence, and
when it is the first cut. A cut after another is often reachable only at a later moment than the fruit's
best-scoring ones (the arm needs time to get there): 6 instead of 3 tries sliced 1–4 more fruit per 10
episodes of each wave (oracle, seeds 0–9), 10 no more than 6."""

TOO_SOON_TRY_DISCOUNT = 0.5
"""What a first cut's try that no motion reaches in time gives back of its count (see ``extend``)."""

ALTERNATIVE_GAP_S = 0.25
ALTERNATIVE_TRIES = 3
"""With several fruit in view, a fruit's cut is also tried at another moment at least ALTERNATIVE_GAP_S (s)
from its first reachable one (up to ALTERNATIVE_TRIES more cut times, the nearest to that one first: tried in
the order of their scores, held-out ``wave-3`` from the camera sliced 17 / 17 of 30 fruit, nearest first
21 / 20)."""

SIMILAR_SWING_WINDOW_S = 0.1
"""When no motion reaches a cut in time, cut times up to this much earlier (s) are not tried."""

UNDER_WAY_BONUS = 0.3
"""A sequence that still cuts the fruit the swing under way is aimed at counts this many slices more: a new
plan gives that swing up only for a clearly better one (each switch brakes the arm and starts again, and
re-planned every frame on sharpening predictions the choice would otherwise flip between near equals)."""

MARGIN_WEIGHT = 0.02
FINISH_WEIGHT = 0.002
"""Tie-breakers of a sequence's value (per unit of speed margin, per second of its last cut after now):
never worth a slice."""


@dataclass(frozen=True)
class Candidate:
    """A fruit cut at one time: its cut state, how well its cut point is known, and the chance (0–1) that
    the cut slices."""

    fruit: FruitPrediction
    cut: CutState
    confidence: CutConfidence
    chance: float
    key: tuple
    # How the cut state was chosen: "swing" (the blade swings through the fruit) or "paired" (also to meet
    # ``partner_id`` just before: a designed swept cut, one stroke through both).
    variant: str = "swing"
    partner_id: int | None = None

    @property
    def fruit_id(self) -> int:
        """The planner's id of the fruit."""
        return self.fruit.fruit_id

    @property
    def time_s(self) -> float:
        """Cut time (s)."""
        return self.cut.time_s

    @property
    def state(self) -> ArmState:
        """The arm's position and velocity at the cut (its acceleration steps there: each segment into or out
        of a cut state has its own, as a cubic Hermite's)."""
        return ArmState(self.cut.q, self.cut.qdot, np.zeros_like(self.cut.q))


@dataclass(frozen=True)
class Transition:
    """One way of getting from a cut (or the arm's start) to the next cut.

    ``segments`` play back to back from ``start_s`` (s) and end in the cut state. For ``fresh`` the first
    ``stop_segments`` of them bring the arm to rest (none when it is already resting), then comes the hold,
    then the swing into the cut, which starts at ``swing_start_s``. ``conflicts``: ids of the objects the
    blade comes too close to on the way (acceptable only for fruit the sequence has already cut). ``swept``:
    fruit the blade meets on the way edge first and fast enough to cut them too (swept cuts, a combo within
    one stroke), which are therefore not conflicts.
    """

    kind: str
    start_s: float
    segments: tuple[Segment, ...]
    stop_segments: int
    swing_start_s: float
    conflicts: frozenset[int]
    sweep: BladeSweep | None = field(default=None, repr=False)
    swept: tuple[Candidate, ...] = ()


@dataclass(frozen=True)
class Tail:
    """How a sequence ends: the motion after its last cut (follow-through, maybe a dodge, or a move to a ready
    pose) to a resting pose clear of every object still in flight; ``conflicts`` as for ``Transition``.

    A ready ending rests where a quick swing into a fruit left uncut starts (``ready_cut``: the cut the pose
    was chosen for, a ``types.ReadyCut``); the arm settles there at ``settled_s`` (sim time, s), when the
    planner is to be asked again.
    """

    start_s: float
    segments: tuple[Segment, ...]
    conflicts: frozenset[int]
    dodges: bool = False
    ready_cut: ReadyCut | None = None
    settled_s: float = float("nan")
    # How badly it comes to ``conflicts`` (``clearance.Harm``; CLEAR when it has none).
    harm: Harm = CLEAR


@dataclass(frozen=True)
class Step:
    """One cut of a sequence and the transition into it, with the fruit that transition sweeps through on
    the way (``swept``: those the sequence had not cut before)."""

    candidate: Candidate
    transition: Transition
    swept: tuple[Candidate, ...] = ()


@dataclass(frozen=True)
class Node:
    """A partial sequence: its steps, the fruit it cuts, where it leaves the arm, and its value."""

    steps: tuple[Step, ...]
    cut: frozenset[int]
    state: ArmState
    time_s: float
    value: float

    @property
    def last(self) -> Candidate | None:
        """The last cut (None for the start)."""
        return self.steps[-1].candidate if self.steps else None


class SequenceProblem(Protocol):
    """What the search asks of a planner."""

    def options(self, node: Node, fruit: FruitPrediction) -> Iterator[Candidate]:
        """Cuts of ``fruit`` worth trying after ``node``, best first, made as they are asked for."""

    def alternatives(self, node: Node, fruit: FruitPrediction, around_s: float, gap_s: float) -> Iterator[Candidate]:
        """Cuts of ``fruit`` after ``node`` at cut times at least ``gap_s`` (s) from ``around_s``, nearest first
        (at each time as ``options`` gives them there), made as they are asked for."""

    def transitions(self, node: Node, candidate: Candidate) -> list[Transition]:
        """Feasible ways from ``node``'s end into ``candidate``, preferred first (reasons noted when none)."""

    def tail(self, node: Node) -> Tail | None:
        """How ``node``'s sequence ends, or None when no ending keeps clear of what is still in flight."""

    def note(self, fruit_id: int, category: str, text: str) -> None:
        """Record why ``fruit`` could not be reached one way (for the plan's message)."""

    def describe(self, object_ids: list[int]) -> str:
        """Objects in words ("fruit 3", "fruit 1 and the bomb 4")."""


def value_of(steps: tuple[Step, ...], now_s: float) -> float:
    """Expected slices, then (lightly) speed margins and an early last cut."""
    if not steps:
        return 0.0
    chances = sum(step.candidate.chance + sum(c.chance for c in step.swept) for step in steps)
    margins = sum(min(step.candidate.cut.speed_ratio, 2.0) for step in steps)
    return chances + MARGIN_WEIGHT * margins - FINISH_WEIGHT * (steps[-1].candidate.time_s - now_s)


def extend(problem: SequenceProblem, node: Node, fruit: FruitPrediction, now_s: float,
           alternatives: bool = False) -> list[Node]:
    """``node`` followed by a cut of ``fruit``: its options in turn, the first reachable one of each variant
    (see ``Candidate.variant``) at the cut time where a swing (or a paired cut) is first reachable, or where
    the tries run out. With ``alternatives``, also the first reachable cut at a time at least
    ``ALTERNATIVE_GAP_S`` from that one (another moment of the fruit's flight: on its way down rather than
    up, say), so that the search weighs which moment leaves the arm free for the other fruit; those times
    are tried nearest that one first, so that the better-scoring moments no motion reaches in time (a
    rising fruit's, just after the wave's launch) do not use up its ``ALTERNATIVE_TRIES``."""
    tries = 0
    too_soon: list[float] = []
    found: dict[str, Node] = {}
    chosen_time_s = None

    def take(candidate: Candidate, slot: str) -> str:
        """Add ``node`` followed by ``candidate`` under ``slot`` when a transition reaches it clear of what the
        sequence has not cut: "taken"; else "in the way" (every transition passes too close to something),
        or "too soon" when no motion gets there in time (cut times a little earlier need about as long a
        swing, with less time for it: they are skipped)."""
        transitions = problem.transitions(node, candidate)
        if not transitions:
            if candidate.variant == "swing":
                too_soon.append(candidate.time_s)
            return "too soon"
        for transition in transitions:
            if transition.conflicts <= node.cut:
                swept = tuple(c for c in transition.swept if c.fruit_id not in node.cut)
                steps = (*node.steps, Step(candidate, transition, swept))
                found[slot] = Node(steps=steps, cut=node.cut | {fruit.fruit_id} | {c.fruit_id for c in swept},
                                   state=candidate.state, time_s=candidate.time_s, value=value_of(steps, now_s))
                return "taken"
            if not node.steps:
                struck = sorted(transition.conflicts - node.cut)
                problem.note(fruit.fruit_id, "conflict", "every swing to it would pass too close to "
                             + problem.describe(struck))
        return "in the way"

    def skipped(candidate: Candidate) -> bool:
        return any(t - SIMILAR_SWING_WINDOW_S < candidate.time_s <= t for t in too_soon)

    for candidate in problem.options(node, fruit):
        if skipped(candidate):
            continue
        if chosen_time_s is not None and candidate.time_s != chosen_time_s:
            break
        slot = candidate.variant
        if slot in found:
            continue
        # A paired cut state is an extra try at a cut time, not a try of its own.
        tries += 1 if slot == "swing" else 0
        if take(candidate, slot) == "too soon" and slot == "swing" and not node.steps:
            # For the first cut a too-soon try counts half: the later moments it points to may be past the
            # best-scoring ones (a fruit rising into the resting blade's back is cut on its way down).
            tries -= TOO_SOON_TRY_DISCOUNT
        if chosen_time_s is None and ("swing" in found or "paired" in found
                                      or tries >= (MAX_TRANSITION_TRIES if node.steps else MAX_FIRST_CUT_TRIES)):
            chosen_time_s = candidate.time_s
        if "swing" in found:
            # Nothing more at this time (a paired option comes before the swing at its time): stop before the
            # next option is made, each costs a cut-state solve.
            break
    if alternatives and ("swing" in found or "paired" in found):
        tried = 0
        for candidate in problem.alternatives(node, fruit, chosen_time_s, ALTERNATIVE_GAP_S):
            if skipped(candidate):
                continue
            tried += 1 if candidate.variant == "swing" else 0
            if take(candidate, "alternative") == "taken" or tried >= ALTERNATIVE_TRIES:
                break
    return list(found.values())


@dataclass(frozen=True)
class SearchResult:
    """The best sequence found, how it ends (None when even resting is not clear), and every fruit that
    some explored sequence could cut."""

    best: Node
    ending: Tail | None
    reached: frozenset[int]


def search(problem: SequenceProblem, root: Node, fruits: list[FruitPrediction],
           beam_width: int = BEAM_WIDTH, under_way: frozenset[int] = frozenset()) -> SearchResult:
    """The best sequence of cuts from ``root`` among ``fruits``, and how it ends.

    Best by ``value_of`` (plus ``UNDER_WAY_BONUS`` for each fruit of ``under_way`` it cuts: the fruit the
    swing under way is aimed at) among the sequences that have a clear ending (``problem.tail``); the empty
    sequence (root) competes too, with its own ending.
    """
    now_s = root.time_s

    def rank(node: Node) -> float:
        return node.value + UNDER_WAY_BONUS * len(node.cut & under_way)

    beam = [root]
    explored: list[Node] = [root]
    for _ in range(len(fruits)):
        children: dict[tuple, Node] = {}
        for node in beam:
            for fruit in fruits:
                if fruit.fruit_id in node.cut:
                    continue
                for child in extend(problem, node, fruit, now_s, alternatives=len(fruits) > 1):
                    key = (child.cut, child.last.key)
                    if key not in children or children[key].value < child.value:
                        children[key] = child
        if not children:
            break
        beam = sorted(children.values(), key=rank, reverse=True)[:beam_width]
        explored.extend(beam)
    reached = frozenset().union(*(node.cut for node in explored))
    for node in sorted(explored, key=rank, reverse=True):
        if not node.steps:
            break
        ending = problem.tail(node)
        if ending is not None:
            return SearchResult(node, ending, reached)
    return SearchResult(root, problem.tail(root), reached)
