"""Cutting: when a blade–fruit contact is a slice and when a bump, and how a sliced fruit splits.

The rule (a first-order energy model; see ``CutRequirement`` and the README's "Cutting" section):

* the blade must meet the fruit edge first: the blade's velocity relative to the fruit, at the contact
  point, within ``max_edge_angle_deg`` of the edge normal x_K;
* fast enough: ½·μ·v_n² ≥ E_cut, where E_cut = work_factor · (R_flesh · A_flesh + R_rind · A_rind) over
  the section the blade's path makes through the fruit (or piece) it touches, μ the reduced mass of that
  piece and the arm's reflected mass at the contact point along the edge normal, v_n the relative speed
  along that normal;
* and the piece must not be of the last generation (``max_generations``).

Otherwise the contact is a bump and the contact model pushes the fruit away. With ``rule: any-touch`` (the
paper's notebook) every blade contact with a fruit splits it, at no cost. Any blade contact with a bomb is
a bomb hit (recorded once per encounter; a bomb is never cut).

A slice is made where the blade goes: the plane through the contact point that holds the edge's long axis
and the relative velocity splits the piece into two convex pieces (``fruitninja.pieces``), which become
real bodies of the running simulation (pre-allocated piece bodies given their shape and mass properties
in the context). The cut pays its work: the blade–fruit relative motion along the edge normal loses E_cut
(and the energy of pushing the pieces apart) through an impulse between the fruit and the arm at the
contact point (through the arm's reflected mass), momentum conserved between them. A new piece does not
collide until it is clear of the blade; the pieces of one fruit never collide with each other.

Contact is found inside the simulation by a ``Simulator`` monitor: after each step it asks the scene graph
for blade–object pairs closer than the blade could close in the next step, judges each at the instant the
blade meets the surface (the step's fraction the distance and closing speed give), before the contact
model acts, and stops ``AdvanceTo`` to record it (and apply a slice) in the Context.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import CollisionFilterDeclaration, GeometryId, GeometrySet, Role
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, DiagramBuilder, EventStatus

from fruitninja.catalogue import ObjectSpec, fruit_kind_names
from fruitninja.pieces import ConvexPiece, MassProperties, Section
from fruitninja.planning.ninja import NinjaModel
from fruitninja.planning.types import CutEvent, CutRequirement, CutRequirements
from fruitninja.resources import CollectableLeafSystem
from fruitninja.scenario import CuttingConfig, Scenario
from fruitninja.world import (
    Dojo,
    ObjectBody,
    park_piece_body,
    retire_object_geometry,
    retire_piece,
    set_mass_properties,
    shape_piece,
    unpark_body,
)

BUMP_DEBOUNCE_S = 0.05
"""Contacts with one piece closer together than this (s) are one bump."""

RELEASE_CLEARANCE_M = 0.005
"""A new piece collides again once its bounding sphere is this far clear of the blade (m), plus what the
blade closes on it in two steps when it is still coming (right after a cut the blade has not yet passed)."""

MIN_PIECE_MASS_FRACTION = 0.01
"""A cut that would leave a piece lighter than this share of its whole fruit is a bump: too thin a slice to
cut off (and too light a body for the contact model's stiffness)."""

CONTACT_SLACK_M = 1e-4
"""Pairs this much farther than the blade closes in a step are judged too (m): the step's own accelerations."""

QUIET_HORIZON_MAX_S = 0.05
"""The monitor skips its per-step test for at most this long (s) after a test that found every object far from
the blade (see ``CutMonitor._quiet_for``)."""

QUIET_STRETCH_MIN_STEPS = 5
"""A quiet stretch at least this many steps long is run with the monitor removed (its per-step call skipped)."""

KNOCK_SPEED_FACTOR = 2.0
"""An object knocked by an arm link leaves it at most this many times the link's speed faster than it came
(an elastic bounce off a body much heavier than itself)."""


# --- the energy model ----------------------------------------------------------------------------------
def section_cut_energy_j(spec: ObjectSpec, cutting: CuttingConfig, section: Section) -> float:
    """The energy (J) splitting ``section`` takes: work_factor · (R_flesh · A_flesh + R_rind · A_rind);
    zero under the any-touch rule."""
    if cutting.rule == "any-touch":
        return 0.0
    fracture = spec.flesh_toughness_j_m2 * section.flesh_area_m2 + spec.rind_toughness_j_m2 * section.rind_area_m2
    return cutting.work_factor * fracture


def cut_requirement(spec: ObjectSpec, cutting: CuttingConfig) -> CutRequirement:
    """The energy model's numbers for one object, for a cut through its middle (the largest section)."""
    whole = ConvexPiece.whole(spec.radius_m, spec.mass_kg)
    section = whole.section(np.array([0.0, 0.0, 1.0]), np.zeros(3), spec.rind_thickness_m)
    return CutRequirement(cut_energy_j=section_cut_energy_j(spec, cutting, section), fruit_mass_kg=spec.mass_kg,
                          max_edge_angle_deg=cutting.max_edge_angle_deg)


def cut_requirements(scenario: Scenario) -> CutRequirements:
    """The requirement of every fruit kind of the catalogue, with the scenario's overrides; the default
    is ``fruit.kind``'s (what a planner assumes of a fruit whose kind it does not know)."""
    by_kind = {name: cut_requirement(scenario.object_spec(0, name), scenario.cutting) for name in fruit_kind_names()}
    return CutRequirements(default=by_kind[scenario.fruit.kind], by_kind=by_kind)


def reduced_mass_kg(a_kg: float, b_kg: float) -> float:
    """Reduced mass (kg) of two masses."""
    return a_kg * b_kg / (a_kg + b_kg)


# --- what the Context holds ----------------------------------------------------------------------------
@dataclass(frozen=True)
class PieceState:
    """A piece made by a cut, as the Context holds it.

    ``fruit_id``/``piece_id`` name it (the pieces of piece k are 2k + 1 and 2k + 2), ``generation`` is how
    often its fruit had been cut to make it; it lives on piece body ``slot`` with ``shape`` in that body's
    frame (its collision geometry is the body's, ``Dojo.piece_slot_geometry[slot]``). Its visuals' ids are
    kept as integers (``GeometryId.get_value()``). ``collidable`` turns True once the piece is clear of the
    blade that made it (until then the blade's collisions with it are filtered out); ``in_play`` turns False
    when it is cut again or its body is taken for a newer piece.
    """

    fruit_id: int
    piece_id: int
    generation: int
    slot: int
    shape: ConvexPiece
    visual_ids: tuple[int, ...]
    born_s: float
    collidable: bool = False
    in_play: bool = True


def piece_generation(piece_id: int) -> int:
    """How often a fruit was cut to make piece ``piece_id`` (0 for the whole fruit)."""
    return int(math.floor(math.log2(piece_id + 1)))


class CutLog(CollectableLeafSystem):
    """Every judged blade–object contact of the episode, in time order, and every piece cuts made; held in
    the Context.

    Abstract states: a tuple of ``CutEvent`` (``fruit_id`` is the dojo's object id) and a tuple of
    ``PieceState``. Output port ``cut_events`` (the events), for systems that must know what has been cut
    (the perception system knows the pieces of what it just cut; an oracle stops predicting a fruit once it
    is cut). The ``CutMonitor`` writes them between ``AdvanceTo`` calls, so a Simulator reset to an earlier
    context replays consistently.
    """

    def __init__(self):
        super().__init__()
        self._events = self.DeclareAbstractState(AbstractValue.Make(()))
        self._pieces = self.DeclareAbstractState(AbstractValue.Make(()))
        self.DeclareStateOutputPort("cut_events", self._events)

    def events(self, root_context: Context) -> tuple[CutEvent, ...]:
        """The events recorded in the diagram context ``root_context``."""
        return self.GetMyContextFromRoot(root_context).get_abstract_state(self._events).get_value()

    def pieces(self, root_context: Context) -> tuple[PieceState, ...]:
        """The pieces cuts have made so far in ``root_context``, in the order they were made."""
        return self.GetMyContextFromRoot(root_context).get_abstract_state(self._pieces).get_value()

    def append(self, root_context: Context, event: CutEvent) -> None:
        """Record ``event`` in the (mutable) diagram context ``root_context``."""
        state = self.GetMyMutableContextFromRoot(root_context).get_mutable_abstract_state(self._events)
        state.set_value((*state.get_value(), event))

    def set_pieces(self, root_context: Context, pieces: tuple[PieceState, ...]) -> None:
        """Replace the piece table in the (mutable) diagram context ``root_context``."""
        self.GetMyMutableContextFromRoot(root_context).get_mutable_abstract_state(self._pieces).set_value(pieces)


def add_cut_log(builder: DiagramBuilder) -> CutLog:
    """Add the episode's ``CutLog`` (named ``cut_log``) to ``builder``."""
    return builder.AddNamedSystem("cut_log", CutLog())


class CutDisplay(Protocol):
    """What shows the cuts in a replay: hides the geometries a cut removed and shows the ones it added,
    from the first replay frame after ``time_s`` (s)."""

    def swap(self, root_context: Context, hidden: list[GeometryId], shown: list[GeometryId], time_s: float) -> None:
        ...


# --- the monitor ---------------------------------------------------------------------------------------
@dataclass
class _Target:
    """What the blade can touch: a whole object (``piece`` None) or a piece, and the body it is on."""

    fruit: ObjectBody
    body: object
    shape: ConvexPiece
    piece: PieceState | None

    @property
    def key(self) -> tuple[int, int]:
        return (self.fruit.fruit_id, 0 if self.piece is None else self.piece.piece_id)

    @property
    def generation(self) -> int:
        return 0 if self.piece is None else self.piece.generation


@dataclass
class _View:
    """What the monitor derives from the Context's log (recomputed when it changes, never kept beside it)."""

    events: tuple
    pieces: tuple
    targets_by_geometry: dict[int, _Target]
    targets: list[_Target]
    shielded: list[PieceState]
    last_contact: dict[tuple[int, int], float]
    sliced: set[int]
    # Where each target's and each shielded piece's body origin sits in the plant's position vector (a free
    # body: quaternion, then xyz), and their bounding radii, for a cheap test before exact queries.
    target_origins: np.ndarray
    target_velocity_indices: np.ndarray
    target_radii: np.ndarray
    shielded_origins: np.ndarray


@dataclass
class _Contact:
    """A judged contact waiting to be recorded (and a slice applied) once ``AdvanceTo`` stops."""

    target: _Target
    event: CutEvent
    plane_point_W: np.ndarray
    plane_normal_W: np.ndarray
    edge_W: np.ndarray
    blade_point_W: np.ndarray
    blade_mass_kg: float


@dataclass
class _Release:
    """A piece clear of the blade, to be made collidable once ``AdvanceTo`` stops."""

    piece: PieceState


@dataclass
class CutMonitor:
    """A ``Simulator`` monitor that finds blade–object contacts, judges each one and splits what is sliced.

    Use ``install(simulator)``, then call ``advance(simulator, t_end)`` instead of ``AdvanceTo``: it runs
    at full speed, stops at each contact worth recording, records it in ``log`` (the diagram's ``CutLog``)
    and applies each slice at once. Everything the monitor knows of the episode is in that log. ``display``
    (optional) shows the cuts in a replay.
    """

    dojo: Dojo
    ninja: NinjaModel
    config: CuttingConfig
    time_step_s: float
    log: CutLog
    display: CutDisplay | None = None
    pending: _Contact | _Release | None = None
    _view_cache: _View | None = field(default=None, repr=False)
    # (from, until) in sim time: no object can come near the blade before ``until`` (set by a test at
    # ``from``), and the advance that set it (a new advance may follow launches or a reset Context).
    _quiet: tuple[float, float, int] | None = field(default=None, repr=False)
    _advances: int = field(default=0, repr=False)
    # Set when the monitor stops the simulator to skip a quiet stretch: the step time (s) to run to unwatched.
    _quiet_until_s: float | None = field(default=None, repr=False)

    def __post_init__(self):
        self._plant = self.dojo.plant
        self._whole_shapes = {fruit.fruit_id: ConvexPiece.whole(fruit.radius_m, fruit.spec.mass_kg)
                              for fruit in self.dojo.fruits}
        blade = self.ninja.blade
        self._blade_centre_K = np.array([0.0, 0.5 * (blade.y_min + blade.y_max), 0.0])
        self._blade_half_size = 0.5 * np.array([blade.width, blade.y_max - blade.y_min, blade.thickness])
        # No point of the blade, nor of any arm link (their lever arms are shorter), moves faster than this
        # (m/s) while the controller keeps the joints under their speed limits.
        self._arm_speed_bound = self.ninja.blade_speed_bound(self.ninja.v_max)

    def install(self, simulator: Simulator) -> None:
        """Make this the simulator's monitor."""
        simulator.set_monitor(self._monitor)

    def advance(self, simulator: Simulator, t_end: float) -> None:
        """Advance to ``t_end`` (s), recording every contact and splitting every fruit sliced on the way."""
        while self.advance_to_contact(simulator, t_end):
            self.apply_pending(simulator)

    def advance_to_contact(self, simulator: Simulator, t_end: float) -> bool:
        """Advance towards ``t_end`` (s); stop early, and return True, when a contact (or a piece clear of the
        blade) waits to be applied with ``apply_pending``. The context then holds the state just before it."""
        self._advances += 1  # objects may have been launched, moved or the Context reset since the last call
        while self.pending is None:
            simulator.AdvanceTo(t_end)
            if self._quiet_until_s is None:
                break
            # The monitor stopped at the start of a quiet stretch: run it without the monitor (a Python call
            # at every step costs more than the test it would skip), then watch again.
            quiet_end, self._quiet_until_s = min(self._quiet_until_s, t_end), None
            simulator.clear_monitor()
            try:
                simulator.AdvanceTo(quiet_end)
            finally:
                simulator.set_monitor(self._monitor)
            if quiet_end >= t_end:  # another AdvanceTo(t_end) would handle the events due at t_end now
                break
        return self.pending is not None

    def apply_pending(self, simulator: Simulator) -> CutEvent | None:
        """Record the waiting contact in the Context (applying a slice) or let a clear piece collide again;
        returns the contact's event (None for a piece let go)."""
        pending, self.pending = self.pending, None
        self._quiet = None
        root_context = simulator.get_mutable_context()
        if isinstance(pending, _Release):
            self._release(root_context, pending.piece)
            return None
        event = self._apply_slice(root_context, pending) if pending.event.outcome == "sliced" else pending.event
        self.log.append(root_context, event)
        return event

    def events(self, root_context: Context) -> tuple[CutEvent, ...]:
        """Every contact recorded so far in ``root_context`` (the log's)."""
        return self.log.events(root_context)

    def sliced(self, root_context: Context) -> set[int]:
        """Ids of the objects sliced so far in ``root_context``."""
        return set(self._view(root_context).sliced)

    def pieces(self, root_context: Context) -> tuple[PieceState, ...]:
        """Every piece made so far in ``root_context`` (the log's)."""
        return self.log.pieces(root_context)

    # ----------------------------------------------------------------------------------------------
    def _view(self, root_context: Context) -> _View:
        events, pieces = self.log.events(root_context), self.log.pieces(root_context)
        cached = self._view_cache
        if cached is not None and cached.events is events and cached.pieces is pieces:
            return cached
        cut = {(e.fruit_id, e.piece_id) for e in events if e.outcome == "sliced"}
        targets, by_geometry = [], {}
        for fruit in self.dojo.fruits:
            if (fruit.fruit_id, 0) not in cut:
                target = _Target(fruit, fruit.body, self._whole_shapes[fruit.fruit_id], None)
                targets.append(target)
                by_geometry[fruit.geometry.get_value()] = target
        shielded = []
        for piece in pieces:
            if not piece.in_play:
                continue
            if not piece.collidable:
                shielded.append(piece)
                continue
            target = _Target(self.dojo.fruits[piece.fruit_id], self.dojo.piece_slots[piece.slot], piece.shape, piece)
            targets.append(target)
            by_geometry[self.dojo.piece_slot_geometry[piece.slot].get_value()] = target
        last = {}
        for e in events:
            last[(e.fruit_id, e.piece_id)] = e.time_s
        slot_bodies = [self.dojo.piece_slots[piece.slot] for piece in shielded]
        self._view_cache = _View(events, pieces, by_geometry, targets, shielded, last,
                                 {e.fruit_id for e in events if e.outcome == "sliced"},
                                 _origin_indices([t.body for t in targets]),
                                 _translational_velocity_indices([t.body for t in targets]),
                                 np.array([t.shape.bounding_radius_m for t in targets]),
                                 _origin_indices(slot_bodies))
        return self._view_cache

    def _state_time(self, root_context: Context) -> float:
        """The time (s) the discrete plant's state in ``root_context`` is of: the plant's update at step k
        computes the state of step k + 1, and the simulator may call the monitor between steps (at other
        systems' event times), so it is the context's time rounded up to the step grid."""
        return math.ceil(root_context.get_time() / self.time_step_s - 1e-9) * self.time_step_s

    def _blade_closing_speed(self, plant_context: Context, X_WK: RigidTransform, pieces: list[PieceState],
                             centres_W: np.ndarray) -> np.ndarray:
        """How fast (m/s) the blade's point nearest each piece's centre closes on it (negative: leaving)."""
        plant = self._plant
        V_WK = plant.EvalBodySpatialVelocityInWorld(plant_context, self.dojo.katana_body)
        R_WK = X_WK.rotation().matrix()
        p_K = (centres_W - X_WK.translation()) @ R_WK - self._blade_centre_K
        nearest_W = X_WK.translation() + (np.clip(p_K, -self._blade_half_size, self._blade_half_size)
                                          + self._blade_centre_K) @ R_WK.T
        speeds = []
        for piece, centre, nearest in zip(pieces, centres_W, nearest_W, strict=True):
            v_blade = V_WK.translational() + np.cross(V_WK.rotational(), nearest - X_WK.translation())
            v_piece = plant.EvalBodySpatialVelocityInWorld(plant_context, self.dojo.piece_slots[piece.slot])
            towards = centre - nearest
            speeds.append(float((v_blade - v_piece.translational()) @ towards / max(np.linalg.norm(towards), 1e-9)))
        return np.array(speeds)

    def _blade_box_distance(self, X_WK: RigidTransform, p_W: np.ndarray) -> np.ndarray:
        """Distance (m) from points ``p_W`` (N, 3) to the blade box (0 inside)."""
        p_K = (np.atleast_2d(p_W) - X_WK.translation()) @ X_WK.rotation().matrix() - self._blade_centre_K
        return np.linalg.norm(np.maximum(np.abs(p_K) - self._blade_half_size, 0.0), axis=1)

    def _quiet_for(self, plant_context: Context, view: _View, gaps_m: np.ndarray) -> float:
        """How long (s, at most ``QUIET_HORIZON_MAX_S``) no target can come within the test's look-ahead of
        the blade, given each target's gap ``gaps_m`` (m) beyond it now: the gap over a bound on how fast it
        can close (the blade's fastest point, the target's speed and what gravity adds, and a knock by an
        arm link, which moves no faster than the blade's fastest point)."""
        velocities = self._plant.GetVelocities(plant_context)
        speeds = np.linalg.norm(velocities[view.target_velocity_indices], axis=1)
        closing = (1.0 + KNOCK_SPEED_FACTOR) * self._arm_speed_bound + speeds + 9.81 * QUIET_HORIZON_MAX_S
        return float(min(QUIET_HORIZON_MAX_S, np.min(gaps_m / closing)))

    def _monitor(self, root_context: Context) -> EventStatus:
        now = root_context.get_time()
        quiet = self._quiet
        if quiet is not None and quiet[2] == self._advances and quiet[0] <= now < quiet[1]:
            return EventStatus.DidNothing()
        view = self._view(root_context)
        plant_context = self._plant.GetMyContextFromRoot(root_context)
        X_WK = self._plant.EvalBodyPoseInWorld(plant_context, self.dojo.katana_body)
        positions = self._plant.GetPositions(plant_context)
        if view.shielded:
            centres = positions[view.shielded_origins]
            clearance = self._blade_box_distance(X_WK, centres)
            closing = self._blade_closing_speed(plant_context, X_WK, view.shielded, centres)
            for piece, distance, approach in zip(view.shielded, clearance, closing, strict=True):
                margin = RELEASE_CLEARANCE_M + max(approach, 0.0) * 2.0 * self.time_step_s
                if distance > piece.shape.bounding_radius_m + margin:
                    self.pending = _Release(piece)
                    return EventStatus.ReachedTermination(None, f"piece {piece.fruit_id}.{piece.piece_id} clear")
        if not view.targets:
            if not view.shielded:  # nothing to touch until a launch (a new advance) or a piece is released
                self._quiet = (now, math.inf, self._advances)
            return EventStatus.DidNothing()
        # A blade point moves at most ~10 m/s relative to a fruit: look that far ahead over two steps.
        lookahead = max(0.02, 20.0 * self.time_step_s)
        distances = self._blade_box_distance(X_WK, positions[view.target_origins])
        gaps = distances - view.target_radii - lookahead
        if not np.any(gaps <= 0.0):
            if not view.shielded:
                until = now + self._quiet_for(plant_context, view, gaps)
                self._quiet = (now, until, self._advances)
                # The last step time before ``until``: the monitor's test there (which the stretch skips)
                # would still have found nothing within its step.
                last_quiet_step = math.ceil(until / self.time_step_s - 1.0 - 1e-9) * self.time_step_s
                if last_quiet_step - now >= QUIET_STRETCH_MIN_STEPS * self.time_step_s:
                    self._quiet_until_s = last_quiet_step
                    return EventStatus.ReachedTermination(None, "quiet stretch")
            return EventStatus.DidNothing()
        query = self._plant.get_geometry_query_input_port().Eval(plant_context)
        blade = self.dojo.blade_geometry
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(lookahead):
            blade_is_a = pair.id_A == blade
            if not (blade_is_a or pair.id_B == blade):
                continue
            target = view.targets_by_geometry.get((pair.id_B if blade_is_a else pair.id_A).get_value())
            if target is None:
                continue
            contact = self._judge(plant_context, target, query, pair, blade_is_a, self._state_time(root_context))
            if contact is None:
                continue
            since_last = contact.event.time_s - view.last_contact.get(target.key, -np.inf)
            if contact.event.outcome != "sliced" and since_last <= BUMP_DEBOUNCE_S:
                continue
            # Stop here: the contact is recorded in the Context (and a slice applied) before the next step.
            self.pending = contact
            return EventStatus.ReachedTermination(None, f"object {target.fruit.fruit_id} {contact.event.outcome}")
        return EventStatus.DidNothing()

    def _judge(self, plant_context: Context, target: _Target, query, pair, blade_is_a: bool,
               time_s: float) -> _Contact | None:
        """The cut rule for a blade–object pair, at the instant the blade meets the surface; None when
        they do not meet within the next step."""
        plant = self._plant
        blade_geometry, other_geometry = (pair.id_A, pair.id_B) if blade_is_a else (pair.id_B, pair.id_A)
        p_blade_W = query.GetPoseInWorld(blade_geometry).multiply(pair.p_ACa if blade_is_a else pair.p_BCb)
        p_other_W = query.GetPoseInWorld(other_geometry).multiply(pair.p_BCb if blade_is_a else pair.p_ACa)
        X_WK = plant.EvalBodyPoseInWorld(plant_context, self.dojo.katana_body)
        V_WK = plant.EvalBodySpatialVelocityInWorld(plant_context, self.dojo.katana_body)
        v_blade = V_WK.translational() + np.cross(V_WK.rotational(), p_blade_W - X_WK.translation())
        X_WB = plant.EvalBodyPoseInWorld(plant_context, target.body)
        V_WB = plant.EvalBodySpatialVelocityInWorld(plant_context, target.body)
        v_fruit = V_WB.translational() + np.cross(V_WB.rotational(), p_blade_W - X_WB.translation())
        relative = v_blade - v_fruit
        # When the blade meets the surface: distance over the closing speed along the witness direction.
        distance = float(pair.distance)
        if distance > 0.0:
            towards = (p_other_W - p_blade_W) / max(np.linalg.norm(p_other_W - p_blade_W), 1e-12)
            closing = float(relative @ towards)
            if closing <= 0.0 or distance > closing * self.time_step_s + CONTACT_SLACK_M:
                return None
            lead_s = min(distance / closing, self.time_step_s)
        else:
            lead_s = 0.0
        contact_W = p_blade_W + relative * lead_s     # where the blade meets the fruit, in the fruit's frame now
        R_WK = X_WK.rotation().matrix()
        edge_W, tip_W = R_WK[:, 0], R_WK[:, 1]
        speed = float(np.linalg.norm(relative))
        normal_speed = float(relative @ edge_W)
        angle = float(np.degrees(np.arccos(np.clip(normal_speed / max(speed, 1e-9), -1.0, 1.0))))
        # The plane the blade's path makes: the edge's long axis and the relative velocity.
        plane_normal = np.cross(tip_W, relative)
        plane_normal = R_WK[:, 2] if np.linalg.norm(plane_normal) < 1e-6 * max(speed, 1e-9) else (
            plane_normal / np.linalg.norm(plane_normal))
        q_arm = plant.GetPositions(plant_context, self.dojo.arm)
        p_KC = X_WK.inverse().multiply(p_blade_W)
        blade_mass = self.ninja.effective_mass(q_arm, p_KC, edge_W)
        spec = target.fruit.spec
        fruit_mass = target.shape.mass.mass_kg
        R_WB = X_WB.rotation()
        n_B = R_WB.inverse() @ plane_normal
        offset_B = target.shape.split_offset(n_B, X_WB.inverse().multiply(contact_W))
        section = target.shape.section(n_B, offset_B * n_B, spec.rind_thickness_m)
        cut_energy = section_cut_energy_j(spec, self.config, section)
        mu = reduced_mass_kg(fruit_mass, blade_mass)
        margin = 0.5 * mu * max(normal_speed, 0.0) ** 2 - cut_energy
        blade_normal = float(v_blade @ edge_W)
        ratio = 0.5 * mu * max(blade_normal, 0.0) ** 2 / cut_energy if cut_energy > 0.0 else None
        outcome, reason = self._verdict(target, angle, margin, cut_energy)
        event = CutEvent(
            fruit_id=target.fruit.fruit_id, time_s=time_s + lead_s, point_W=contact_W,
            blade_speed_mps=float(np.linalg.norm(v_blade)), relative_speed_mps=speed, edge_angle_deg=angle,
            energy_margin_j=margin, outcome=outcome, piece_id=target.key[1], generation=target.generation,
            reason=reason, normal_speed_mps=normal_speed, blade_normal_speed_mps=blade_normal,
            blade_mass_kg=blade_mass, fruit_mass_kg=fruit_mass, cut_energy_j=cut_energy,
            cut_area_m2=section.area_m2, rind_area_m2=section.rind_area_m2, blade_alone_ratio=ratio)
        return _Contact(target, event, contact_W, plane_normal, edge_W, p_blade_W, blade_mass)

    def _verdict(self, target: _Target, angle: float, margin: float, cut_energy: float) -> tuple[str, str]:
        """The outcome of a contact and, when it is not a slice, why."""
        if target.fruit.is_bomb:
            return "bomb", "the blade touched a bomb"
        if target.generation >= self.config.max_generations:
            return "bumped", f"a piece of the last generation ({self.config.max_generations}) is not cut again"
        if self.config.rule == "any-touch":
            return "sliced", ""
        if angle > self.config.max_edge_angle_deg:
            return "bumped", f"edge angle {angle:.0f}° beyond {self.config.max_edge_angle_deg:g}° (not edge first)"
        if margin < 0.0:
            return "bumped", f"{margin + cut_energy:.2f} J available, {cut_energy:.2f} J needed to cut"
        return "sliced", ""

    # ----------------------------------------------------------------------------------------------
    def _release(self, root_context: Context, piece: PieceState) -> None:
        """Let the blade touch a piece again once it is clear of it."""
        scene_graph = self.dojo.scene_graph
        sg_context = scene_graph.GetMyMutableContextFromRoot(root_context)
        scene_graph.collision_filter_manager(sg_context).Apply(CollisionFilterDeclaration().AllowBetween(
            GeometrySet(self.dojo.blade_geometry), GeometrySet(self.dojo.piece_slot_geometry[piece.slot])))
        pieces = self.log.pieces(root_context)
        self.log.set_pieces(root_context, tuple(replace(p, collidable=True) if p is piece else p for p in pieces))

    def _take_slots(self, root_context: Context, pieces: list[PieceState], count: int,
                    plant_context: Context) -> tuple[list[int], list[PieceState]]:
        """``count`` piece bodies for new pieces: free ones first, else those of the lowest pieces in play
        (retired for it). Returns the slots and the pieces retired."""
        hosted = {p.slot: p for p in pieces if p.in_play}
        free = [k for k in range(len(self.dojo.piece_slots)) if k not in hosted]
        taken, retired = free[:count], []
        if len(taken) < count:
            by_height = sorted(hosted.values(), key=lambda p: self._plant.EvalBodyPoseInWorld(
                plant_context, self.dojo.piece_slots[p.slot]).translation()[2])
            for piece in by_height[:count - len(taken)]:
                taken.append(piece.slot)
                retired.append(piece)
        return taken, retired

    def _apply_slice(self, root_context: Context, contact: _Contact) -> CutEvent:
        """Split the sliced piece along the blade's plane, pay the cut from the blade–fruit motion, and make
        the two pieces bodies of the simulation. Returns the event with the cut's energies filled in."""
        plant = self._plant
        context = plant.GetMyMutableContextFromRoot(root_context)
        target, event = contact.target, contact.event
        if len(self.dojo.piece_slots) < 2:
            raise RuntimeError("the dojo has no piece bodies to cut a fruit into (cutting.max_generations?)")
        X_WB = plant.EvalBodyPoseInWorld(context, target.body)
        V_WB = plant.EvalBodySpatialVelocityInWorld(context, target.body)
        R_WB = X_WB.rotation().matrix()
        n_B = R_WB.T @ contact.plane_normal_W
        p_B = X_WB.inverse().multiply(contact.plane_point_W)
        (shape_a, p_BA), (shape_b, p_BB) = target.shape.split(n_B, p_B)
        lightest = min(shape_a.mass.mass_kg, shape_b.mass.mass_kg)
        if lightest < MIN_PIECE_MASS_FRACTION * target.fruit.spec.mass_kg:
            return replace(event, outcome="bumped", reason=f"too thin a slice to cut off ({1000 * lightest:.1f} g)")
        v, omega = V_WB.translational(), V_WB.rotational()
        q_arm = plant.GetPositions(context, self.dojo.arm)
        v_arm = plant.GetVelocities(context, self.dojo.arm)

        # The pieces as they leave: the parent's motion, then pushed apart along the plane's normal and spun.
        n_W = contact.plane_normal_W
        spin_axis = np.cross(n_W, contact.edge_W)
        spin_axis = spin_axis / max(np.linalg.norm(spin_axis), 1e-9)
        shapes, offsets = (shape_a, shape_b), (R_WB @ p_BA, R_WB @ p_BB)
        masses = np.array([s.mass.mass_kg for s in shapes])
        inertias_W = [R_WB @ tumbling_mass(s.mass).inertia @ R_WB.T for s in shapes]

        def leaving(scale: float, common: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
            push = 2.0 * self.config.separation_speed_mps * reduced_mass_kg(*masses) * scale
            twist = 2.0 * self.config.spin_radps * scale / sum(
                1.0 / float(spin_axis @ inertia @ spin_axis) for inertia in inertias_W)
            states = []
            for sign, mass, inertia, offset in zip((-1.0, 1.0), masses, inertias_W, offsets, strict=True):
                v_piece = common + np.cross(omega, offset) + sign * push / mass * n_W
                w_piece = omega + sign * np.linalg.solve(inertia, twist * spin_axis)
                states.append((v_piece, w_piece))
            return states

        def pieces_energy(states) -> float:
            return sum(0.5 * m * vp @ vp + 0.5 * wp @ inertia @ wp
                       for m, inertia, (vp, wp) in zip(masses, inertias_W, states, strict=True))

        at_rest_apart = pieces_energy(leaving(0.0, v))
        separation = pieces_energy(leaving(1.0, v)) - at_rest_apart
        mu = reduced_mass_kg(target.shape.mass.mass_kg, contact.blade_mass_kg)
        normal_speed = max(event.normal_speed_mps, 0.0)
        available = 0.5 * mu * normal_speed**2
        scale = 1.0
        if available < event.cut_energy_j + separation:
            # Too little left to push the pieces fully apart: they leave as fast as the energy allows.
            low, high = 0.0, 1.0
            for _ in range(40):
                middle = 0.5 * (low + high)
                low, high = (middle, high) if pieces_energy(leaving(middle, v)) - at_rest_apart <= max(
                    available - event.cut_energy_j, 0.0) else (low, middle)
            scale = low
            separation = pieces_energy(leaving(scale, v)) - at_rest_apart
        work = min(event.cut_energy_j + separation, available)
        impulse = mu * (normal_speed - math.sqrt(max(normal_speed**2 - 2.0 * work / mu, 0.0)))

        # The impulse: the fruit gains it along the edge normal, the arm loses it at the contact point.
        energy_before = self._arm_energy(q_arm, v_arm) + _body_energy(target.shape, R_WB, v, omega)
        X_WK = plant.EvalBodyPoseInWorld(context, self.dojo.katana_body)
        jacobian, mass_matrix = self._arm_jacobian_and_mass(q_arm, X_WK, contact.blade_point_W)
        v_arm_after = v_arm - impulse * np.linalg.solve(mass_matrix, jacobian.T @ contact.edge_W)
        v_after = v + impulse / target.shape.mass.mass_kg * contact.edge_W
        states = leaving(scale, v_after)
        plant.SetVelocities(context, self.dojo.arm, v_arm_after)

        pieces = list(self.log.pieces(root_context))
        hidden, shown = [], []
        scene_graph = self.dojo.scene_graph
        ids = _geometry_ids(scene_graph, scene_graph.GetMyContextFromRoot(root_context))
        # The fruit or piece that was cut leaves the simulation: a whole fruit's body flies on, touched and
        # seen by nothing; a piece's body is free for one of the new pieces.
        if target.piece is None:
            retire_object_geometry(self.dojo, root_context, target.fruit)
            hidden += list(scene_graph.model_inspector().GetGeometries(
                plant.GetBodyFrameIdOrThrow(target.fruit.body.index()), Role.kIllustration))
        else:
            visuals = tuple(ids[g] for g in target.piece.visual_ids)
            retire_piece(self.dojo, root_context, target.piece.slot, visuals)
            hidden += list(visuals)
            pieces[pieces.index(target.piece)] = replace(target.piece, in_play=False)
        slots, retired = self._take_slots(root_context, pieces, 2, context)
        for old in retired:
            retire_piece(self.dojo, root_context, old.slot, tuple(ids[g] for g in old.visual_ids))
            hidden += [ids[g] for g in old.visual_ids]
            pieces[pieces.index(old)] = replace(old, in_play=False)
            park_piece_body(self.dojo, context, old.slot)
        spec = target.fruit.spec
        for index, (slot, shape, offset, (v_piece, w_piece)) in enumerate(
                zip(slots, shapes, offsets, states, strict=True)):
            piece_id = 2 * target.key[1] + 1 + index
            body = self.dojo.piece_slots[slot]
            visuals = shape_piece(self.dojo, root_context, slot, shape,
                                  f"fruit{target.fruit.fruit_id}_piece{piece_id}", spec.rgba, spec.flesh_rgba)
            set_mass_properties(plant, context, body, tumbling_mass(shape.mass))
            unpark_body(context, body)
            plant.SetFreeBodyPose(context, body, RigidTransform(X_WB.rotation(), X_WB.translation() + offset))
            plant.SetFreeBodySpatialVelocity(context, body, SpatialVelocity(w_piece, v_piece))
            shown += list(visuals)
            pieces.append(PieceState(target.fruit.fruit_id, piece_id, target.generation + 1, slot, shape,
                                     tuple(g.get_value() for g in visuals), born_s=event.time_s))
        self._filter_new_pieces(root_context, slots)
        self.log.set_pieces(root_context, tuple(pieces))
        if self.display is not None:
            self.display.swap(root_context, hidden, shown, event.time_s)

        energy_after = self._arm_energy(q_arm, v_arm_after) + sum(
            _body_energy(shape, R_WB, vp, wp) for shape, (vp, wp) in zip(shapes, states, strict=True))
        offset = abs(target.shape.plane_distance_m(n_B, target.shape.split_offset(n_B, p_B) * n_B))
        return replace(event, kinetic_energy_before_j=energy_before, work_j=work,
                       kinetic_energy_after_j=energy_after, impulse_n_s=impulse, plane_offset_m=offset,
                       piece_masses_kg=tuple(float(m) for m in masses))

    def _filter_new_pieces(self, root_context: Context, slots: list[int]) -> None:
        """The new pieces on ``slots`` touch no other object or piece (``Dojo.object_geometries``), and the
        blade not until they are clear of it. ``ChangeShape`` drops a reshaped geometry's filters, so they are
        declared again: without it, a piece would knock a fruit still in flight off its path (then the
        camera's track and the swing aimed at it miss)."""
        scene_graph = self.dojo.scene_graph
        manager = scene_graph.collision_filter_manager(scene_graph.GetMyMutableContextFromRoot(root_context))
        new = GeometrySet([self.dojo.piece_slot_geometry[slot] for slot in slots])
        manager.Apply(CollisionFilterDeclaration()
                      .ExcludeWithin(self.dojo.object_geometries())
                      .ExcludeBetween(GeometrySet(self.dojo.blade_geometry), new))

    def _arm_energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """Kinetic energy (J) of the arm and katana at joint state (q, v)."""
        self.ninja.set_q(q, v)
        return float(self.ninja.plant.CalcKineticEnergy(self.ninja.context))

    def _arm_jacobian_and_mass(self, q: np.ndarray, X_WK: RigidTransform,
                               p_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The translational Jacobian (3×7) of the katana point at ``p_W`` and the arm's mass matrix (7×7)."""
        jacobian = self.ninja.point_jacobian(q, X_WK.inverse().multiply(p_W))[3:]
        return jacobian, self.ninja.plant.CalcMassMatrix(self.ninja.context)


def _origin_indices(bodies: list) -> np.ndarray:
    """Indices (N, 3) of the free bodies' origins (x, y, z) in the plant's position vector."""
    return np.array([[body.floating_positions_start() + 4 + axis for axis in range(3)] for body in bodies],
                    dtype=int).reshape(-1, 3)


def _translational_velocity_indices(bodies: list) -> np.ndarray:
    """Indices (N, 3) of the free bodies' translational velocities in the plant's velocity vector (a free
    body: angular, then translational velocity)."""
    return np.array([[body.floating_velocities_start_in_v() + 3 + axis for axis in range(3)] for body in bodies],
                    dtype=int).reshape(-1, 3)


def tumbling_mass(mass: MassProperties) -> MassProperties:
    """The mass properties a piece body flies with in the plant: ``mass``'s mass and centre of mass, and an
    isotropic inertia with the same trace (the mean of its principal moments, kg·m²).

    The discrete plant takes a free body's gyroscopic term (ω × Iω) explicitly: for an unequal inertia
    (a cap, or a sliver) spinning fast, as a piece knocked by the blade does, that adds energy at every
    step, and the spin grows without bound (in a `bombs` episode a cap knocked to 240 rad/s spun at 1,600
    rad/s 2.7 s later and then went to NaN, which ended the episode with an error). With an isotropic
    inertia the term is zero and a piece in free flight keeps its spin. The cut's bookkeeping (the pieces'
    leaving spin and their kinetic energy) uses the same inertia, so the plant loses exactly the cut's energy.
    """
    moment = float(np.trace(np.asarray(mass.inertia, float))) / 3.0
    return MassProperties(mass_kg=mass.mass_kg, com=np.asarray(mass.com, float), inertia=moment * np.eye(3))


def _body_energy(shape: ConvexPiece, R_WB: np.ndarray, v_com: np.ndarray, omega: np.ndarray) -> float:
    """Kinetic energy (J) of a piece moving at ``v_com`` (m/s) and spinning at ``omega`` (rad/s, W)."""
    inertia_W = R_WB @ tumbling_mass(shape.mass).inertia @ R_WB.T
    return float(0.5 * shape.mass.mass_kg * v_com @ v_com + 0.5 * omega @ inertia_W @ omega)


def _geometry_ids(scene_graph, sg_context: Context) -> dict[int, GeometryId]:
    """Every geometry of the scene graph context, by ``get_value()``."""
    inspector = scene_graph.get_query_output_port().Eval(sg_context).inspector()
    return {g.get_value(): g for g in inspector.GetAllGeometryIds()}
