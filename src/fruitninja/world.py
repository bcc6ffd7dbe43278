"""The simulated "dojo" (arm, katana and every launched object, paper Fig. 3) and the arm's controller.

World frame W: z up, the arm's base at the origin. Each launched object (a fruit or a bomb) is one free
body, a solid sphere (``fruit{i}``, its frame at the centre). The pieces of cut fruit are free bodies too,
allocated before the plant is finalised (``piece{k}``, parked far below, locked, until a cut gives one a shape):
at a cut the piece body's collision geometry (registered with the plant, so that its contacts are the
plant's) takes the piece's shape, its visuals are registered on it in the running simulation's scene graph
context, and its mass properties are set in the plant's context (``shape_piece``, ``set_mass_properties``).
Objects and pieces never collide with each other, only with the blade. Objects wait out of sight until
their launch (``park_object``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake import symbolic
from pydrake.common import MemoryFile
from pydrake.geometry import (
    CollisionFilterDeclaration,
    Convex,
    GeometryId,
    GeometryInstance,
    GeometrySet,
    InMemoryMesh,
    MakePhongIllustrationProperties,
    Mesh,
    PerceptionProperties,
    Rgba,
    Role,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import RigidBody, RotationalInertia, SpatialInertia
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, OutputPort
from pydrake.systems.primitives import (
    ConstantVectorSource,
    DiscreteTimeIntegrator,
    MatrixGain,
    Multiplexer,
    SymbolicVectorSystem,
)

from fruitninja.catalogue import ObjectSpec
from fruitninja.models import ArmLimits, add_arm_and_katana, arm_limits, fruit_proximity_properties, object_sdf
from fruitninja.pieces import ConvexPiece, MassProperties
from fruitninja.planning.ninja import NinjaModel
from fruitninja.planning.types import GRAVITY_W
from fruitninja.scenario import ControllerConfig, Scenario

PARKED_W = np.array([0.0, 0.0, -100.0])
"""Where objects wait before their launch (m, W): far below the dojo, out of every camera's depth range."""

PIECE_SLOT_LIMIT = 32
"""Most piece bodies one dojo allocates (each free body costs simulation time); when every one is in use,
the lowest-falling piece's body is reused."""

UNUSED_PIECE_RADIUS_M = 0.01
"""Radius (m) of a piece body's collision sphere until a cut gives it a piece's shape (it waits parked)."""


def pieces_per_fruit(max_generations: int) -> int:
    """Pieces one fruit can become when every piece is cut again up to ``max_generations``: 2 + 4 + …"""
    return 2 ** (max_generations + 1) - 2


@dataclass(frozen=True)
class ObjectBody:
    """The rigid body of one launched object (fruit or bomb) in the dojo, and its collision geometry."""

    fruit_id: int
    color: str
    body: RigidBody
    geometry: GeometryId
    spec: ObjectSpec

    @property
    def radius_m(self) -> float:
        """The whole object's radius (m)."""
        return self.spec.radius_m

    @property
    def is_bomb(self) -> bool:
        """True for a bomb."""
        return self.spec.is_bomb


@dataclass
class Dojo:
    """Handles into the simulated world: the plant, its scene graph, the arm, katana, objects and piece bodies.

    ``limits`` are the arm's joint limits the episode holds it to (``sim.arm_limits``).
    """

    plant: MultibodyPlant
    scene_graph: SceneGraph
    arm: object
    katana: object
    katana_body: RigidBody
    blade_geometry: GeometryId
    fruits: list[ObjectBody]
    piece_slots: list[RigidBody]
    piece_slot_geometry: list[GeometryId]
    limits: ArmLimits

    @property
    def max_radius_m(self) -> float:
        """Radius (m) of the largest object, 0 without objects."""
        return max((fruit.radius_m for fruit in self.fruits), default=0.0)

    def fruit_by_geometry(self) -> dict[GeometryId, ObjectBody]:
        """Map from a whole object's collision geometry to its object."""
        return {fruit.geometry: fruit for fruit in self.fruits}

    def object_geometries(self) -> GeometrySet:
        """The collision geometry of every launched object and piece body: they pass through each other, as
        in the game (launched together from nearby points, they would otherwise knock each other off their
        flights); only the blade touches them."""
        return GeometrySet([fruit.geometry for fruit in self.fruits] + list(self.piece_slot_geometry))


def build_dojo(builder: DiagramBuilder, scenario: Scenario, objects: list[ObjectSpec] | None = None) -> Dojo:
    """Add the dojo plant and scene graph to ``builder``: arm, katana, one body per object and the piece bodies.

    ``objects`` default to ``scenario.fruit.count`` fruit of the scenario's kind. Piece bodies: enough for
    every fruit to be cut ``cutting.max_generations`` times over, at most ``PIECE_SLOT_LIMIT``.
    """
    if objects is None:
        objects = [scenario.object_spec(i) for i in range(scenario.fruit.count)]
    limits = arm_limits(scenario.sim.arm_limits)
    # Live output ports: nothing reads the plant's sampled dynamics, and keeping the sample costs a fifth of each
    # step (an abstract copy per step, and an unrestricted update where a discrete one does). A plan the planner
    # makes at a step then drives that very step, and a cut's impulse reaches the controller at once.
    config = MultibodyPlantConfig(time_step=scenario.sim.time_step_s, discrete_contact_approximation="sap",
                                  use_sampled_output_ports=False)
    plant, scene_graph = AddMultibodyPlant(config, builder)
    parser = Parser(plant)
    arm, katana = add_arm_and_katana(plant, parser, official=scenario.sim.official_arm_model, limits=limits)
    bodies = []
    for fruit_id, spec in enumerate(objects):
        text = object_sdf(f"fruit{fruit_id}", spec.radius_m, spec.mass_kg, spec.rgba, fuse=spec.is_bomb)
        (instance,) = parser.AddModelsFromString(text, "sdf")
        bodies.append(plant.GetBodyByName("body", instance))
    fruit_count = sum(not spec.is_bomb for spec in objects)
    slot_count = min(fruit_count * pieces_per_fruit(scenario.cutting.max_generations), PIECE_SLOT_LIMIT)
    slots = [plant.AddRigidBody("piece", plant.AddModelInstance(f"piece{k}"),
                                SpatialInertia.SolidSphereWithMass(0.1, 0.05)) for k in range(slot_count)]
    # Each piece body's collision geometry, known to the plant; a cut gives it the piece's shape.
    slot_geometry = [plant.RegisterCollisionGeometry(slot, RigidTransform(), Sphere(UNUSED_PIECE_RADIUS_M),
                                                     "piece_collision", fruit_proximity_properties())
                     for slot in slots]
    plant.Finalize()

    inspector = scene_graph.model_inspector()
    katana_body = plant.GetBodyByName("katana", katana)
    (blade_geometry,) = [g for g in plant.GetCollisionGeometriesForBody(katana_body)
                         if inspector.GetName(g).endswith("blade_collision")]
    fruits = []
    for fruit_id, (body, spec) in enumerate(zip(bodies, objects, strict=True)):
        (geometry,) = plant.GetCollisionGeometriesForBody(body)
        fruits.append(ObjectBody(fruit_id, spec.color, body, geometry, spec))
    dojo = Dojo(plant=plant, scene_graph=scene_graph, arm=arm, katana=katana, katana_body=katana_body,
                blade_geometry=blade_geometry, fruits=fruits, piece_slots=slots,
                piece_slot_geometry=slot_geometry, limits=limits)
    scene_graph.collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeWithin(
        dojo.object_geometries()))
    return dojo


# --- pieces in a running simulation --------------------------------------------------------------------
def _mesh_file(text: str, name: str) -> InMemoryMesh:
    return InMemoryMesh(mesh_file=MemoryFile(text, ".obj", name))


def shape_piece(dojo: Dojo, root_context: Context, slot_index: int, piece: ConvexPiece, name: str,
                skin_rgba: tuple[float, ...], flesh_rgba: tuple[float, ...]) -> tuple[GeometryId, ...]:
    """Give piece body ``slot_index`` the shape of ``piece`` (in its body frame) in the diagram context
    ``root_context``: its collision geometry becomes the piece's convex hull (with the fruit's contact
    properties), and two visuals seen by the replay and the camera are registered on it, the skin in
    ``skin_rgba`` and the cut faces in ``flesh_rgba``. Returns the visuals' ids.

    ``name`` (unique per piece) prefixes the visuals' names.
    """
    scene_graph = dojo.scene_graph
    context = scene_graph.GetMyMutableContextFromRoot(root_context)
    source_id = dojo.plant.get_source_id()
    collision = dojo.piece_slot_geometry[slot_index]
    scene_graph.ChangeShape(context, source_id, collision, Convex(_mesh_file(piece.obj_text("all"), name)))
    inspector = scene_graph.get_query_output_port().Eval(context).inspector()
    if inspector.GetProximityProperties(collision) is None:
        scene_graph.AssignRole(context, source_id, collision, fruit_proximity_properties())
    frame_id = dojo.plant.GetBodyFrameIdOrThrow(dojo.piece_slots[slot_index].index())
    visual_ids = []
    for part, rgba in (("skin", skin_rgba), ("flesh", flesh_rgba)):
        if not np.any(piece.flesh if part == "flesh" else ~piece.flesh):
            continue
        visual = GeometryInstance(RigidTransform(), Mesh(_mesh_file(piece.obj_text(part), f"{name}_{part}")),
                                  f"{name}_{part}")
        visual.set_illustration_properties(MakePhongIllustrationProperties(list(rgba)))
        perception = PerceptionProperties()
        perception.AddProperty("phong", "diffuse", Rgba(*rgba))
        visual.set_perception_properties(perception)
        visual_ids.append(scene_graph.RegisterGeometry(context, source_id, frame_id, visual))
    return tuple(visual_ids)


def retire_piece(dojo: Dojo, root_context: Context, slot_index: int, visuals: tuple[GeometryId, ...]) -> None:
    """Take the piece on body ``slot_index`` out of the simulation: its body no longer collides and its
    visuals are no longer seen by the camera (the replay keeps them, hidden from then on by the caller)."""
    scene_graph = dojo.scene_graph
    context = scene_graph.GetMyMutableContextFromRoot(root_context)
    source_id = dojo.plant.get_source_id()
    scene_graph.RemoveRole(context, source_id, dojo.piece_slot_geometry[slot_index], Role.kProximity)
    for visual in visuals:
        scene_graph.RemoveRole(context, source_id, visual, Role.kPerception)


def retire_object_geometry(dojo: Dojo, root_context: Context, fruit: ObjectBody) -> None:
    """A cut object's whole sphere no longer collides nor is seen by the camera (its pieces are)."""
    scene_graph = dojo.scene_graph
    context = scene_graph.GetMyMutableContextFromRoot(root_context)
    frame_id = dojo.plant.GetBodyFrameIdOrThrow(fruit.body.index())
    for role in (Role.kProximity, Role.kPerception):
        scene_graph.RemoveRole(context, dojo.plant.get_source_id(), frame_id, role)


def show_halves(dojo: Dojo, root_context: Context, fruit: ObjectBody, p_WF: np.ndarray, R_WF: RotationMatrix,
                apart_m: float, slots: tuple[int, int]) -> tuple[GeometryId, ...]:
    """Show ``fruit`` as a camera sees it just after a cut through its centre: two halves (on piece bodies
    ``slots``) split across the z axis of ``R_WF``, their centres ``apart_m`` (m) apart about ``p_WF``, the
    whole fruit parked. Returns the visuals registered (``remove_geometry`` them before showing others)."""
    plant = dojo.plant
    plant_context = plant.GetMyMutableContextFromRoot(root_context)
    whole = ConvexPiece.whole(fruit.radius_m, fruit.spec.mass_kg)
    halves = whole.split(np.array([0.0, 0.0, 1.0]), np.zeros(3))
    axis = R_WF.col(2)
    visuals = []
    for sign, slot, (shape, _) in zip((-1.0, 1.0), slots, halves, strict=True):
        visuals += shape_piece(dojo, root_context, slot, shape, f"shown{slot}", fruit.spec.rgba, fruit.spec.flesh_rgba)
        unpark_body(plant_context, dojo.piece_slots[slot])
        plant.SetFreeBodyPose(plant_context, dojo.piece_slots[slot],
                              RigidTransform(R_WF, np.asarray(p_WF) + sign * 0.5 * apart_m * axis))
    park_object(plant, plant_context, fruit)
    return tuple(visuals)


def remove_geometry(dojo: Dojo, root_context: Context, geometries: tuple[GeometryId, ...]) -> None:
    """Remove geometries registered in the diagram context ``root_context`` (e.g. by ``show_halves``)."""
    scene_graph = dojo.scene_graph
    context = scene_graph.GetMyMutableContextFromRoot(root_context)
    for geometry in geometries:
        scene_graph.RemoveGeometry(context, dojo.plant.get_source_id(), geometry)


def set_mass_properties(plant: MultibodyPlant, plant_context: Context, body: RigidBody,
                        mass: MassProperties) -> None:
    """Set ``body``'s mass (kg), centre of mass and inertia about it (body frame, m, kg·m²) in ``plant_context``."""
    moments = np.asarray(mass.inertia, float)
    central = RotationalInertia(moments[0, 0], moments[1, 1], moments[2, 2], moments[0, 1], moments[0, 2],
                                moments[1, 2])
    inertia = SpatialInertia.MakeFromCentralInertia(mass.mass_kg, np.asarray(mass.com, float), central)
    body.SetSpatialInertiaInBodyFrame(plant_context, inertia)


def park_body(plant: MultibodyPlant, context: Context, body: RigidBody, spot: int) -> None:
    """Put ``body`` at rest at its parking ``spot`` far below the dojo (each spot 1 m apart), locked there.

    A locked body keeps its place, and the plant's contact solver leaves its six velocities out of each step
    (most of an arcade dojo's bodies wait parked: unlocked, its 32 piece bodies cost about a seventh of the
    arcade env's step). ``unpark_body`` frees it before it is placed anywhere else."""
    plant.SetFreeBodyPose(context, body, RigidTransform(PARKED_W + np.array([0.0, 1.0 * spot, 0.0])))
    plant.SetFreeBodySpatialVelocity(context, body, SpatialVelocity(np.zeros(3), np.zeros(3)))
    body.Lock(context)


def unpark_body(context: Context, body: RigidBody) -> None:
    """Free ``body`` (locked by ``park_body``) to move again; call it before setting its pose or velocity."""
    body.Unlock(context)


# --- the arm's controller ------------------------------------------------------------------------------
VELOCITY_GUARD_FRACTION = 0.97
"""The controller keeps every joint below this fraction of its speed limit, whatever it is asked."""

VELOCITY_GUARD_TIME_S = 0.002
"""How quickly (s) the guard brings a joint back under its speed cap: two 1 ms steps."""

POSITION_GUARD_MARGIN_RAD = 0.01
BRAKING_ACCELERATION_RADPS2 = np.array([8.0, 8.0, 10.0, 11.0, 13.0, 16.0, 16.0])
"""Near a position limit a joint may move towards it only as fast as it can stop this far (rad) inside it,
braking at these accelerations (rad/s², half of what our planners use)."""


class _NumpyMath:
    """The operations the controller's laws use, on floats or numpy arrays (elementwise)."""

    minimum, maximum, sqrt = staticmethod(np.minimum), staticmethod(np.maximum), staticmethod(np.sqrt)

    @staticmethod
    def select(condition, when_true, otherwise):
        return when_true if condition else otherwise

    @staticmethod
    def divide_where(condition, numerator, denominator, otherwise: float):
        """numerator / denominator where ``condition``, else ``otherwise`` (no division then)."""
        return numerator / denominator if condition else otherwise


class _SymbolicMath:
    """The same operations on Drake symbolic expressions (one joint at a time): a law written with them runs
    in C++ (``SymbolicVectorSystem``), with no Python call in the simulator's step."""

    minimum, maximum, sqrt = staticmethod(symbolic.min), staticmethod(symbolic.max), staticmethod(symbolic.sqrt)

    @staticmethod
    def select(condition, when_true, otherwise):
        return symbolic.if_then_else(condition, _SymbolicMath.expression(when_true),
                                     _SymbolicMath.expression(otherwise))

    @staticmethod
    def expression(value):
        return value if isinstance(value, symbolic.Expression) else symbolic.Expression(value)

    @staticmethod
    def divide_where(condition, numerator, denominator, otherwise: float):
        return symbolic.if_then_else(condition, numerator / denominator, symbolic.Expression(otherwise))


def _guard(q, v, acceleration, q_lower, q_upper, v_max, braking, math):
    room_up = math.maximum(q_upper - POSITION_GUARD_MARGIN_RAD - q, 0.0)
    room_down = math.maximum(q - q_lower - POSITION_GUARD_MARGIN_RAD, 0.0)
    cap = VELOCITY_GUARD_FRACTION * v_max
    cap_up = math.minimum(cap, math.sqrt(2.0 * braking * room_up))
    cap_down = math.minimum(cap, math.sqrt(2.0 * braking * room_down))
    upper = (cap_up - v) / VELOCITY_GUARD_TIME_S
    lower = (-cap_down - v) / VELOCITY_GUARD_TIME_S
    return math.minimum(math.maximum(acceleration, lower), upper)


def guarded_acceleration(q: np.ndarray, v: np.ndarray, acceleration: np.ndarray, q_lower: np.ndarray,
                         q_upper: np.ndarray, v_max: np.ndarray) -> np.ndarray:
    """The commanded joint acceleration (rad/s²), limited so no joint exceeds its speed or position limit.

    Each joint's speed is capped at ``VELOCITY_GUARD_FRACTION`` of ``v_max`` (rad/s), and towards a position
    limit (``q_lower``/``q_upper``, rad) at the speed from which it can still stop inside it. The
    acceleration is clipped so the speed returns under its cap within ``VELOCITY_GUARD_TIME_S``: after a knock
    has driven a joint past its cap, the arm brakes as hard as its torques allow. Planned motions stay well
    inside the caps, so the guard leaves them alone. (``GuardedAccelerationCommand`` runs this law.)
    """
    return _guard(np.asarray(q, float), np.asarray(v, float), np.asarray(acceleration, float), q_lower, q_upper,
                  v_max, BRAKING_ACCELERATION_RADPS2, _NumpyMath)


def _direction_keeping(requested, bias, tau_max, math) -> list:
    drive = [r - b for r, b in zip(requested, bias, strict=True)]
    factors = []  # the largest factor of the drive each joint's limit allows
    for b, d, limit in zip(bias, drive, tau_max, strict=True):
        total = b + d
        # Beyond a limit with the drive pushing out of it: scale the drive to the limit (to 0 when the bias
        # alone is beyond it); a drive pulling back in, or none, sets no factor (the final clip acts).
        over = math.divide_where(d > 0.0, math.maximum(limit - b, 0.0), d, 0.0)
        under = math.divide_where(d < 0.0, math.maximum(limit + b, 0.0), -d, 0.0)
        factors.append(math.select(total > limit, over, math.select(total < -limit, under, 1.0)))
    scale = 1.0
    for factor in factors:
        scale = math.minimum(scale, factor)
    return [math.minimum(math.maximum(b + scale * d, -limit), limit)
            for b, d, limit in zip(bias, drive, tau_max, strict=True)]


def direction_keeping_torques(requested: np.ndarray, bias: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """Joint torques (N·m) within ±``tau_max`` that accelerate the arm along the requested direction.

    ``requested`` = M·a + b is the inverse dynamics of the commanded acceleration a and ``bias`` = b its part
    at a = 0 (gravity, Coriolis). Clipping each joint on its own would turn M⁻¹(τ − b) away from a, and
    braking hard after a knock then speeds other joints up; instead the share M·a is scaled down by the
    largest factor s ≤ 1 that fits every limit, so the arm gets s·a. When even b alone does not fit, the
    result is clipped. (``DirectionKeepingTorqueLimit`` runs this law.)
    """
    requested, bias, tau_max = (np.asarray(x, dtype=float) for x in (requested, bias, tau_max))
    if not (len(requested) == len(bias) == len(tau_max)):
        raise ValueError(f"one torque limit per joint: {len(tau_max)} limits for {len(requested)} joints")
    return np.array(_direction_keeping(requested, bias, tau_max, _NumpyMath), dtype=float)


class GuardedAccelerationCommand(Diagram):
    """The controller's law: a = a_d + kp·(q_d − q) + kd·(v_d − v) + ki·∫(q_d − q), then the speed guard.

    Inputs ``estimated_state`` (q, v), ``desired_state`` (q_d, v_d), ``desired_acceleration`` a_d; output
    ``commanded_acceleration`` (rad/s²), see ``guarded_acceleration``. The integral of the position error is
    discrete state, summed every ``time_step_s`` (only when some ki is non-zero). Built from Drake's C++
    systems (a ``Multiplexer`` into a ``SymbolicVectorSystem``): it runs at every simulator step, where a
    Python system would cost more than the physics. (A ``SymbolicVectorSystem`` without state aborts a
    diagram with continuous state in Drake 1.51, hence a discrete integral.)
    """

    def __init__(self, ninja: NinjaModel, config: ControllerConfig, time_step_s: float = 0.001):
        super().__init__()
        n = ninja.num_joints
        kp, kd, ki = (np.asarray(g, dtype=float) for g in (config.kp, config.kd, config.ki))
        integrate = bool(np.any(ki))
        inputs = symbolic.MakeVectorContinuousVariable((6 if integrate else 5) * n, "u")
        q, v, q_d, v_d, a_d = (inputs[k * n:(k + 1) * n] for k in range(5))
        # Written joint by joint with Python floats: numpy's float arrays times symbolic ones warn.
        law = [a_d[i] + float(kp[i]) * (q_d[i] - q[i]) + float(kd[i]) * (v_d[i] - v[i]) for i in range(n)]
        if integrate:
            law = [law[i] + float(ki[i]) * inputs[5 * n + i] for i in range(n)]
        commanded = [_guard(q[i], v[i], law[i], ninja.q_lower[i], ninja.q_upper[i], ninja.v_max[i],
                            BRAKING_ACCELERATION_RADPS2[i], _SymbolicMath) for i in range(n)]
        builder = DiagramBuilder()
        gather = builder.AddNamedSystem("inputs", Multiplexer([2 * n, 2 * n, n] + ([n] if integrate else [])))
        law_system = builder.AddNamedSystem("law", SymbolicVectorSystem(input=inputs, output=commanded))
        builder.Connect(gather.get_output_port(), law_system.get_input_port())
        for index, name in enumerate(("estimated_state", "desired_state", "desired_acceleration")):
            builder.ExportInput(gather.get_input_port(index), name)
        if integrate:
            # q_d − q from the two states, summed each step.
            error = builder.AddNamedSystem("position_error", MatrixGain(np.hstack([
                -np.eye(n), np.zeros((n, n)), np.eye(n), np.zeros((n, 2 * n))])))
            gather_states = builder.AddNamedSystem("states", Multiplexer([2 * n, 2 * n, n]))
            integral = builder.AddNamedSystem("integral", DiscreteTimeIntegrator(n, time_step_s))
            for index, name in enumerate(("estimated_state", "desired_state", "desired_acceleration")):
                builder.ConnectInput(name, gather_states.get_input_port(index))
            builder.Connect(gather_states.get_output_port(), error.get_input_port())
            builder.Connect(error.get_output_port(), integral.get_input_port())
            builder.Connect(integral.get_output_port(), gather.get_input_port(3))
        builder.ExportOutput(law_system.get_output_port(), "commanded_acceleration")
        builder.BuildInto(self)


class DirectionKeepingTorqueLimit(Diagram):
    """The iiwa 7's torque limits, applied by ``direction_keeping_torques``.

    Inputs ``requested_torque`` (N·m, inverse dynamics of the commanded acceleration) and ``bias_torque``
    (N·m, the same at zero acceleration); output ``applied_torque`` (N·m). C++ systems, as
    ``GuardedAccelerationCommand``.
    """

    def __init__(self, tau_max: np.ndarray):
        super().__init__()
        tau_max = np.asarray(tau_max, dtype=float)
        n = len(tau_max)
        inputs = symbolic.MakeVectorContinuousVariable(2 * n, "u")
        applied = _direction_keeping(inputs[:n], inputs[n:], tau_max, _SymbolicMath)
        builder = DiagramBuilder()
        gather = builder.AddNamedSystem("inputs", Multiplexer([n, n]))
        law = builder.AddNamedSystem("law", SymbolicVectorSystem(input=inputs, output=applied))
        builder.Connect(gather.get_output_port(), law.get_input_port())
        builder.ExportInput(gather.get_input_port(0), "requested_torque")
        builder.ExportInput(gather.get_input_port(1), "bias_torque")
        builder.ExportOutput(law.get_output_port(), "applied_torque")
        builder.BuildInto(self)


class ArmController(Diagram):
    """Inverse-dynamics position control of the arm with a speed guard, torques clipped to the iiwa 7 limits.

    Inputs ``estimated_state`` (the arm's measured q, v), ``desired_state`` (q_d, v_d) and
    ``desired_acceleration``; outputs ``applied_torque`` (N·m, after the clip: what the arm gets; no clip
    when ``config.clip_torques`` is off, as under the paper's conditions) and ``requested_torque`` (before
    it). Inside: ``GuardedAccelerationCommand``, Drake's ``InverseDynamics`` on the ninja plant (gravity
    included) and ``DirectionKeepingTorqueLimit`` (beside a zero-acceleration inverse dynamics for its bias).
    ``time_step_s`` is the period (s) at which the integral term sums the position error: the plant's step.
    """

    def __init__(self, ninja: NinjaModel, config: ControllerConfig, time_step_s: float = 0.001):
        super().__init__()
        builder = DiagramBuilder()
        command = builder.AddNamedSystem("guarded_acceleration", GuardedAccelerationCommand(ninja, config,
                                                                                            time_step_s))
        dynamics = builder.AddNamedSystem("inverse_dynamics", InverseDynamics(
            ninja.plant, InverseDynamics.InverseDynamicsMode.kInverseDynamics))
        # The paper's conditions clip nothing (``controller.clip_torques`` off, or limits not finite).
        clip = config.clip_torques and bool(np.all(np.isfinite(ninja.tau_max)))
        builder.ExportInput(command.GetInputPort("estimated_state"), "estimated_state")
        builder.ConnectInput("estimated_state", dynamics.get_input_port_estimated_state())
        builder.ExportInput(command.GetInputPort("desired_state"), "desired_state")
        builder.ExportInput(command.GetInputPort("desired_acceleration"), "desired_acceleration")
        builder.Connect(command.get_output_port(), dynamics.get_input_port_desired_acceleration())
        if clip:
            # The torques that hold the arm against gravity and its own motion, with no acceleration: the
            # limit scales the rest so the arm accelerates the way the law asks, only less.
            bias = builder.AddNamedSystem("bias_torque", InverseDynamics(
                ninja.plant, InverseDynamics.InverseDynamicsMode.kInverseDynamics))
            zero = builder.AddNamedSystem("no_acceleration", ConstantVectorSource(np.zeros(ninja.num_joints)))
            builder.ConnectInput("estimated_state", bias.get_input_port_estimated_state())
            builder.Connect(zero.get_output_port(), bias.get_input_port_desired_acceleration())
            limit = builder.AddNamedSystem("torque_limits", DirectionKeepingTorqueLimit(ninja.tau_max))
            builder.Connect(dynamics.get_output_port_generalized_force(), limit.GetInputPort("requested_torque"))
            builder.Connect(bias.get_output_port_generalized_force(), limit.GetInputPort("bias_torque"))
            builder.ExportOutput(limit.GetOutputPort("applied_torque"), "applied_torque")
        else:
            builder.ExportOutput(dynamics.get_output_port_generalized_force(), "applied_torque")
        builder.ExportOutput(dynamics.get_output_port_generalized_force(), "requested_torque")
        builder.BuildInto(self)

    def get_input_port_estimated_state(self):
        """The arm's measured state (q, v) input."""
        return self.GetInputPort("estimated_state")

    def get_input_port_desired_state(self):
        """The desired state (q_d, v_d) input."""
        return self.GetInputPort("desired_state")

    def get_input_port_desired_acceleration(self):
        """The desired acceleration a_d input (rad/s²)."""
        return self.GetInputPort("desired_acceleration")


def add_arm_controller(builder: DiagramBuilder, dojo: Dojo, ninja: NinjaModel,
                       config: ControllerConfig) -> tuple[ArmController, OutputPort]:
    """Add the arm's controller (``ArmController``, named ``arm_controller``) and connect it to the dojo.

    It reads the arm's measured state from the dojo and drives its actuation; connect its
    ``desired_state`` and ``desired_acceleration`` inputs. Returns the controller and its ``applied_torque``
    output (N·m, after the clip to the iiwa 7 limits), for checking the limits afterwards.
    """
    controller = builder.AddNamedSystem("arm_controller", ArmController(ninja, config, dojo.plant.time_step()))
    builder.Connect(dojo.plant.get_state_output_port(dojo.arm), controller.get_input_port_estimated_state())
    builder.Connect(controller.GetOutputPort("applied_torque"), dojo.plant.get_actuation_input_port(dojo.arm))
    return controller, controller.GetOutputPort("applied_torque")


def held_state_time(t: float, time_step_s: float) -> float:
    """Sim time (s) of the state a discrete plant of step ``time_step_s`` (s) holds at sim time ``t`` (s).

    From its step at t_n until the next, the plant holds the state it computed for t_n + h: what a sensor
    reads between steps is the world at the next step boundary (at ``t`` itself on a step, and always for a
    continuous plant, ``time_step_s`` = 0). At 30 Hz on 1 ms steps that is up to 0.67 ms after ``t``.
    """
    if time_step_s <= 0.0:
        return t
    steps = t / time_step_s
    nearest = round(steps)
    return time_step_s * (nearest if abs(steps - nearest) < 1e-6 else math.ceil(steps))


# --- placing objects -----------------------------------------------------------------------------------
def set_fruit_state(plant: MultibodyPlant, context: Context, fruit: ObjectBody, p_WF: np.ndarray,
                    v_WF: np.ndarray, R_WF: RotationMatrix | None = None) -> None:
    """Place a whole object with its centre at ``p_WF`` (m) moving at ``v_WF`` (m/s), not spinning."""
    X_WF = RigidTransform(R_WF if R_WF is not None else RotationMatrix(), p_WF)
    unpark_body(context, fruit.body)
    plant.SetFreeBodyPose(context, fruit.body, X_WF)
    plant.SetFreeBodySpatialVelocity(context, fruit.body, SpatialVelocity(np.zeros(3), np.asarray(v_WF, float)))


def park_object(plant: MultibodyPlant, context: Context, fruit: ObjectBody) -> None:
    """Put an object that has not been launched yet at rest far below the dojo (its own spot)."""
    park_body(plant, context, fruit.body, fruit.fruit_id)


def park_piece_body(dojo: Dojo, context: Context, slot_index: int) -> None:
    """Put piece body ``slot_index`` at rest at its own spot far below the dojo (beside the objects')."""
    park_body(dojo.plant, context, dojo.piece_slots[slot_index], len(dojo.fruits) + slot_index)


def park_everything(dojo: Dojo, context: Context) -> None:
    """Park every object and every piece body (the plant's ``context``): the state before any launch."""
    for fruit in dojo.fruits:
        park_object(dojo.plant, context, fruit)
    for slot_index in range(len(dojo.piece_slots)):
        park_piece_body(dojo, context, slot_index)


def launch_fruit(plant: MultibodyPlant, context: Context, fruit: ObjectBody, p_WF: np.ndarray,
                 v_WF: np.ndarray, time_step_s: float) -> None:
    """Start a fruit on the continuous ballistic flight through ``p_WF`` (m) with ``v_WF`` (m/s) now.

    Call it at a time on the plant's step grid (launch times are rounded to it).

    The discrete plant integrates free flight as v⁺ = v + g·h, x⁺ = x + v⁺·h, which puts the fruit
    ½·g·h·t below the continuous parabola at time t (5 mm after 1 s at h = 1 ms); starting it with
    v − ½·g·h instead makes every simulated step land exactly on the parabola the launcher solved for.
    """
    set_fruit_state(plant, context, fruit, p_WF, np.asarray(v_WF) - 0.5 * GRAVITY_W * time_step_s)
