"""One episode: ``run(scenario) -> EpisodeResult``.

Like Drake's ``hardware_sim.run()``, ``build_episode`` composes the diagram step by step from the scenario:
the dojo (arm, katana, every launched object), the arm's controller, the source of predictions (the camera
and perception, or the oracle), what commands the arm (the planner, or any ``ArmCommand``, e.g. a learned
policy), the cut monitor and the replay recorder. ``Episode.advance_to`` then runs the simulator at full
speed, launching objects at their times and splitting fruit as they are cut, and ``Episode.result``
collects what happened.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import GeometryId, Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem, OutputPort
from pydrake.systems.primitives import Demultiplexer, LogVectorOutput

from fruitninja.cutting import CutMonitor, add_cut_log, cut_requirements
from fruitninja.files import atomic_write_text
from fruitninja.launcher import Launch, plan_launches
from fruitninja.perception.camera import RigCamera
from fruitninja.perception.oracle import OraclePredictor
from fruitninja.perception.source import add_prediction_source
from fruitninja.planning.ninja import NinjaModel
from fruitninja.planning.registry import make_planner, rest_q
from fruitninja.planning.system import SwingPlannerSystem
from fruitninja.planning.types import OUT_OF_REACH, CutEvent, SkippedFruit, SwingPlan
from fruitninja.replay import (
    SAMPLE_STEPS,
    PredictionHistory,
    draw_cut_points,
    draw_predicted_paths,
    dress_scene,
    floor_height_m,
    replay_frame_period_s,
)
from fruitninja.resources import release_diagram, shared_ninja_model
from fruitninja.scenario import Scenario, ScenarioError, scenario_as_dict
from fruitninja.world import Dojo, add_arm_controller, build_dojo, launch_fruit, park_everything

FOLLOW_THROUGH_RESERVE_S = 0.3
"""Cuts are planned no later than this before the episode ends (s), so the swing can finish."""

PLAN_ATTRIBUTION_RADIUS_M = 0.25
"""A plan is for the launched fruit within this distance (m) of where the planner saw it; else a phantom."""

SETTLE_CHECK_PERIOD_S = 0.05
"""How often (s of sim time) an episode that may stop when settled checks whether it has (``Episode.settled``)."""

SETTLED_REACH_MARGIN_M = 0.1
"""A prediction the planner sees counts as out of the arm's reach only this far (m, beyond its radius) outside
the sphere every point of the arm and katana stays in: no cut the planner could aim at lies there."""

SETTLED_SPEED_RADPS = 0.01
"""The arm counts as at rest when no joint moves faster than this (rad/s)."""

VELOCITY_TOLERANCE = 1.02
"""Executed joint speeds up to this fraction of the limit count as within it (tracking ripple)."""

REPLAY_PERIOD_S = replay_frame_period_s(0.001)
"""The replay records the scene this often (s)."""


@dataclass
class FruitResult:
    """What happened to one launched object (a fruit, or a bomb). Times in s, speeds in m/s.

    A fruit's ``outcome`` is ``sliced``, ``bumped`` or ``missed``; a bomb's is ``hit`` (the blade touched
    it) or ``avoided``. ``reason`` says in words why a fruit was not sliced (and what touched a bomb);
    None for a sliced fruit and an avoided bomb.
    """

    fruit_id: int
    color: str
    outcome: str
    cut_time_s: float | None
    blade_speed_mps: float | None
    launch: Launch
    contacts: list[CutEvent]
    reason: str | None = None

    @property
    def kind(self) -> str:
        """The object's catalogue kind."""
        return self.launch.spec.kind

    @property
    def is_bomb(self) -> bool:
        """True for a bomb."""
        return self.launch.is_bomb

    @property
    def sliced(self) -> bool:
        """True when the fruit was cut in two."""
        return self.outcome == "sliced"

    @property
    def hit(self) -> bool:
        """True when the blade touched the fruit at all (the paper's "hit")."""
        return bool(self.contacts)

    @property
    def cut(self) -> CutEvent | None:
        """The contact that cut the whole fruit in two, if any."""
        return next((c for c in self.contacts if c.outcome == "sliced" and c.piece_id == 0), None)

    @property
    def pieces(self) -> int:
        """How many pieces the fruit ended in (1 when whole)."""
        return 1 + sum(c.outcome == "sliced" for c in self.contacts)

    def summary(self) -> dict:
        """JSON-ready values (the keys of ``episode.json``'s ``fruits``)."""
        return {
            "id": self.fruit_id,
            "kind": self.kind,
            "color": self.color,
            "outcome": self.outcome,
            "reason": self.reason,
            "sliced": self.sliced,
            "hit": self.hit,
            "cut_time_s": self.cut_time_s,
            "blade_speed_mps": self.blade_speed_mps,
            # At the cut: the blade's and the blade-fruit relative speed along the edge normal, and the share of
            # the cut the swing alone would have paid (see CutEvent).
            "blade_normal_speed_mps": None if self.cut is None else self.cut.blade_normal_speed_mps,
            "normal_speed_mps": None if self.cut is None else self.cut.normal_speed_mps,
            "blade_alone_ratio": None if self.cut is None else self.cut.blade_alone_ratio,
            "pieces": self.pieces,
            "wave": self.launch.wave,
            "rgba": list(self.launch.spec.rgba),
            "radius_m": self.launch.spec.radius_m,
            "mass_kg": self.launch.spec.mass_kg,
            "launch": {
                "time_s": self.launch.launch_time_s,
                "position_m": self.launch.position_W.tolist(),
                "velocity_mps": self.launch.velocity_W.tolist(),
                "target_m": self.launch.target_W.tolist(),
                "target_time_s": self.launch.target_time_s,
            },
            "contacts": [c.summary() for c in self.contacts],
        }


LIMIT_KINDS = ("position", "velocity", "torque")
"""The iiwa 7 limits the executed motion is checked against."""

WALL_CLOCK_FIELDS = ("wall_time_s", "real_time_factor", "sim_speed", "plans[].solve_time_s", "plans[].late")
"""The fields of ``episode.json`` that depend on the machine and its load; every other field is the same
for the same command (the planning latency is a fixed budget in simulated time)."""


@dataclass
class EpisodeResult:
    """Everything an episode produced; ``to_json()`` gives ``episode.json``.

    ``swings`` are the plans the arm ran (in part, when a later plan took over), among ``plans``, every plan
    attempted. ``katana_speed_trace`` is the speed of the katana frame origin (at the hilt: the paper's
    Fig. 9 measure), ``blade_speed_trace`` that of the blade's fastest point (its tip, or its guard end),
    both as (times s, speeds m/s) every 5 ms. ``limit_violations`` counts the logged samples (one per
    ``limit_sample_period_s``) whose joint positions, velocities or applied torques left the iiwa 7's
    limits.
    """

    scenario: Scenario
    fruits: list[FruitResult]
    plans: list[SwingPlan]
    sim_time_s: float
    wall_time_s: float
    katana_speed_trace: tuple[np.ndarray, np.ndarray]
    blade_speed_trace: tuple[np.ndarray, np.ndarray]
    limit_violations: dict[str, int]
    limit_samples: int = 0
    limit_sample_period_s: float = 0.001
    # Samples at which the controller asked for more torque than the limits and was clipped to them.
    torque_saturated_samples: int = 0
    replay_html: str | None = None
    bombs: list[FruitResult] = field(default_factory=list)
    swings: list[SwingPlan] = field(default_factory=list)
    # Sizes of the groups of fruit sliced by one swing (see ``_combo_sizes``), one entry per swing that cut.
    swing_slices: list[int] = field(default_factory=list)
    extra: dict = field(default_factory=dict)
    # True when the episode ended before ``sim.duration_s`` because nothing could change its outcome any more
    # (``sim.stop_when_settled``; see ``Episode.settled``).
    settled: bool = False

    def score(self) -> dict:
        """The episode's summary, as the game scores it: fruit launched, sliced, bumped, missed; bombs
        launched and hit; combos.

        ``combos`` maps a size k ≥ 2 to the number of swings that sliced k fruit; ``slice_rate`` is sliced
        over launched fruit (None without fruit).
        """
        launched = len(self.fruits)
        sliced = sum(f.outcome == "sliced" for f in self.fruits)
        sizes = sorted(k for k in self.swing_slices if k >= 2)
        return {
            "launched": launched,
            "sliced": sliced,
            "bumped": sum(f.outcome == "bumped" for f in self.fruits),
            "missed": sum(f.outcome == "missed" for f in self.fruits),
            "bombs_launched": len(self.bombs),
            "bombs_hit": sum(b.outcome == "hit" for b in self.bombs),
            "combos": {str(k): sizes.count(k) for k in sorted(set(sizes))},
            "largest_combo": max(self.swing_slices, default=0),
            "slice_rate": sliced / launched if launched else None,
        }

    @property
    def peak_katana_speed_mps(self) -> float:
        """Highest speed of the katana frame origin (at the hilt) over the episode (m/s): the paper's
        Fig. 9 measure. The blade's points further out move faster (``peak_blade_speed_mps``)."""
        speeds = self.katana_speed_trace[1]
        return float(np.max(speeds)) if len(speeds) else 0.0

    @property
    def peak_blade_speed_mps(self) -> float:
        """Highest speed of any point of the blade over the episode (m/s): its tip, or its guard end."""
        speeds = self.blade_speed_trace[1]
        return float(np.max(speeds)) if len(speeds) else 0.0

    @property
    def within_limits(self) -> bool:
        """True when the executed motion kept the iiwa 7's position, velocity and torque limits."""
        return not any(self.limit_violations.values())

    def executed(self, plan: SwingPlan) -> bool:
        """True when the arm ran ``plan``'s swing (for part of it at least)."""
        return any(plan is swing for swing in self.swings)

    def joint_limits(self) -> dict:
        """The limit check in units: samples outside each limit and how long that lasted (s)."""
        period = self.limit_sample_period_s
        return {
            "kept": self.within_limits,
            "samples_checked": self.limit_samples,
            "sample_period_s": period,
            "outside": {kind: {"samples": count, "duration_s": count * period}
                        for kind, count in self.limit_violations.items()},
            "torque_is": "the torque applied to the arm (after the controller's clip to the limits)",
            "torque_clipped": {"samples": self.torque_saturated_samples,
                               "duration_s": self.torque_saturated_samples * period},
        }

    def plans_for(self, fruit_id: int) -> list[SwingPlan]:
        """The plans aimed at the whole object ``fruit_id`` (not at pieces of it once cut), in order: those
        whose first cut (or target) it is, and those that cut it after another fruit (a combo)."""
        fruit = next((f for f in self.fruits if f.fruit_id == fruit_id), None)
        cut_s = math.inf if fruit is None or fruit.cut_time_s is None else fruit.cut_time_s
        return [p for p in self.plans
                if (p.target_fruit_id == fruit_id and self.plan_target(p) == f"fruit {fruit_id}")
                or (p.plan_time_s <= cut_s and any(c.target_fruit_id == fruit_id for c in p.cuts))]

    def plan_target(self, plan: SwingPlan) -> str:
        """What ``plan`` aimed at, in words: ``fruit 0``, ``piece of fruit 0 (cut at 1.234 s)``, ``phantom
        track``. Its ``fruit_id`` is the launched object nearest where the planner saw its fruit."""
        if plan.target_fruit_id is None:
            if plan.observed_point_W is None:
                return "no fruit (only bombs or falling pieces in view)"
            return (f"phantom track: no launched object within {PLAN_ATTRIBUTION_RADIUS_M} m of where the "
                    "planner saw it")
        fruit = next((f for f in self.fruits if f.fruit_id == plan.target_fruit_id), None)
        if fruit is not None and fruit.cut_time_s is not None and fruit.cut_time_s < plan.plan_time_s:
            return f"piece of fruit {fruit.fruit_id} (cut at {fruit.cut_time_s:.3f} s)"
        return f"fruit {plan.target_fruit_id}"

    def to_json(self, command: str | None = None) -> dict:
        """The ``episode.json`` document; ``command`` is the command line that ran it, when known.

        Results are rounded to what they mean (µs for times, 0.1 mm for positions, 1 mm/s for speeds);
        the ``scenario`` is recorded exactly.
        """
        from fruitninja import __version__
        from fruitninja.scenario import scenario_hash

        plans = []
        for index, plan in enumerate(self.plans):
            plans.append({"index": index, **plan.summary(), "target": self.plan_target(plan),
                          "executed": self.executed(plan)})
        index_of = {id(plan): index for index, plan in enumerate(self.plans)}
        fruits = [{**f.summary(), "plans": [index_of[id(p)] for p in self.plans_for(f.fruit_id)]} for f in self.fruits]
        results = {
            "score": self.score(),
            "summary": summary_line(self.score()),
            "fruits": fruits,
            "bombs": [b.summary() for b in self.bombs],
            "plans": plans,
            "motion": {
                "peak_katana_origin_speed_mps": self.peak_katana_speed_mps,
                "peak_blade_speed_mps": self.peak_blade_speed_mps,
                "joint_limits": self.joint_limits(),
            },
            "sim_time_s": self.sim_time_s,
            "settled": self.settled,
            "wall_time_s": self.wall_time_s,
            "real_time_factor": self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else None,
            **self.extra,
        }
        scenario = scenario_as_dict(self.scenario)
        return {
            "fruitninja": {"version": __version__, "command": command, "scenario_hash": scenario_hash(scenario),
                           "wall_clock_fields": list(WALL_CLOCK_FIELDS)},
            **rounded(results),
            "scenario": scenario,
        }


def without_wall_clock(document: dict) -> dict:
    """A copy of an ``episode.json`` document without its ``WALL_CLOCK_FIELDS``: what must be identical
    between two runs of the same command."""
    stable = json.loads(json.dumps(document))
    for path in WALL_CLOCK_FIELDS:
        if "[]." in path:
            listed, key = path.split("[].")
            for item in stable.get(listed, []):
                item.pop(key, None)
        else:
            stable.pop(path, None)
    return stable


def summary_line(score: dict) -> str:
    """The score in one line of words (the line that ends ``fruitninja play``'s table)."""
    rate = "-" if score["slice_rate"] is None else f"{100 * score['slice_rate']:.0f}%"
    combos = ", ".join(f"{count}× {size} fruit" for size, count in score["combos"].items()) or "none"
    bombs = (f"; bombs hit {score['bombs_hit']} of {score['bombs_launched']}" if score["bombs_launched"] else "")
    return (f"score: sliced {score['sliced']} of {score['launched']} fruit ({rate}), bumped {score['bumped']}, "
            f"missed {score['missed']}{bombs}; combos (swings that sliced 2 or more): {combos}")


DECIMALS_BY_SUFFIX = (("_s", 6), ("_m", 4), ("point", 4), ("_mps", 3), ("_deg", 1), ("_j", 4), ("_kg", 4),
                      ("rgba", 3), ("_rate", 4), ("_factor", 2))
"""Decimals kept in ``episode.json`` by the end of a key: µs, 0.1 mm, 1 mm/s, 0.1°, 0.1 mJ, 0.1 g."""

SIGNIFICANT_DIGITS = 6
"""Other floats keep this many significant digits."""


def rounded(value: object, key: str = "") -> object:
    """``value`` (JSON-ready) with every float rounded to what its key says it measures (non-finite ones,
    such as the cut time of a plan that has none, become null)."""
    if isinstance(value, dict):
        return {k: rounded(v, str(k)) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [rounded(v, key) for v in value]
    if isinstance(value, float):
        if not math.isfinite(value):
            return None
        decimals = next((d for suffix, d in DECIMALS_BY_SUFFIX if key.endswith(suffix)), None)
        if decimals is None:
            return float(f"{value:.{SIGNIFICANT_DIGITS}g}")
        return round(value, decimals) + 0.0  # + 0.0: no "-0.0"
    return value


def _reason(fruit: FruitResult, result: EpisodeResult, latest_cut_s: float) -> str | None:
    """Why ``fruit`` was not sliced (or what touched a bomb), in one sentence; None when there is nothing
    to explain."""
    if fruit.outcome in ("sliced", "avoided"):
        return None
    if fruit.contacts:
        contact = fruit.contacts[0]
        toucher = _who_touched(contact.time_s, fruit.fruit_id, result)
        if fruit.is_bomb:
            return f"touched by {toucher} at t={contact.time_s:.3f} s"
        max_angle = result.scenario.cutting.max_edge_angle_deg
        if contact.edge_angle_deg > max_angle:
            why = (f"the blade met it {contact.edge_angle_deg:.0f}° off the edge's direction "
                   f"(a cut needs at most {max_angle:.0f}°)")
        else:
            why = (f"too slow to cut: {contact.relative_speed_mps:.2f} m/s against it, "
                   f"{-contact.energy_margin_j:.2f} J short of the energy a cut takes")
        return f"bumped by {toucher} at t={contact.time_s:.3f} s: {why}"
    mine = result.plans_for(fruit.fruit_id)
    ran = [p for p in mine if result.executed(p)]
    cutting = [p for p in ran if p.success and getattr(p, "purpose", "swing") == "swing"]
    if ran and cutting:
        swing, last = cutting[-1], ran[-1]
        cut_s = next((c.time_s for c in swing.cuts if c.target_fruit_id == fruit.fruit_id), swing.predicted_cut_time_s)
        planned = f"its swing (planned at t={swing.plan_time_s:.3f} s to cut at {cut_s:.3f} s)"
        # What took the arm over from it first, before its cut: a swing at other fruit (it was given up for
        # them), or a stop or dodge (cut short). Taken over after its cut, it had run through it.
        successor = _taken_over_by(result, swing, fruit.fruit_id)
        if successor is not None and successor.success and getattr(successor, "purpose", "swing") == "swing":
            skipped = next((s for s in successor.skipped if s.target_fruit_id == fruit.fruit_id), None)
            return (f"{planned} was given up at t={successor.start_time_s:.3f} s for "
                    f"{result.plan_target(successor)} (by the plan at t={successor.plan_time_s:.3f} s)"
                    + (f": {_named_by_launch(skipped.reason, successor)}" if skipped is not None else ""))
        if successor is None and (last is not swing and last.plan_time_s > swing.plan_time_s
                                  and last.start_time_s < swing.predicted_cut_time_s):
            successor = last
        if successor is not None:
            what = PURPOSE_WORDS.get(getattr(successor, "purpose", ""), "took over")
            return (f"{planned} was cut short at t={successor.start_time_s:.3f} s: the plan at "
                    f"t={successor.plan_time_s:.3f} s {what}: {successor.message}")
        return f"{planned} ran, but the blade never touched it"
    failed = [p for p in mine if not p.success]
    if failed:
        last = failed[-1]
        # A plan that failed for several fruit (or while a swing at another carried on) says why for each in
        # its message; this fruit's own reason is the one that explains it.
        own = next((s for s in last.skipped if s.target_fruit_id == fruit.fruit_id), None)
        why = own.reason if own is not None else last.message
        reason = f"the plan at t={last.plan_time_s:.3f} s failed: {_named_by_launch(why, last)}"
        if why.startswith(OUT_OF_REACH):
            reason += _earlier_reason(fruit.fruit_id, result, last.plan_time_s)
        return reason
    if mine:
        return (f"its swing (planned at t={mine[-1].plan_time_s:.3f} s) was replaced by another plan before "
                "it started")
    arrival = fruit.launch.target_time_s
    if arrival > result.sim_time_s:
        return (f"never planned for: still in flight when the episode ended at {result.sim_time_s:.2f} s "
                f"(it reaches the arm at {arrival:.2f} s)")
    if arrival > latest_cut_s:
        return (f"never planned for: it reaches the arm at {arrival:.2f} s, after the last cut an episode "
                f"allows ({latest_cut_s:.2f} s, to leave the swing time to finish)")
    earlier = _earlier_reason(fruit.fruit_id, result, math.inf)
    unseen = "" if result.scenario.perception.oracle or earlier else ", or no track of it reached the planner"
    return f"never planned for: the arm was committed to other fruit's swings{unseen}{earlier}"


def _earlier_reason(fruit_id: int, result: EpisodeResult, before_s: float) -> str:
    """What the latest plan made before ``before_s`` (sim time, s) that weighed ``fruit_id`` and left it
    uncut said, as a clause to add to a reason ("; at t=… s: …"), when that is more than the fruit being
    out of reach (a plan for other fruit gives its reason for each fruit it leaves); "" when no such plan
    came after the last one that planned a cut of it."""
    for plan in reversed(result.plans):
        if plan.plan_time_s >= before_s:
            continue
        if any(cut.target_fruit_id == fruit_id for cut in plan.cuts):
            return ""
        skip: SkippedFruit | None = next((s for s in plan.skipped if s.target_fruit_id == fruit_id), None)
        if skip is not None and not skip.reason.startswith(OUT_OF_REACH):
            return f"; at t={plan.plan_time_s:.3f} s: {_named_by_launch(skip.reason, plan)}"
    return ""


PURPOSE_WORDS = {"stop": "brought the arm to rest", "dodge": "moved the blade out of the way",
                 "ready": "moved the arm to a ready pose for another fruit", "swing": "swung at something else"}
"""What a plan that took over a swing did, by its ``purpose``."""


def _named_by_launch(text: str, plan: SwingPlan) -> str:
    """``text`` in ``plan``'s words with each "fruit N" naming the launched fruit where the plan knows which
    one its track N was (the planner numbers perception's tracks)."""
    launched = {c.fruit_id: c.target_fruit_id for c in plan.cuts} | {s.fruit_id: s.target_fruit_id
                                                                      for s in plan.skipped}

    def rename(match: re.Match) -> str:
        target = launched.get(int(match.group(1)))
        return match.group(0) if target is None else f"fruit {target}"

    return _LISTED_NAMES.sub(_once_each, re.sub(r"\bfruit (\d+)", rename, text))


_LISTED_NAMES = re.compile(r"(?:fruit|the bomb) \d+(?:(?:, | and )(?:fruit|the bomb) \d+)+")
"""A list of objects in the planner's words: "fruit 3, fruit 5 and the bomb 4"."""


def _once_each(match: re.Match) -> str:
    """A listed name once (two tracks of one launched fruit, renamed, would name it twice), in the list's words."""
    names = list(dict.fromkeys(re.split(r", | and ", match.group(0))))
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _taken_over_by(result: EpisodeResult, swing: SwingPlan, fruit_id: int) -> SwingPlan | None:
    """The executed plan that took the arm over from ``swing`` before its cut without cutting ``fruit_id``
    (a swing at other fruit, a stop or a dodge), or None."""
    index = next((i for i, s in enumerate(result.swings) if s is swing), None)
    if index is None or index + 1 >= len(result.swings):
        return None
    successor = result.swings[index + 1]
    if (successor.start_time_s >= swing.predicted_cut_time_s
            or any(cut.target_fruit_id == fruit_id for cut in successor.cuts)):
        return None
    return successor


def _who_touched(time_s: float, fruit_id: int, result: EpisodeResult) -> str:
    """What moved the blade into an object at ``time_s``: a swing (its own, or another's), or nothing."""
    moving = [s for s in result.swings if s.start_time_s <= time_s <= s.end_time_s]
    if not moving:
        return "the blade at rest (no swing was running)"
    swing = moving[-1]
    if swing.target_fruit_id == fruit_id:
        return "its own swing"
    return f"the swing planned for {result.plan_target(swing)}"


ArmCommand = Callable[[DiagramBuilder, NinjaModel, Dojo, OutputPort, list[Launch]],
                      tuple[OutputPort, OutputPort, LeafSystem | None]]
"""What drives the arm: given the builder, the planning model, the dojo, the predictions port and the
launches, add systems and return the ports of the desired joint state (q, v) and acceleration the controller
tracks, and the ``SwingPlannerSystem`` if one plans (its swings are the episode's plans)."""


def make_swing_planner(scenario: Scenario, ninja: NinjaModel, launches: list[Launch]) -> SwingPlannerSystem:
    """The scenario's planner (``planner.solver`` from the registry) in a ``SwingPlannerSystem``, as ``play``
    runs it; connect its ``predictions`` input. ``launches`` serve the paper's planners under the oracle."""
    # The paper's planners were handed the launch target; that only makes sense when the planner's fruit
    # ids are the launches' (the oracle), not perception's track ids.
    paper_targets = ({launch.fruit_id: (launch.target_W, launch.target_time_s) for launch in launches}
                     if scenario.perception.oracle else None)
    return SwingPlannerSystem(
        make_planner(scenario.planner.solver, ninja, scenario.planner, cut_requirements(scenario)),
        rest_q(scenario.planner), scenario.planner, latest_cut_s=scenario.sim.duration_s - FOLLOW_THROUGH_RESERVE_S,
        paper_targets=paper_targets, controller=scenario.controller, plant_time_step_s=scenario.sim.time_step_s)


def planner_command(scenario: Scenario) -> ArmCommand:
    """The default arm command: the scenario's planner in a ``SwingPlannerSystem``."""

    def add(builder: DiagramBuilder, ninja: NinjaModel, dojo: Dojo, predictions: OutputPort,
            launches: list[Launch]) -> tuple[OutputPort, OutputPort, LeafSystem]:
        planner = builder.AddNamedSystem("planner", make_swing_planner(scenario, ninja, launches))
        builder.Connect(predictions, planner.GetInputPort("predictions"))
        # The planner reads the arm's measured state (as a real controller reads its encoders) and what
        # has been cut.
        builder.Connect(dojo.plant.get_state_output_port(dojo.arm), planner.GetInputPort("arm_state"))
        if builder.HasSubsystemNamed("cut_log"):
            builder.Connect(builder.GetSubsystemByName("cut_log").get_output_port(),
                            planner.GetInputPort("cut_events"))
        nq = ninja.num_joints
        split = builder.AddNamedSystem("desired_reference", Demultiplexer([2 * nq, nq]))
        builder.Connect(planner.GetOutputPort("desired_reference"), split.get_input_port())
        return split.get_output_port(0), split.get_output_port(1), planner

    return add


@dataclass
class Episode:
    """A composed episode, ready to simulate: its diagram, simulator and handles into them.

    ``advance_to(t)`` runs the simulator to sim time t (s), launching each object at its launch time and
    splitting every fruit the cut monitor finds sliced; ``result()`` collects what happened so far.
    """

    scenario: Scenario
    ninja: NinjaModel
    launches: list[Launch]
    dojo: Dojo
    diagram: object
    simulator: Simulator
    monitor: CutMonitor
    planner: LeafSystem | None
    state_log: object
    torque_log: object
    torque_request_log: object | None = None
    visualizer: MeshcatVisualizer | None = None
    meshcat: Meshcat | None = None
    prediction_history: PredictionHistory | None = None
    wall_time_s: float = 0.0
    # The prediction source's output port (``reset`` hands an oracle its new launches).
    predictions: OutputPort | None = None
    _pending_launches: list[Launch] = field(default_factory=list)
    _initialized: bool = False
    # The sim time (s) at which ``advance_to(..., stop_when_settled=True)`` found the episode settled.
    settled_at_s: float | None = None

    @property
    def time_s(self) -> float:
        """The simulator's sim time (s)."""
        return self.simulator.get_context().get_time()

    def advance_to(self, t: float, stop_when_settled: bool = False) -> None:
        """Simulate to sim time ``t`` (s): launches at their times (on the step grid), cuts as they happen.

        With ``stop_when_settled``, stop sooner, at the first check (every ``SETTLE_CHECK_PERIOD_S``) that
        finds the episode ``settled`` (then ``settled_at_s`` is that time).
        """
        started = time.perf_counter()
        if not self._initialized:
            self._pending_launches = sorted(self.launches, key=lambda item: (item.launch_time_s, item.fruit_id))
            self._launch_due(self.time_s)
            if self.visualizer is not None:
                self.visualizer.StartRecording(False)
            self.simulator.Initialize()
            self._initialized = True
        while self._pending_launches and self._pending_launches[0].launch_time_s <= t:
            self.monitor.advance(self.simulator, self._pending_launches[0].launch_time_s)
            self._launch_due(self.time_s)
        if stop_when_settled:
            dt = self.scenario.sim.time_step_s
            while self.settled_at_s is None and self.time_s < t - 0.5 * dt:
                # On the step grid: stopping between steps leaves the discrete state as a straight run would.
                check_s = min(t, round((self.time_s + SETTLE_CHECK_PERIOD_S) / dt) * dt)
                self.monitor.advance(self.simulator, check_s)
                if self.settled():
                    self.settled_at_s = self.time_s
                    break
        else:
            self.monitor.advance(self.simulator, t)
        self.wall_time_s += time.perf_counter() - started

    def settled(self) -> bool:
        """True when nothing can change the episode's outcome any more: every object has been launched and is
        out of the arm's reach for good (below the sphere the arm and katana stay in, or outside it
        horizontally and moving away: it flies ballistically and nothing pushes it back), so is every
        prediction the planner sees (with ``SETTLED_REACH_MARGIN_M`` more), the planner has no swing running
        or waiting, and the arm is at rest. Episodes whose arm another command drives (not a planner) never
        settle."""
        if self._pending_launches or self.planner is None:
            return False
        root_context = self.simulator.get_context()
        now = root_context.get_time()
        schedule = self.planner.schedule(self.planner.GetMyContextFromRoot(root_context))
        if any(not (swing.end_time_s <= now) for swing in schedule.swings if swing.trajectory is not None):
            return False
        plant = self.dojo.plant
        plant_context = plant.GetMyContextFromRoot(root_context)
        if np.any(np.abs(plant.GetVelocities(plant_context, self.dojo.arm)) > SETTLED_SPEED_RADPS):
            return False
        centre, reach = self.ninja.reach_centre_W, self.ninja.reach_radius_m
        bodies = [(fruit.body, fruit.radius_m) for fruit in self.dojo.fruits]
        bodies += [(slot, self.dojo.max_radius_m) for slot in self.dojo.piece_slots]
        for body, radius in bodies:
            position = plant.EvalBodyPoseInWorld(plant_context, body).translation()
            velocity = plant.EvalBodySpatialVelocityInWorld(plant_context, body).translational()
            if not _out_of_reach_for_good(position - centre, velocity, reach + radius):
                return False
        # Nor may the planner see anything it could aim at (a prediction off the truth, a phantom track).
        source = self.predictions
        predictions = (source.Eval(source.get_system().GetMyContextFromRoot(root_context))
                       if source is not None else [])
        for prediction in predictions:
            offset = prediction.position_at(now) - centre
            if not _out_of_reach_for_good(offset, prediction.velocity_at(now),
                                          reach + prediction.radius_m + SETTLED_REACH_MARGIN_M):
                return False
        return True

    def reset(self, seed: int) -> bool:
        """Start the episode over at sim time 0 with the scenario's seed set to ``seed``, reusing the diagram.

        The context goes back to its defaults, the arm home and every object parked, as ``build_episode`` left
        it, and the new seed's launches replace the old ones. That is
        only possible when the new launches fly the same objects (kinds, sizes, colours; the dojo has one
        body per object), when nothing outside the Context depends on the launches or the seed (a
        ``SwingPlannerSystem`` keeps launch targets and a cache of its output) and when no replay is
        recorded. Returns False, changing nothing,
        when it is not: build a new episode then.
        """
        scenario = dataclasses.replace(self.scenario, seed=int(seed))
        launches = plan_launches(scenario, self.ninja.katana_pose(self.ninja.home_q).translation(),
                                 scenario.sim.time_step_s)
        source = self.predictions.get_system() if self.predictions is not None else None
        reusable = (self.visualizer is None
                    and [launch.spec for launch in launches] == [launch.spec for launch in self.launches]
                    and self.planner is None)
        if not reusable:
            return False
        root_context = self.simulator.get_mutable_context()
        root_context.SetTime(0.0)
        self.diagram.SetDefaultContext(root_context)
        _set_initial_state(self.dojo, scenario, root_context)
        if isinstance(source, OraclePredictor):
            source.set_launches(source.GetMyMutableContextFromRoot(root_context), launches)
        for system in self.diagram.GetSystems():
            if isinstance(system, RigCamera):  # each frame's depth noise is drawn from the seed
                system.set_noise_seed(system.GetMyMutableContextFromRoot(root_context), scenario.seed)
        for log in (self.state_log, self.torque_log, self.torque_request_log):
            if log is not None:
                log.FindMutableLog(root_context).Clear()
        self.scenario, self.launches = scenario, launches
        self.monitor.pending = None
        self.wall_time_s = 0.0
        self._pending_launches = []
        self._initialized = False
        self.settled_at_s = None
        return True

    def _launch_due(self, now: float) -> None:
        plant = self.dojo.plant
        context = plant.GetMyMutableContextFromRoot(self.simulator.get_mutable_context())
        while self._pending_launches and self._pending_launches[0].launch_time_s <= now + 1e-12:
            launch = self._pending_launches.pop(0)
            launch_fruit(plant, context, self.dojo.fruits[launch.fruit_id], *launch.state_at(launch.launch_time_s),
                         self.scenario.sim.time_step_s)

    def replay_html(self, result: EpisodeResult | None = None) -> str | None:
        """The Meshcat replay of what was simulated, as one self-contained HTML page (None if not recorded):
        the dojo, the predicted paths of the tracked fruit while they were tracked, and where each swing that
        ran (``result``'s, default ``self.result()``) expected to cut."""
        if self.visualizer is None:
            return None
        result = result if result is not None else self.result()
        root_context = self.simulator.get_context()
        samples = self.prediction_history.samples(self.prediction_history.GetMyContextFromRoot(root_context))
        cut_times = {f.fruit_id: f.cut_time_s for f in result.fruits if f.cut_time_s is not None}
        draw_predicted_paths(self.meshcat, samples, self.launches, cut_times, floor_height_m(self.scenario))
        draw_cut_points(self.meshcat, result.swings)
        self.visualizer.StopRecording()
        self.visualizer.PublishRecording()
        return self.meshcat.StaticHtml()

    def result(self) -> EpisodeResult:
        """What happened up to now: objects (each with why it was not sliced), plans, the swings that ran,
        timings, the executed motion's speeds and limit check."""
        root_context = self.simulator.get_context()
        now = float(root_context.get_time())
        ninja = self.ninja
        swings, plans = (), []
        if self.planner is not None:
            schedule = self.planner.schedule(self.planner.GetMyContextFromRoot(root_context))
            swings, plans = schedule.swings, list(schedule.history)
        executed = [s for s in swings if s.trajectory is not None and s.start_time_s <= now]
        arm_log = self.state_log.FindLog(root_context)
        times, states = arm_log.sample_times(), arm_log.data().T
        torques = self.torque_log.FindLog(root_context).data().T
        saturated = 0
        if self.torque_request_log is not None:
            requested = self.torque_request_log.FindLog(root_context).data().T
            saturated = int(np.sum(np.any(np.abs(requested) > ninja.tau_max, axis=1)))
        objects = _fruit_results(self.dojo, self.launches, list(self.monitor.events(root_context)))
        _attribute_plans(plans, self.launches)
        katana_trace, blade_trace = _speed_traces(ninja, times, states)
        extra = {}
        if self.diagram.HasSubsystemNamed("perception"):  # what each camera's frames cost (wall clock)
            perception = self.diagram.GetSubsystemByName("perception")
            extra["sim_speed"] = perception.report(perception.GetMyContextFromRoot(root_context))
        result = EpisodeResult(
            scenario=self.scenario, fruits=[o for o in objects if not o.is_bomb], plans=plans,
            bombs=[o for o in objects if o.is_bomb], swings=executed, swing_slices=_combo_sizes(objects, executed),
            sim_time_s=now, wall_time_s=self.wall_time_s,
            katana_speed_trace=katana_trace, blade_speed_trace=blade_trace,
            limit_violations=limit_violations(ninja, states, torques), limit_samples=len(states),
            torque_saturated_samples=saturated,
            limit_sample_period_s=self.scenario.sim.time_step_s, extra=extra,
            settled=self.settled_at_s is not None and self.settled_at_s <= now)
        latest_cut_s = self.scenario.sim.duration_s - FOLLOW_THROUGH_RESERVE_S
        for obj in (*result.fruits, *result.bombs):
            obj.reason = _reason(obj, result, latest_cut_s)
        return result


class ReplayCutDisplay:
    """Shows cuts in the Meshcat replay: the geometry a cut took away is hidden, and the pieces' geometry it
    added is shown, from the first recorded frame after the cut (before it the piece bodies wait parked, and
    their paths would streak across the scene)."""

    def __init__(self, meshcat: Meshcat, scene_graph: SceneGraph, prefix: str = "/drake/visualizer",
                 period_s: float = REPLAY_PERIOD_S):
        self._meshcat, self._scene_graph, self._prefix, self._period_s = meshcat, scene_graph, prefix, period_s

    def path(self, root_context: Context, geometry: GeometryId) -> str:
        """The Meshcat path of ``geometry`` as ``MeshcatVisualizer`` names it: its frame's scoped name, then
        its own, "::" turned into "/"."""
        sg_context = self._scene_graph.GetMyContextFromRoot(root_context)
        inspector = self._scene_graph.get_query_output_port().Eval(sg_context).inspector()
        frame = inspector.GetName(inspector.GetFrameId(geometry))
        return f"{self._prefix}/{frame}/{inspector.GetName(geometry)}".replace("::", "/")

    def swap(self, root_context: Context, hidden: list[GeometryId], shown: list[GeometryId], time_s: float) -> None:
        """Hide ``hidden`` and show ``shown`` from the first replay frame after sim time ``time_s`` (s)."""
        frame_time = math.ceil(time_s / self._period_s - 1e-9) * self._period_s
        for geometry in hidden:
            self._meshcat.SetProperty(self.path(root_context, geometry), "visible", False, frame_time)
        for geometry in shown:
            path = self.path(root_context, geometry)
            self._meshcat.SetProperty(path, "visible", False, 0.0)
            self._meshcat.SetProperty(path, "visible", True, frame_time)


def build_episode(scenario: Scenario, command: ArmCommand | None = None) -> Episode:
    """Compose the episode's diagram step by step, as Drake's ``hardware_sim.run()`` does.

    The dojo (arm, katana, every launched object), the arm's controller, the source of predictions (the
    camera and perception, or the oracle), what commands the arm (``command``, default the scenario's planner),
    the logs, the replay recorder; then the simulator, with every object parked until its launch.
    """
    started = time.perf_counter()
    ninja = shared_ninja_model(scenario.sim.official_arm_model, scenario.sim.arm_limits)
    dt = scenario.sim.time_step_s
    launches = plan_launches(scenario, ninja.katana_pose(ninja.home_q).translation(), dt)

    builder = DiagramBuilder()
    dojo = build_dojo(builder, scenario, [launch.spec for launch in launches])
    controller, _ = add_arm_controller(builder, dojo, ninja, scenario.controller)
    cut_log = add_cut_log(builder)
    predictions = add_prediction_source(builder, dojo, scenario, launches, cut_log.get_output_port())
    desired_state, desired_acceleration, planner = (command or planner_command(scenario))(
        builder, ninja, dojo, predictions, launches)
    builder.Connect(desired_state, controller.get_input_port_desired_state())
    builder.Connect(desired_acceleration, controller.get_input_port_desired_acceleration())

    state_log = LogVectorOutput(dojo.plant.get_state_output_port(dojo.arm), builder, dt)
    # The torques the plant applies (after the controller's clip: the limit check counts what the arm got),
    # and what the controller asked for (how often the clip acted).
    torque_log = LogVectorOutput(dojo.plant.get_net_actuation_output_port(dojo.arm), builder, dt)
    torque_request_log = LogVectorOutput(controller.GetOutputPort("requested_torque"), builder, dt)

    meshcat = visualizer = history = None
    if scenario.record_replay:
        meshcat = Meshcat()
        dress_scene(meshcat, scenario)
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, dojo.scene_graph, meshcat,
            MeshcatVisualizerParams(publish_period=replay_frame_period_s(scenario.sim.time_step_s),
                                    role=Role.kIllustration))
        history = builder.AddNamedSystem("prediction_history", PredictionHistory(SAMPLE_STEPS * dt))
        builder.Connect(predictions, history.get_input_port())

    diagram = builder.Build()
    simulator = Simulator(diagram)
    _set_initial_state(dojo, scenario, simulator.get_mutable_context())
    display = (ReplayCutDisplay(meshcat, dojo.scene_graph, period_s=replay_frame_period_s(dt))
               if meshcat is not None else None)
    monitor = CutMonitor(dojo=dojo, ninja=ninja, config=scenario.cutting, time_step_s=dt, log=cut_log,
                         display=display)
    monitor.install(simulator)
    return Episode(scenario=scenario, ninja=ninja, launches=launches, dojo=dojo, diagram=diagram,
                   simulator=simulator, monitor=monitor, planner=planner, state_log=state_log,
                   torque_log=torque_log, torque_request_log=torque_request_log, visualizer=visualizer,
                   meshcat=meshcat, prediction_history=history,
                   wall_time_s=time.perf_counter() - started, predictions=predictions)


def _set_initial_state(dojo: Dojo, scenario: Scenario, root_context: Context) -> None:
    """The arm at rest where its planner keeps it (``registry.rest_q``), every object and piece body parked
    until its launch."""
    plant_context = dojo.plant.GetMyMutableContextFromRoot(root_context)
    dojo.plant.SetPositions(plant_context, dojo.arm, rest_q(scenario.planner))
    park_everything(dojo, plant_context)


def check_resources(scenario: Scenario) -> None:
    """Raise ``ScenarioError`` (one line) when the scenario needs what this machine cannot give: Drake's
    official iiwa 7 model (``sim.official_arm_model``) fetched from the internet, when it cannot be fetched.

    Run before an episode, so that it fails before simulating rather than with a traceback.
    """
    if not scenario.sim.official_arm_model:
        return
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)  # Drake announces the download attempt at INFO
    try:
        NinjaModel(official_arm_model=True)
    except RuntimeError:
        raise ScenarioError("sim.official_arm_model: true needs Drake's official iiwa 7 model, downloaded from "
                            "the internet, and it could not be fetched here (no network?); leave it false to use "
                            "the project's offline iiwa 7 model") from None
    finally:
        drake_log.setLevel(level)


def run(scenario: Scenario) -> EpisodeResult:
    """Simulate one episode of ``scenario`` and return its results (nothing is written to disk)."""
    episode = build_episode(scenario)
    episode.advance_to(scenario.sim.duration_s, stop_when_settled=scenario.sim.stop_when_settled)
    result = episode.result()
    result.replay_html = episode.replay_html(result)
    release_diagram(episode.diagram)  # nothing reads the diagram again: free it (see fruitninja.resources)
    return result


def _out_of_reach_for_good(offset_m: np.ndarray, velocity_mps: np.ndarray, reach_m: float) -> bool:
    """True when a ballistic object at ``offset_m`` (W, m, from the centre of a sphere of radius ``reach_m``)
    moving at ``velocity_mps`` never enters that sphere again: below it and not rising, or outside it
    horizontally and not coming closer (gravity only changes the vertical velocity)."""
    below = offset_m[2] < -reach_m and velocity_mps[2] <= 0.0
    away = (np.hypot(offset_m[0], offset_m[1]) > reach_m
            and offset_m[0] * velocity_mps[0] + offset_m[1] * velocity_mps[1] >= 0.0)
    return bool(below or away)


def _combo_sizes(objects: list[FruitResult], swings) -> list[int]:
    """How many fruit each swing sliced: slices grouped by the executed swing moving at their cut time.

    A fruit that falls onto the resting blade belongs to no swing. A swing is a ``SwingPlan`` the arm ran;
    re-plans of one continuous swing share its ``swing_id``.
    """
    groups: dict[object, int] = {}
    for fruit in objects:
        if fruit.outcome != "sliced":
            continue
        t = fruit.cut_time_s
        moving = [s for s in swings if s.start_time_s <= t <= s.end_time_s]
        if not moving:
            continue
        swing = moving[-1]
        key = swing.swing_id if swing.swing_id >= 0 else id(swing)
        groups[key] = groups.get(key, 0) + 1
    return sorted(groups.values(), reverse=True)


def _fruit_results(dojo, launches: list[Launch], events: list[CutEvent]) -> list[FruitResult]:
    results = []
    for fruit, launch in zip(dojo.fruits, launches, strict=True):
        contacts = [e for e in events if e.fruit_id == fruit.fruit_id]
        cut = next((e for e in contacts if e.outcome == "sliced"), None)
        if launch.is_bomb:
            outcome = "hit" if contacts else "avoided"
        else:
            outcome = "sliced" if cut is not None else ("bumped" if contacts else "missed")
        results.append(FruitResult(fruit_id=fruit.fruit_id, color=fruit.color, outcome=outcome,
                                   cut_time_s=None if cut is None else cut.time_s,
                                   blade_speed_mps=None if cut is None else cut.blade_speed_mps,
                                   launch=launch, contacts=contacts))
    return results


def _attribute_plans(plans: list[SwingPlan], launches: list[Launch]) -> None:
    """Set each plan's ``target_fruit_id`` (and each of its cuts' and skipped fruit's): the launched fruit
    nearest where the planner saw that fruit."""
    for plan in plans:
        for item in (plan, *plan.cuts, *plan.skipped):
            if item.observed_point_W is None:
                continue
            distances = [np.linalg.norm(launch.state_at(plan.plan_time_s)[0] - item.observed_point_W)
                         for launch in launches]
            nearest = int(np.argmin(distances))
            item.target_fruit_id = nearest if distances[nearest] <= PLAN_ATTRIBUTION_RADIUS_M else None


def _speed_traces(ninja: NinjaModel, times: np.ndarray, states: np.ndarray,
                  every: int = 5) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """At every ``every``-th logged sample: the speed of the katana frame origin, and of the blade's fastest
    point (m/s). A rigid body's point speed is convex along a segment, so the blade's fastest point is one
    of its two ends (the tip, or the guard end)."""
    nq = ninja.num_joints
    blade = ninja.blade
    ends_K = (np.array([0.0, blade.y_min, 0.0]), np.array([0.0, blade.y_max, 0.0]))
    picked_states = states[::every]
    # The katana's spatial velocity once per sample; each point's follows: v_C = v_K + ω × (p_C − p_K).
    twists, rotations = ninja.katana_motions(picked_states[:, :nq], picked_states[:, nq:])
    omega, v_origin = twists[:, :3], twists[:, 3:]
    blade_speeds = np.max([np.linalg.norm(v_origin + np.cross(omega, rotations @ p_K), axis=1) for p_K in ends_K],
                          axis=0) if len(twists) else np.zeros(0)
    picked = times[::every].copy()
    return (picked, np.linalg.norm(v_origin, axis=1)), (picked.copy(), blade_speeds)


def limit_violations(ninja: NinjaModel, states: np.ndarray, torques: np.ndarray) -> dict[str, int]:
    """Logged samples (one per time step) whose joint positions, velocities or applied torques (N·m) left
    the iiwa 7's limits."""
    nq = ninja.num_joints
    q, v = states[:, :nq], states[:, nq:]
    return {
        "position": int(np.sum(np.any((q < ninja.q_lower - 1e-3) | (q > ninja.q_upper + 1e-3), axis=1))),
        "velocity": int(np.sum(np.any(np.abs(v) > VELOCITY_TOLERANCE * ninja.v_max, axis=1))),
        "torque": int(np.sum(np.any(np.abs(torques) > ninja.tau_max, axis=1))),
    }


OUTPUT_FILES = ("episode.json", "episode.html")
"""The files ``write_outputs`` writes into the output folder."""


def write_outputs(result: EpisodeResult, out_dir: str | Path, command: str | None = None) -> dict[str, Path]:
    """Write ``episode.json`` (and ``episode.html`` when recorded) to ``out_dir``, each atomically.

    ``command`` is the command line recorded in ``episode.json``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = {"json": out / "episode.json"}
    atomic_write_text(written["json"], json.dumps(result.to_json(command), indent=2, allow_nan=False) + "\n")
    if result.replay_html is not None:
        written["html"] = out / "episode.html"
        atomic_write_text(written["html"], result.replay_html)
    return written
