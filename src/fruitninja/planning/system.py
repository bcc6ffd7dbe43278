"""The planner as a Drake system: reads what is in view and the arm's measured state, plans, commands the arm.

``SwingPlannerSystem`` wakes up every ``PlannerConfig.period_s``. Its inputs are the fruit predictions
(``predictions``), the arm's measured joint state (``arm_state``, as a real controller reads its encoders)
and every judged blade contact (``cut_events``); its outputs are the desired joint state and acceleration
that the dojo's controller tracks. Everything it knows is in its Context: the ``Schedule`` (abstract state)
and, derived from it, the desired arm state (a cache entry).

Our planners (``ik``, ``kto``: ``WavePlanner``) are asked again whenever the picture changes: a fruit
appears, a prediction moves by more than ``planner.replan_threshold_m``, an object vanishes, the arm is
knocked off its reference, or the planner asked to be consulted at a time (the end of a swing with more
cuts to come; a pending swing to confirm; waiting for a surer prediction). Each plan starts from the arm's
state predicted at the moment it can take effect: the reference at that time plus the measured tracking
error carried forward by the controller's error dynamics, so after a knock it plans from where the arm
actually is. Fruit already cut (``cut_events``) are not planned for, nor are tracks that are their pieces.

The paper's planners (``paper-ik``, ``paper-kto``) plan one fruit at a time from rest, as they always did.

Planning takes simulated time too: a plan asked at sim time t cannot move the arm before t + latency (a
fixed budget from the scenario, or, opted in, its measured solve time).
"""

from __future__ import annotations

import dataclasses
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, State, ValueProducer

from fruitninja.planning.motion import ArmState, evaluate_swing
from fruitninja.planning.types import CutEvent, FruitPrediction, PlanRequest, SwingPlan
from fruitninja.planning.wave import WavePlanner
from fruitninja.resources import CollectableLeafSystem, held_weakly
from fruitninja.scenario import ControllerConfig, PlannerConfig
from fruitninja.world import held_state_time

MIN_LATENCY_GUESS_S = 0.03
"""Least time a plan is assumed to take when choosing the earliest start of its swing (s)."""

CUT_MATCH_MARGIN_M = 0.05
"""A prediction whose path passed within its radius plus this (m) of a slice's contact point, at the slice's
time, is that fruit (or a piece of it): it is not planned for."""

PREDICTION_HORIZON_S = 1.5
"""How far ahead (s) two predictions of one object are compared to decide whether it moved."""

UNCERTAINTY_CHANGE = 0.25
"""A prediction whose 2σ (at its planned cut, or now) changed by more than this fraction counts as moved."""

KNOCK_POSITION_RAD = 0.02
KNOCK_VELOCITY_RADPS = 0.3
"""A measured state this far (any joint) from the reference means the arm was knocked: plan again."""

KNOCK_REPLAN_INTERVAL_S = 0.1
"""After a knock the planner is asked again at most this often (s) while the arm recovers."""

PIECES_HORIZON_S = 2.0
"""The pieces of a sliced fruit are kept clear of by the resting blade for this long (s) after the slice."""

HANDOVER_PROBE_S = 1e-9
"""The swing in force just before another takes over is the one active this long (s) before its start."""

CARRY_ON_COMMITTED_S = 0.3
"""A re-plan that would cut other fruit instead replaces the swing in progress only while the swing's next
cut is more than this far ahead (s)."""


@dataclass(frozen=True)
class Schedule:
    """The planner's state: accepted swings in time order, every plan made, and what it planned from.

    ``snapshot`` maps each object in view to the prediction the last plan used (kept while newer ones stay
    within ``replan_threshold_m`` of it); ``replan_at_s`` is when the last plan asked to be consulted again
    (s, inf when not); ``last_attempt`` is the paper planners' per-fruit note of their last plan;
    ``fallen_pieces`` the paths of the pieces of fruit sliced within ``PIECES_HORIZON_S`` (see
    ``FruitPrediction.fallen_pieces``).
    """

    hold_q: np.ndarray
    swings: tuple[SwingPlan, ...] = ()
    history: tuple[SwingPlan, ...] = ()
    snapshot: dict = field(default_factory=dict)
    replan_at_s: float = float("inf")
    last_plan_s: float = -float("inf")
    next_swing_id: int = 0
    last_attempt: dict = field(default_factory=dict)
    fallen_pieces: tuple[FruitPrediction, ...] = ()

    def __deepcopy__(self, memo):
        # Immutable by convention: Drake copies abstract state on every update, and sharing is safe.
        return self

    def active_swing(self, t: float) -> SwingPlan | None:
        """The last accepted swing that has started by sim time ``t`` (s)."""
        for swing in reversed(self.swings):  # in time order
            if swing.start_time_s <= t:
                return swing
        return None

    def pending_swing(self, t: float) -> SwingPlan | None:
        """The accepted swing that has not started yet at sim time ``t`` (s), if any."""
        waiting = [s for s in self.swings if s.start_time_s > t]
        return waiting[0] if waiting else None

    def reference(self, t: float) -> ArmState:
        """The desired arm state at sim time ``t`` (s)."""
        return ArmState(*evaluate_swing(self.active_swing(t), self.hold_q, t))


@dataclass(frozen=True)
class MeasuredArmState:
    """The arm's joint positions (rad) and velocities (rad/s) as read from ``arm_state``, and the sim time
    (s) of the plant state they are (``held_state_time``: between steps, the next step's)."""

    q: np.ndarray
    v: np.ndarray
    time_s: float


class SwingPlannerSystem(CollectableLeafSystem):
    """Inputs ``predictions`` (list of FruitPrediction), ``arm_state`` (q, v; optional) and ``cut_events``
    (tuple of CutEvent; optional); outputs ``desired_state`` (q, v) and ``desired_acceleration`` for the
    arm; abstract state: the ``Schedule``."""

    def __init__(self, plan: Callable[[PlanRequest], SwingPlan], rest_q: np.ndarray, config: PlannerConfig,
                 latest_cut_s: float, paper_targets: dict[int, tuple[np.ndarray, float]] | None = None,
                 controller: ControllerConfig | None = None, plant_time_step_s: float = 0.0):
        super().__init__()
        self._plan = plan
        self._plant_time_step_s = float(plant_time_step_s)
        self._plans_waves = isinstance(plan, WavePlanner)
        self._config = config
        self._latest_cut_s = latest_cut_s
        self._paper_targets = paper_targets or {}
        self._nq = len(rest_q)
        self._held = None  # the last held reference: (swing, held pose, value), a pure function's
        controller = controller or ControllerConfig()
        self._kp = np.asarray(controller.kp, dtype=float)
        self._kd = np.asarray(controller.kd, dtype=float)
        self._predictions_port = self.DeclareAbstractInputPort("predictions", AbstractValue.Make([]))
        self._arm_state_port = self.DeclareVectorInputPort("arm_state", 2 * self._nq)
        self._cut_events_port = self.DeclareAbstractInputPort("cut_events", AbstractValue.Make(()))
        self._schedule_index = self.DeclareAbstractState(AbstractValue.Make(Schedule(hold_q=np.array(rest_q))))
        nq = self._nq
        self._desired_cache = self.DeclareCacheEntry(
            "desired arm state (q, v, a)",
            ValueProducer(allocate=lambda: AbstractValue.Make((np.zeros(nq),) * 3),
                          calc=held_weakly(self._calc_desired)),
            {self.time_ticket(), self.abstract_state_ticket(self._schedule_index)})
        self.DeclareVectorOutputPort("desired_state", BasicVector(2 * self._nq), self._calc_desired_state,
                                     {self._desired_cache.ticket()})
        self.DeclareVectorOutputPort("desired_acceleration", BasicVector(self._nq),
                                     self._calc_desired_acceleration, {self._desired_cache.ticket()})
        # The three in one vector, computed in one call: the episode's controller reads this port through a
        # C++ demultiplexer, once per simulator step, where each Python call costs.
        self.DeclareVectorOutputPort("desired_reference", BasicVector(3 * self._nq), self._calc_desired_reference,
                                     {self.time_ticket(), self.abstract_state_ticket(self._schedule_index)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period_s, 0.0, self._update)

    def schedule(self, context: Context) -> Schedule:
        """The schedule held in this system's state in ``context``."""
        return context.get_abstract_state(self._schedule_index).get_value()

    def _calc_desired(self, context: Context, value: AbstractValue) -> None:
        t = context.get_time()
        schedule = self.schedule(context)
        value.set_value(evaluate_swing(schedule.active_swing(t), schedule.hold_q, t))

    def _desired(self, context: Context) -> tuple[np.ndarray, ...]:
        return self._desired_cache.Eval(context)

    def _calc_desired_state(self, context: Context, output: BasicVector) -> None:
        q, v, _ = self._desired(context)
        output.SetFromVector(np.concatenate([q, v]))

    def _calc_desired_acceleration(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._desired(context)[2])

    def _calc_desired_reference(self, context: Context, output: BasicVector) -> None:
        t = context.get_time()
        schedule = self.schedule(context)
        swing = schedule.active_swing(t)
        if swing is None or swing.trajectory is None or not (
                swing.start_time_s <= t < swing.end_time_s):
            # Holding (after the last swing started, or with none): the value changes only with that swing
            # (kept referenced here, so it is compared by identity) and the held pose.
            hold = schedule.hold_q.tobytes()
            kept = self._held
            if kept is None or kept[0] is not swing or kept[1] != hold:
                q = evaluate_swing(swing, schedule.hold_q, t)[0]
                kept = self._held = (swing, hold, np.concatenate([q, np.zeros(2 * self._nq)]))
            output.SetFromVector(kept[2])
            return
        output.SetFromVector(np.concatenate(evaluate_swing(swing, schedule.hold_q, t)))

    # ----------------------------------------------------------------------------------------------
    def _latency_guess(self, schedule: Schedule) -> float:
        if not self._config.measured_latency:
            return self._config.latency_s
        recent = [p.solve_time_s for p in schedule.history[-5:]]
        return max(MIN_LATENCY_GUESS_S, 1.5 * statistics.median(recent)) if recent else 0.1

    def _charge_latency(self, plan: SwingPlan) -> float:
        """Flag ``plan`` late (fixed budget) and return the latency it is charged (s)."""
        latency = plan.solve_time_s if self._config.measured_latency else self._config.latency_s
        plan.late = not self._config.measured_latency and plan.solve_time_s > self._config.latency_s
        return latency

    def _update(self, context: Context, state: State) -> None:
        if self._plans_waves:
            self._update_waves(context, state)
        else:
            self._update_single(context, state)

    # --- our planners: everything in view ---------------------------------------------------------
    def _update_waves(self, context: Context, state: State) -> None:
        t = context.get_time()
        schedule = self.schedule(context)
        objects, cut = self._objects_in_view(context)
        snapshot, changed = self._refresh(schedule, objects, cut, t)
        fallen, fell = self._fallen_pieces(context, schedule, t)
        changed = changed or fell
        measured = self._measured_state(context)
        knocked = False
        if measured is not None and t - schedule.last_plan_s >= KNOCK_REPLAN_INTERVAL_S:
            reference = schedule.reference(measured.time_s)
            knocked = bool(np.any(np.abs(measured.q - reference.q) > KNOCK_POSITION_RAD)
                           or np.any(np.abs(measured.v - reference.v) > KNOCK_VELOCITY_RADPS))
        due = t >= schedule.replan_at_s
        if not (snapshot or fallen) or not (changed or knocked or due):
            if (snapshot.keys() != schedule.snapshot.keys() or not snapshot
                    or len(fallen) != len(schedule.fallen_pieces)):
                self._store(state, dataclasses.replace(
                    schedule, snapshot=snapshot, fallen_pieces=fallen,
                    replan_at_s=schedule.replan_at_s if snapshot or fallen else np.inf))
            return
        latency_guess = self._latency_guess(schedule)
        start_s = t + latency_guess
        start = self._predicted_state(schedule, measured, start_s)
        moving = schedule.active_swing(start_s)
        # The swing the arm last started, moving or come to rest: where it rests may be a ready pose.
        latest = moving if moving is not None and moving.trajectory is not None else None
        previous = schedule.pending_swing(t) or (moving if moving is not None and moving.end_time_s > start_s
                                                 else None)
        in_view = (*snapshot.values(), *fallen)
        fruit = [o for o in in_view if not o.is_bomb and not o.fallen_pieces]
        request = PlanRequest(
            prediction=(fruit or list(in_view))[0], start_q=start.q, start_v=start.v, start_a=start.a,
            earliest_start_s=start_s, plan_time_s=t, latest_cut_s=self._latest_cut_s, predictions=in_view,
            decide_again_s=t + self._config.period_s + latency_guess,
            swing_id=moving.swing_id if moving is not None and not start.resting else -1,
            rest_q=None if start.resting or moving is None else evaluate_swing(moving, schedule.hold_q,
                                                                                moving.end_time_s)[0],
            previous=previous, ready_cut=None if latest is None else latest.ready_cut)
        plan = self._plan(request)
        if not fruit and not any(o.is_bomb for o in in_view) and plan.trajectory is None:
            # Only falling pieces in view, and nothing to do about them: the motion under way carries on, and
            # the consultation leaves no plan behind.
            self._store(state, dataclasses.replace(schedule, snapshot=snapshot, fallen_pieces=fallen,
                                                   replan_at_s=np.inf, last_plan_s=t))
            return
        carried_on = self._carried_on_cut(plan, previous, snapshot, cut, start_s)
        if carried_on is not None:
            # A re-plan that gives up the swing's next cut would stop (or turn) a swing that most likely
            # still cuts: the swing carries on while the fruit stays near where it aims (a dodge always runs).
            found = "found none" if not plan.success else f"would cut fruit {plan.fruit_id} instead"
            plan.trajectory, plan.purpose, plan.success, plan.cuts = None, "", False, ()
            plan.message = (f"the swing in progress carries on to cut fruit {carried_on.fruit_id} at "
                            f"{carried_on.time_s:.3f} s (the re-plan {found}: {plan.message})")
        latency = self._charge_latency(plan)
        # A new plan replaces any swing that has not started by the time it may take over (``start_s``); a swing
        # due to start before then runs until the new plan takes over, as the state it was planned from has it
        # (``_predicted_state``). A swing carrying on keeps its place.
        swings = schedule.swings if carried_on is not None else tuple(
            s for s in schedule.swings if s.start_time_s < start_s - 1e-9)
        next_id = schedule.next_swing_id
        if plan.trajectory is not None and plan.start_time_s < t + latency - 1e-9:
            plan.success = False
            plan.trajectory = None
            plan.message = f"plan ready at {t + latency:.3f} s, after its swing had to start"
            replan_at = t
        else:
            replan_at = plan.replan_at_s if np.isfinite(plan.replan_at_s) else np.inf
            if plan.trajectory is not None:
                if plan.swing_id < 0:
                    plan.swing_id, next_id = next_id, next_id + 1
                swings = (*swings, plan)
        self._store(state, dataclasses.replace(
            schedule, swings=swings, history=(*schedule.history, plan), snapshot=snapshot, replan_at_s=replan_at,
            last_plan_s=t, next_swing_id=next_id, fallen_pieces=fallen))

    @staticmethod
    def _carried_on_cut(plan: SwingPlan, moving: SwingPlan | None, snapshot: dict[int, FruitPrediction],
                        cut_ids: set[int], start_s: float):
        """The next cut of the swing ``moving`` (in progress or about to start), when the re-plan ``plan``
        should let that swing carry on: the re-plan does not cut that fruit (it found no way to, or
        preferred others) and neither dodges, nor waits for a surer prediction, nor readies for that fruit
        (moves to the ready pose of a cut of it, to commit later), nor keeps off an object the swing
        is predicted to strike (``SwingPlan.under_way_strikes``), and the fruit is still predicted where
        that cut aims, by ``PlannedCut.aims_at`` (None otherwise). A
        swing about to cut (within ``CARRY_ON_COMMITTED_S``) is worth more than a new plan that gives the
        cut up for others; the fruit after it are planned for once it is done.

        Perception may lose a fruit's track (the arm hides it from the camera) and track it again under a
        new id: the fruit is then whichever prediction in view passes nearest that cut, and when none is in
        view and the fruit was not cut (``cut_ids``), its flight is still the one the swing was planned for.
        """
        if plan.purpose in ("dodge", "wait") or plan.under_way_strikes or moving is None or not moving.success:
            return None
        upcoming = [c for c in moving.cuts if c.time_s > start_s]
        if not upcoming:
            return None
        cut = upcoming[0]
        if plan.success and (any(c.fruit_id == cut.fruit_id for c in plan.cuts)
                             or cut.time_s - start_s > CARRY_ON_COMMITTED_S):
            return None
        if cut.fruit_id in cut_ids:
            return None
        if plan.purpose == "ready" and plan.ready_cut is not None and plan.ready_cut.fruit_id == cut.fruit_id:
            return None  # the re-plan readies for that very fruit, to commit to its cut surer
        prediction = snapshot.get(cut.fruit_id)
        if prediction is None:
            fruit = [p for p in snapshot.values() if not p.is_bomb]
            if not fruit:
                return cut
            prediction = min(fruit, key=cut.aim_offset_m)
        return cut if cut.aims_at(prediction) else None

    def _fallen_pieces(self, context: Context, schedule: Schedule,
                       t: float) -> tuple[tuple[FruitPrediction, ...], bool]:
        """The paths of the pieces of every fruit sliced within ``PIECES_HORIZON_S``, and whether one was added
        now: for each slice, the fruit's path as the last plan predicted it (``schedule.snapshot``),
        re-referenced at the slice."""
        kept = [p for p in schedule.fallen_pieces if t - p.reference_time_s <= PIECES_HORIZON_S]
        known = {p.fruit_id for p in kept}
        events: tuple[CutEvent, ...] = (self._cut_events_port.Eval(context)
                                         if self._cut_events_port.HasValue(context) else ())
        added = False
        for event in events:
            if event.outcome != "sliced" or t - event.time_s > PIECES_HORIZON_S:
                continue
            fruit = next((p for p in schedule.snapshot.values()
                          if not p.is_bomb and not p.fallen_pieces and p.fruit_id not in known
                          and _is_sliced(p, event)), None)
            if fruit is None:
                continue
            kept.append(FruitPrediction(
                fruit_id=fruit.fruit_id, reference_time_s=event.time_s, position_W=fruit.position_at(event.time_s),
                velocity_W=fruit.velocity_at(event.time_s), radius_m=fruit.radius_m, kind=fruit.kind,
                fallen_pieces=True))
            known.add(fruit.fruit_id)
            added = True
        return tuple(kept), added

    def _store(self, state: State, schedule: Schedule) -> None:
        state.get_mutable_abstract_state(self._schedule_index).set_value(schedule)

    def _objects_in_view(self, context: Context) -> tuple[list[FruitPrediction], set[int]]:
        """Every prediction but those of fruit already sliced (or their pieces), and the ids left out."""
        predictions: list[FruitPrediction] = self._predictions_port.Eval(context)
        events: tuple[CutEvent, ...] = (self._cut_events_port.Eval(context)
                                         if self._cut_events_port.HasValue(context) else ())
        slices = [e for e in events if e.outcome == "sliced"]
        if not slices:
            return list(predictions), set()
        cut = {p.fruit_id for p in predictions if not p.is_bomb and any(_is_sliced(p, e) for e in slices)}
        return [p for p in predictions if p.fruit_id not in cut], cut

    def _refresh(self, schedule: Schedule, objects: list[FruitPrediction], cut: set[int],
                 t: float) -> tuple[dict, bool]:
        """The snapshot for this update and whether it differs from the last plan's in a way that matters:
        an object appeared, vanished (other than by being cut), or its prediction moved (or its uncertainty
        changed) noticeably."""
        old = schedule.snapshot
        snapshot, changed = {}, False
        times = np.arange(t, t + PREDICTION_HORIZON_S, 0.1)
        for prediction in objects:
            previous = old.get(prediction.fruit_id)
            if previous is not None and previous.is_bomb == prediction.is_bomb and previous.kind == prediction.kind:
                moved = float(np.max(np.linalg.norm(prediction.position_at(times) - previous.position_at(times),
                                                    axis=1)))
                was, now = previous.position_std_at(t + 0.5), prediction.position_std_at(t + 0.5)
                sharper = abs(now - was) > UNCERTAINTY_CHANGE * max(was, 1e-6) and max(was, now) > 1e-4
                if moved <= self._config.replan_threshold_m and not sharper:
                    snapshot[prediction.fruit_id] = previous
                    continue
            snapshot[prediction.fruit_id] = prediction
            changed = True
        if set(old) - set(snapshot) - cut:
            changed = True
        return snapshot, changed

    def _measured_state(self, context: Context) -> MeasuredArmState | None:
        if not self._arm_state_port.HasValue(context):
            return None
        x = self._arm_state_port.Eval(context)
        return MeasuredArmState(x[:self._nq], x[self._nq:],
                                held_state_time(context.get_time(), self._plant_time_step_s))

    def _predicted_state(self, schedule: Schedule, measured: MeasuredArmState | None, start_s: float) -> ArmState:
        """The arm's state at ``start_s`` (s): the reference then, plus the tracking error ``measured`` shows
        (against the reference at the time of its state) carried forward by the controller's error dynamics
        (ë = −kp·e − kd·ė, per joint).

        A swing that starts between now and ``start_s`` was planned from the arm's state at its start, so it
        takes the error up there: the error carried to that moment is measured against the new swing instead.
        """
        if measured is None:
            return schedule.reference(start_s)
        now = read_s = measured.time_s
        reference_now = schedule.reference(now)
        error, rate = measured.q - reference_now.q, measured.v - reference_now.v
        for takes_over in sorted({s.start_time_s for s in schedule.swings if read_s < s.start_time_s <= start_s}):
            error, rate = propagate_tracking_error(error, rate, self._kp, self._kd, takes_over - now)
            handing_over = evaluate_swing(schedule.active_swing(takes_over - HANDOVER_PROBE_S), schedule.hold_q,
                                          takes_over)
            taking_over = schedule.reference(takes_over)
            error = handing_over[0] + error - taking_over.q
            rate = handing_over[1] + rate - taking_over.v
            now = takes_over
        reference = schedule.reference(start_s)
        if np.all(np.abs(error) < 1e-3) and np.all(np.abs(rate) < 1e-2):
            return reference
        error, rate = propagate_tracking_error(error, rate, self._kp, self._kd, start_s - now)
        return ArmState(reference.q + error, reference.v + rate, reference.a - self._kp * error - self._kd * rate)

    # --- the paper's planners: one fruit at a time, from rest ---------------------------------------
    def _update_single(self, context: Context, state: State) -> None:
        t = context.get_time()
        schedule = self.schedule(context)
        predictions = [p for p in self._objects_in_view(context)[0] if not p.is_bomb]
        if not predictions:
            return
        latency_guess = self._latency_guess(schedule)
        active = schedule.active_swing(t)
        pending = schedule.pending_swing(t)
        started_fruit = {s.fruit_id for s in schedule.swings if s.start_time_s <= t}
        request = None
        for prediction in sorted(predictions, key=lambda p: _arrival_order(p, t)):
            fruit = prediction.fruit_id
            if fruit in started_fruit:
                continue
            if pending is not None and pending.fruit_id != fruit:
                break
            if pending is not None:
                moved = np.linalg.norm(prediction.position_at(pending.predicted_cut_time_s)
                                       - pending.predicted_cut_point_W)
                if moved <= self._config.replan_threshold_m or pending.start_time_s <= t + latency_guess:
                    break
            elif fruit in schedule.last_attempt:
                last_time, last_point = schedule.last_attempt[fruit]
                moved = np.linalg.norm(prediction.position_at(last_time) - last_point)
                if moved <= self._config.replan_threshold_m:
                    continue
            start_q, busy_until = self._start_of_next_swing(schedule, active)
            target = self._paper_targets.get(fruit)
            request = PlanRequest(prediction=prediction, start_q=start_q,
                                  earliest_start_s=max(t + latency_guess, busy_until), plan_time_s=t,
                                  latest_cut_s=self._latest_cut_s,
                                  paper_target_W=None if target is None else target[0],
                                  paper_target_time_s=None if target is None else target[1])
            break
        if request is None:
            return
        plan = self._plan(request)
        plan.observed_point_W = request.prediction.position_at(t)
        latency = self._charge_latency(plan)
        ready_too_late = plan.success and plan.start_time_s < t + latency
        if ready_too_late:
            plan.success = False
            plan.message = f"plan ready at {t + latency:.3f} s, after its swing had to start"
        reference_time = plan.predicted_cut_time_s if plan.success else t
        last_attempt = dict(schedule.last_attempt)
        if not ready_too_late:
            # A plan that came too late is tried again at the next update, with a larger latency guess
            # (its own solve time is now in the history); any other failure waits for new information.
            last_attempt[request.prediction.fruit_id] = (reference_time,
                                                         request.prediction.position_at(reference_time))
        swings = tuple(s for s in schedule.swings if s.start_time_s <= t)
        next_id = schedule.next_swing_id
        if not plan.success and pending is not None:
            swings = (*swings, pending)
        elif plan.success:
            plan.swing_id, next_id = next_id, next_id + 1
            swings = (*swings, plan)
        self._store(state, dataclasses.replace(schedule, swings=swings, history=(*schedule.history, plan),
                                               last_attempt=last_attempt, next_swing_id=next_id))

    @staticmethod
    def _start_of_next_swing(schedule: Schedule, active: SwingPlan | None) -> tuple[np.ndarray, float]:
        if active is None:
            return schedule.hold_q, -np.inf
        q_end = evaluate_swing(active, schedule.hold_q, active.end_time_s)[0]
        return q_end, active.end_time_s


def propagate_tracking_error(error: np.ndarray, rate: np.ndarray, kp: np.ndarray, kd: np.ndarray,
                             duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Tracking error (rad) and its rate (rad/s) after ``duration_s`` under ë = −kp·e − kd·ė, per joint.

    The inverse-dynamics controller cancels the arm's dynamics, so each joint's error obeys this linear
    equation (while its torques stay within their limits); the solution is exp(A·t) applied to (e, ė).
    """
    from scipy.linalg import expm

    e_out, r_out = np.empty_like(error), np.empty_like(rate)
    for j in range(len(error)):
        flow = expm(np.array([[0.0, 1.0], [-kp[j], -kd[j]]]) * duration_s)
        e_out[j], r_out[j] = flow @ np.array([error[j], rate[j]])
    return e_out, r_out


def _is_sliced(prediction: FruitPrediction, event: CutEvent) -> bool:
    """Whether ``prediction`` is the fruit of the slice ``event`` (or a piece of it): its path passed the
    contact point at the slice's time, within its radius plus ``CUT_MATCH_MARGIN_M``."""
    if event.time_s < prediction.reference_time_s - PREDICTION_HORIZON_S:
        return False
    gap = np.linalg.norm(prediction.position_at(event.time_s) - event.point_W)
    return bool(gap <= prediction.radius_m + CUT_MATCH_MARGIN_M)


def _arrival_order(prediction: FruitPrediction, t: float) -> tuple[float, int]:
    """Sort key: fruit that come down soonest first (time to its apex as a proxy), then by id."""
    time_to_apex = prediction.velocity_at(t)[2] / 9.81
    return (time_to_apex, prediction.fruit_id)
