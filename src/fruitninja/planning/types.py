"""The small typed values that flow between perception, planning and the simulation.

World frame W: z up, the arm's base at the origin. Metres, seconds, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

GRAVITY_W = np.array([0.0, 0.0, -9.81])
"""Gravitational acceleration in W (m/s²); the dojo plant uses the same value."""

SAME_FRUIT_TOLERANCE = 2.0
"""A prediction whose centre passes within this many of its radii of where a planned cut aims, at the cut's
time, is taken for the fruit of that cut: perception may track one fruit twice or again under a new id."""


@dataclass(frozen=True)
class FruitPrediction:
    """A ballistic prediction of one fruit's centre.

    The fruit is at ``position_W`` with velocity ``velocity_W`` at sim time ``reference_time_s`` and
    falls freely under ``GRAVITY_W`` afterwards. ``covariance`` is the 6×6 covariance of
    (position, velocity) at the reference time (m², m²/s); the oracle gives zeros.
    """

    fruit_id: int
    reference_time_s: float
    position_W: np.ndarray
    velocity_W: np.ndarray
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    radius_m: float = 0.075
    observations: int = 0
    # What it is: a catalogue kind name ("" when unknown) and whether it is a bomb (never to be touched).
    kind: str = ""
    is_bomb: bool = False
    # A piece of a fruit already cut (published only when perception is asked to track pieces as fruit).
    piece: bool = False
    # The pieces of a fruit just sliced, as one path (the fruit's as last predicted, which their centre of mass
    # roughly keeps): never cut, only kept clear of by a resting blade (the planner system adds these).
    fallen_pieces: bool = False

    def position_at(self, t: float | np.ndarray) -> np.ndarray:
        """Centre position in W (m) at sim time(s) ``t`` (s); shape (3,) or (len(t), 3)."""
        dt = np.asarray(t, dtype=float) - self.reference_time_s
        dt = dt[..., None]
        return self.position_W + self.velocity_W * dt + 0.5 * GRAVITY_W * dt**2

    def velocity_at(self, t: float | np.ndarray) -> np.ndarray:
        """Centre velocity in W (m/s) at sim time(s) ``t`` (s)."""
        dt = np.asarray(t, dtype=float) - self.reference_time_s
        return self.velocity_W + GRAVITY_W * dt[..., None]

    def position_covariance_at(self, t: float) -> np.ndarray:
        """3×3 covariance (m²) of the predicted centre at sim time ``t`` (s): the flight's covariance
        carried along p(t) = p + v·(t − t_ref) (gravity is known, so it adds none)."""
        dt = float(t) - self.reference_time_s
        transfer = np.hstack([np.eye(3), dt * np.eye(3)])
        return transfer @ self.covariance @ transfer.T

    def position_std_at(self, t: float) -> float:
        """Root of the trace of the position covariance propagated to time ``t`` (m)."""
        return float(np.sqrt(max(np.trace(self.position_covariance_at(t)), 0.0)))


@dataclass
class PlannedCut:
    """One cut a swing is planned to make: which fruit, when and where, and how fast the blade meets it.

    ``point_W`` is the fruit's predicted centre at ``time_s`` (sim time, s). Speeds in m/s along the edge
    normal x_K at the cut: ``normal_speed_mps`` of the blade relative to the fruit (what the cutting rule
    judges), ``blade_normal_speed_mps`` of the blade alone; ``required_normal_speed_mps`` is the least
    relative normal speed that cuts. ``blade_alone_ratio`` = ½·μ·v_blade,n² / E_cut (≥ 1: the swing alone
    would cut the fruit at rest). ``cut_point_uncertainty_m`` is the 2σ radius of the predicted cut point
    (twice the root of the trace of its 3×3 covariance, m); ``fits_tolerance`` says whether that uncertainty
    fits the blade's tolerance at this cut (see ``fruitninja.planning.commit``).
    """

    fruit_id: int
    time_s: float
    point_W: np.ndarray
    blade_speed_mps: float
    blade_normal_speed_mps: float
    normal_speed_mps: float
    required_normal_speed_mps: float
    blade_alone_ratio: float
    edge_angle_deg: float
    cut_point_uncertainty_m: float
    fits_tolerance: bool
    # Where the planner saw the fruit when it planned (m, W), and which launched fruit that was (filled in
    # after the episode; None for a phantom track).
    observed_point_W: np.ndarray | None = None
    target_fruit_id: int | None = None
    # The arm's configuration (rad) and joint velocity (rad/s) at the cut: a re-plan starts from them.
    q: np.ndarray | None = None
    qdot: np.ndarray | None = None

    def aim_offset_m(self, prediction: FruitPrediction) -> float:
        """How far (m) ``prediction``'s centre is predicted from where this cut aims, at the cut's time."""
        return float(np.linalg.norm(prediction.position_at(self.time_s) - self.point_W))

    def aims_at(self, prediction: FruitPrediction) -> bool:
        """Whether ``prediction`` is taken for this cut's fruit (within ``SAME_FRUIT_TOLERANCE`` of its radius
        of where the cut aims, at the cut's time), whatever its id."""
        return self.aim_offset_m(prediction) <= SAME_FRUIT_TOLERANCE * prediction.radius_m

    def summary(self) -> dict:
        """The cut as plain JSON-ready values."""
        return {
            "fruit_id": self.target_fruit_id,
            "track_id": self.fruit_id,
            "time_s": float(self.time_s),
            "point": [float(x) for x in self.point_W],
            "blade_speed_mps": float(self.blade_speed_mps),
            "blade_normal_speed_mps": float(self.blade_normal_speed_mps),
            "normal_speed_mps": float(self.normal_speed_mps),
            "required_normal_speed_mps": float(self.required_normal_speed_mps),
            "blade_alone_ratio": float(self.blade_alone_ratio),
            "edge_angle_deg": float(self.edge_angle_deg),
            "cut_point_uncertainty_m": float(self.cut_point_uncertainty_m),
            "fits_tolerance": bool(self.fits_tolerance),
        }


OUT_OF_REACH = "no cut time along its predicted path is within reach"
"""A plan's reason for a fruit no cut of which is within the arm's reach from where it is: the whole story
only when the fruit never was (``episode`` then looks back for the plan that tells why)."""


@dataclass
class SkippedFruit:
    """A fruit in view that a plan does not cut, and why (``reason``, words a newcomer can read)."""

    fruit_id: int
    reason: str
    observed_point_W: np.ndarray | None = None
    target_fruit_id: int | None = None

    def summary(self) -> dict:
        """JSON-ready values."""
        return {"fruit_id": self.target_fruit_id, "track_id": self.fruit_id, "reason": self.reason}


@dataclass(frozen=True)
class ReadyCut:
    """The cut a ready pose was chosen for: the planner's fruit id, the cut time (sim time, s), the
    configuration (rad) its cut state was chosen near, and, for a cut that also meets a partner fruit just
    before (a paired cut), that fruit's id. From these a plan made at the pose solves the same cut state."""

    fruit_id: int
    time_s: float
    reference_q: np.ndarray
    partner_id: int | None = None


@dataclass
class SwingPlan:
    """A planned swing: a joint trajectory for the arm, with when and where it should cut.

    ``trajectory`` is a Drake ``Trajectory`` in joint space (rad) whose local time 0 is the sim time
    ``start_time_s`` (s); it lasts ``end_time_s - start_time_s``. Before the start the arm holds the
    trajectory's first value, after the end its last. It is ``None`` when the solver failed (or chose to
    wait), and then the arm stays where it is.

    A swing is one continuous motion: it may pass through several fruit (``cuts``, in time order; a combo)
    and ends at rest. ``fruit_id``, ``predicted_cut_time_s``, ``predicted_cut_point_W``,
    ``predicted_blade_speed_mps``, ``cut_point_uncertainty_m`` and ``blade_alone_ratio`` describe its first
    cut. ``success`` is True when the swing cuts at least one fruit; a plan without cuts can still carry a
    trajectory (``purpose`` ``stop``: bringing a moving arm to rest; ``dodge``: moving the resting blade
    out of the predicted path of a fruit or bomb; ``ready``: moving it to a ready pose for a fruit still to
    come).
    """

    solver: str
    fruit_id: int
    success: bool
    solve_time_s: float
    plan_time_s: float
    trajectory: object | None = None
    start_time_s: float = float("nan")
    end_time_s: float = float("nan")
    predicted_cut_time_s: float = float("nan")
    predicted_cut_point_W: np.ndarray | None = None
    predicted_blade_speed_mps: float = float("nan")
    message: str = ""
    late: bool = False
    attempts: int = 0
    # Where the planner believed the fruit was when it asked for this plan (m, W), and which launched fruit
    # that was (filled in after the episode; None for a phantom track). ``fruit_id`` is the planner's own
    # key: the perception track id, or the launch index under the oracle.
    observed_point_W: np.ndarray | None = None
    target_fruit_id: int | None = None
    # Identifies one continuous swing across its re-plans (for counting combos); -1: this plan alone.
    swing_id: int = -1
    # Every cut of this swing, and the fruit in view it lets go (each with the reason).
    cuts: tuple[PlannedCut, ...] = ()
    skipped: tuple[SkippedFruit, ...] = ()
    # 2σ radius of the first cut point's prediction when the swing was planned (m), and the first cut's
    # predicted ½·μ·v_blade,n² / E_cut.
    cut_point_uncertainty_m: float = float("nan")
    blade_alone_ratio: float = float("nan")
    # "swing" (cuts fruit), "stop" (brings the moving arm to rest), "dodge" (moves the blade out of the way),
    # "ready" (moves the arm to a ready pose for a fruit still to come, ``ready_cut``), "wait" (no motion
    # yet: waiting for a surer prediction), "" (nothing planned).
    purpose: str = "swing"
    # True when the plan takes over a swing already under way (re-targeting mid-swing).
    retarget: bool = False
    # Why the swing was committed to: its cut point is known well enough, or waiting longer would leave the
    # cut out of reach; "" when it was not judged (a re-target of a swing under way, no uncertainty, or a
    # swing starting after the next consultation whose cut point is not yet known well enough).
    commit: str = ""
    # Sim time (s) at which the planner asks to be consulted again even if no prediction changes: the end
    # of this swing when more cuts are intended after it, or when a pending swing must be confirmed.
    replan_at_s: float = float("nan")
    # The cut the pose this swing comes to rest at was chosen for (a ready pose), None when it rests anywhere
    # else; the plan made there tries that cut first.
    ready_cut: ReadyCut | None = None
    # The objects in view (the planner's ids) the rest of the swing under way was predicted to strike, which
    # this plan's motion (a new swing, a stop or a dodge) cuts or keeps off: the swing under way is not
    # carried on in its place. Empty when the swing under way strikes nothing (or there is none).
    under_way_strikes: tuple[int, ...] = ()

    @property
    def fruit_ids(self) -> tuple[int, ...]:
        """The planner's ids of the fruit this swing cuts, in time order."""
        return tuple(cut.fruit_id for cut in self.cuts) if self.cuts else (
            (self.fruit_id,) if self.success else ())

    def summary(self) -> dict:
        """The plan as plain JSON-ready values (no trajectory)."""
        point = None if self.predicted_cut_point_W is None else [float(x) for x in self.predicted_cut_point_W]
        return {
            "solver": self.solver,
            "fruit_id": self.target_fruit_id,
            "track_id": self.fruit_id,
            "success": bool(self.success),
            "solve_time_s": float(self.solve_time_s),
            "plan_time_s": float(self.plan_time_s),
            "start_time_s": _finite_or_none(self.start_time_s),
            "end_time_s": _finite_or_none(self.end_time_s),
            "predicted_cut_time_s": _finite_or_none(self.predicted_cut_time_s),
            "predicted_cut_point": point,
            "predicted_blade_speed_mps": _finite_or_none(self.predicted_blade_speed_mps),
            "cut_point_uncertainty_m": _finite_or_none(self.cut_point_uncertainty_m),
            "blade_alone_ratio": _finite_or_none(self.blade_alone_ratio),
            "late": bool(self.late),
            "attempts": int(self.attempts),
            "message": self.message,
            "purpose": self.purpose,
            "swing_id": int(self.swing_id),
            "retarget": bool(self.retarget),
            "commit": self.commit,
            "ready_for": None if self.ready_cut is None else {"track_id": int(self.ready_cut.fruit_id),
                                                              "cut_time_s": float(self.ready_cut.time_s)},
            "cuts": [cut.summary() for cut in self.cuts],
            "skipped": [item.summary() for item in self.skipped],
        }


@dataclass
class CutEvent:
    """One blade–fruit contact, judged by the cutting rule.

    ``outcome`` is ``"sliced"``, ``"bumped"`` or ``"bomb"`` (the blade touched a bomb); ``reason`` says why
    a contact was not a slice. ``fruit_id`` is the launched object's id, ``piece_id`` which part of it was
    touched (0: the whole fruit; the pieces of piece k are 2k + 1 and 2k + 2) and ``generation`` how often
    that part had been cut before. ``time_s`` is the instant the blade meets the surface (within the
    simulation step that brings them together). Point in W (m), speeds in m/s, angle in degrees, energies
    in J, masses in kg, areas in m².

    The energy model: ``normal_speed_mps`` is the blade's speed relative to the fruit along the edge normal,
    ``blade_normal_speed_mps`` the blade's own; ``cut_energy_j`` what splitting this section takes
    (``cut_area_m2`` of it, ``rind_area_m2`` in the rind); ``energy_margin_j`` = ½·μ·v_n² − E_cut, with μ the
    reduced mass of the fruit (``fruit_mass_kg``) and the arm's reflected mass at the contact point
    (``blade_mass_kg``). ``blade_alone_ratio`` = ½·μ·v_blade,n² / E_cut: ≥ 1 when the swing alone would have
    cut the fruit at rest (None when nothing is needed). For a slice, ``kinetic_energy_before_j`` and
    ``kinetic_energy_after_j`` are of the arm and the fruit (its pieces after), ``work_j`` what the blade's
    motion relative to the fruit lost (the cut and the pieces' separation), ``impulse_n_s`` the impulse the
    fruit gained along the edge normal and the arm lost at the contact point, ``plane_offset_m`` the cut
    plane's distance from the fruit's sphere centre and ``piece_masses_kg`` the two pieces' masses.
    """

    fruit_id: int
    time_s: float
    point_W: np.ndarray
    blade_speed_mps: float
    relative_speed_mps: float
    edge_angle_deg: float
    energy_margin_j: float
    outcome: str
    piece_id: int = 0
    generation: int = 0
    reason: str = ""
    normal_speed_mps: float = float("nan")
    blade_normal_speed_mps: float = float("nan")
    blade_mass_kg: float = float("nan")
    fruit_mass_kg: float = float("nan")
    cut_energy_j: float = float("nan")
    cut_area_m2: float = float("nan")
    rind_area_m2: float = float("nan")
    blade_alone_ratio: float | None = None
    kinetic_energy_before_j: float | None = None
    work_j: float | None = None
    kinetic_energy_after_j: float | None = None
    impulse_n_s: float | None = None
    plane_offset_m: float | None = None
    piece_masses_kg: tuple[float, ...] = ()

    def summary(self) -> dict:
        """The event as plain JSON-ready values."""
        return {
            "fruit_id": self.fruit_id,
            "piece_id": self.piece_id,
            "generation": self.generation,
            "time_s": float(self.time_s),
            "point": [float(x) for x in self.point_W],
            "blade_speed_mps": float(self.blade_speed_mps),
            "relative_speed_mps": float(self.relative_speed_mps),
            "normal_speed_mps": _finite_or_none(self.normal_speed_mps),
            "blade_normal_speed_mps": _finite_or_none(self.blade_normal_speed_mps),
            "edge_angle_deg": float(self.edge_angle_deg),
            "blade_mass_kg": _finite_or_none(self.blade_mass_kg),
            "fruit_mass_kg": _finite_or_none(self.fruit_mass_kg),
            "cut_area_m2": _finite_or_none(self.cut_area_m2),
            "rind_area_m2": _finite_or_none(self.rind_area_m2),
            "cut_energy_j": _finite_or_none(self.cut_energy_j),
            "energy_margin_j": float(self.energy_margin_j),
            "blade_alone_ratio": _finite_or_none(self.blade_alone_ratio),
            "kinetic_energy_before_j": _finite_or_none(self.kinetic_energy_before_j),
            "work_j": _finite_or_none(self.work_j),
            "kinetic_energy_after_j": _finite_or_none(self.kinetic_energy_after_j),
            "impulse_n_s": _finite_or_none(self.impulse_n_s),
            "plane_offset_m": _finite_or_none(self.plane_offset_m),
            "piece_masses_kg": [float(m) for m in self.piece_masses_kg],
            "outcome": self.outcome,
            "reason": self.reason,
        }


def _finite_or_none(x: float | None) -> float | None:
    return float(x) if x is not None and np.isfinite(x) else None


@dataclass(frozen=True)
class PlanRequest:
    """What a planner is asked: swing at the fruit in view, from this arm state, not before this time.

    ``start_q`` (rad) is where the arm will be at ``earliest_start_s`` (sim time, s), moving at ``start_v``
    (rad/s) with acceleration ``start_a`` (rad/s²); both None (or zero) mean at rest. Cuts later than
    ``latest_cut_s`` are of no use. ``paper_target_W``/``paper_target_time_s``, when given, are the launch
    target the paper's planners were handed (the solver study); other planners ignore them.

    The paper's planners swing at ``prediction`` alone. Our planners (``ik``, ``kto``) consider every
    object in ``predictions`` (fruit and bombs, ``prediction`` among them; empty means ``prediction``
    alone): they choose which fruit to cut and in which order, and keep the blade clear of the rest.
    ``decide_again_s`` is the earliest a swing planned at the planner's next consultation could start
    (s): a swing that must start before it is committed to now. ``swing_id`` names the swing the arm is in
    at ``earliest_start_s`` (continued by a re-target), -1 at rest; ``rest_q`` (rad) is where that swing
    comes to rest (None: at ``start_q``), near which our planners choose their cut configurations.
    ``previous`` is the swing in progress or pending: its cuts still to come are tried first (re-solved near
    their cut states where a prediction moved), so a re-plan keeps, or re-targets, what is under way.
    ``ready_cut`` is the cut the arm's resting pose (``rest_q``, else ``start_q``) was readied for
    (``SwingPlan.ready_cut``): our planners try it first.
    """

    prediction: FruitPrediction
    start_q: np.ndarray
    earliest_start_s: float
    plan_time_s: float
    latest_cut_s: float
    paper_target_W: np.ndarray | None = None
    paper_target_time_s: float | None = None
    predictions: tuple[FruitPrediction, ...] = ()
    start_v: np.ndarray | None = None
    start_a: np.ndarray | None = None
    decide_again_s: float = float("inf")
    swing_id: int = -1
    rest_q: np.ndarray | None = None
    previous: SwingPlan | None = None
    ready_cut: ReadyCut | None = None

    @property
    def objects(self) -> tuple[FruitPrediction, ...]:
        """Every object in view (``predictions``, or ``prediction`` alone)."""
        return self.predictions if self.predictions else (self.prediction,)


@dataclass(frozen=True)
class CutRequirement:
    """What a clean cut needs: the first-order energy model of ``fruitninja.cutting``.

    Splitting the fruit through its middle takes ``cut_energy_j`` (J; an off-centre cut, with its smaller
    section, takes less: the cutting model judges each contact with its own section). An unsupported fruit
    resists only by its inertia, so the energy available is the kinetic energy of the blade–fruit encounter
    in their centre-of-mass frame, ½·μ·v_n², with μ the reduced mass of the fruit and the blade's effective
    mass at the contact point and v_n the relative speed along the edge normal. The relative velocity must
    also lie within ``max_edge_angle_deg`` of the edge normal (edge first).
    """

    cut_energy_j: float
    fruit_mass_kg: float
    max_edge_angle_deg: float

    def reduced_mass_kg(self, blade_mass_kg: float) -> float:
        """Reduced mass (kg) of the fruit and a blade of effective mass ``blade_mass_kg``."""
        return self.fruit_mass_kg * blade_mass_kg / (self.fruit_mass_kg + blade_mass_kg)

    def energy_margin_j(self, normal_speed_mps: float, blade_mass_kg: float) -> float:
        """Available minus needed cutting energy (J) at relative normal speed ``normal_speed_mps``."""
        available = 0.5 * self.reduced_mass_kg(blade_mass_kg) * max(normal_speed_mps, 0.0) ** 2
        return available - self.cut_energy_j

    def min_normal_speed_mps(self, blade_mass_kg: float) -> float:
        """Least relative normal speed (m/s) that cuts, for a blade of effective mass ``blade_mass_kg``."""
        return float(np.sqrt(2.0 * self.cut_energy_j / self.reduced_mass_kg(blade_mass_kg)))


@dataclass(frozen=True)
class CutRequirements:
    """What a cut needs, per object kind: the planner looks a prediction's kind up here.

    ``default`` serves predictions of unknown kind (``kind == ""``) and kinds not listed.
    """

    default: CutRequirement
    by_kind: dict[str, CutRequirement] = field(default_factory=dict)

    def for_prediction(self, prediction: FruitPrediction) -> CutRequirement:
        """The requirement for the fruit ``prediction`` describes."""
        return self.by_kind.get(prediction.kind, self.default)

