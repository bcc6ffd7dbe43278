"""Cutting: edge first and fast enough slices where the blade goes and pays its work; anything else bumps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from fruitninja.cutting import CutMonitor, add_cut_log, cut_requirement
from fruitninja.pieces import cap_mass_properties, cap_volume_m3
from fruitninja.planning.types import GRAVITY_W
from fruitninja.world import add_arm_controller, build_dojo, set_fruit_state
from tests.conftest import oracle_scenario


class StillBladeRig:
    """The dojo with the arm held at home by its controller and one fruit thrown at the blade."""

    def __init__(self, ninja, cutting_text: str = "", fruit_text: str = ""):
        body = ", ".join(t for t in (cutting_text, fruit_text) if t)
        self.scenario = oracle_scenario(body)
        builder = DiagramBuilder()
        self.dojo = build_dojo(builder, self.scenario)
        controller, _ = add_arm_controller(builder, self.dojo, ninja, self.scenario.controller)
        hold = builder.AddSystem(ConstantVectorSource(np.concatenate([ninja.home_q, np.zeros(7)])))
        still = builder.AddSystem(ConstantVectorSource(np.zeros(7)))
        builder.Connect(hold.get_output_port(), controller.get_input_port_desired_state())
        builder.Connect(still.get_output_port(), controller.get_input_port_desired_acceleration())
        log = add_cut_log(builder)
        self.simulator = Simulator(builder.Build())
        self.context = self.dojo.plant.GetMyMutableContextFromRoot(self.simulator.get_mutable_context())
        self.dojo.plant.SetPositions(self.context, self.dojo.arm, ninja.home_q)
        self.monitor = CutMonitor(dojo=self.dojo, ninja=ninja, config=self.scenario.cutting,
                                  time_step_s=self.scenario.sim.time_step_s, log=log)
        self.monitor.install(self.simulator)
        self.ninja = ninja
        X_WK = ninja.katana_pose(ninja.home_q)
        self.X_WK = X_WK
        R = X_WK.rotation().matrix()
        self.edge_W, self.tip_W, self.normal_W = R[:, 0], R[:, 1], R[:, 2]
        self.edge_point_W = X_WK.multiply([ninja.blade.edge_x, -0.2, 0.0])
        self.flat_point_W = X_WK.multiply([0.0, -0.2, ninja.blade.thickness / 2])
        self.radius = self.scenario.fruit.radius_m
        self.fruit = self.dojo.fruits[0]

    def events(self) -> tuple:
        return self.monitor.events(self.simulator.get_context())

    def sliced(self) -> set[int]:
        return self.monitor.sliced(self.simulator.get_context())

    def pieces(self) -> tuple:
        return self.monitor.pieces(self.simulator.get_context())

    def throw(self, start_W: np.ndarray, velocity_W: np.ndarray, duration_s: float) -> None:
        set_fruit_state(self.dojo.plant, self.context, self.fruit, start_W, velocity_W)
        self.simulator.Initialize()
        self.monitor.advance(self.simulator, duration_s)

    def body_state(self, body) -> tuple[np.ndarray, np.ndarray]:
        """Centre of mass (m) and its velocity (m/s) of a free body."""
        plant = self.dojo.plant
        X = plant.EvalBodyPoseInWorld(self.context, body)
        V = plant.EvalBodySpatialVelocityInWorld(self.context, body)
        com = X.multiply(body.CalcCenterOfMassInBodyFrame(self.context))
        return com, V.translational() + np.cross(V.rotational(), com - X.translation())

    def piece_bodies(self) -> list:
        return [self.dojo.piece_slots[p.slot] for p in self.pieces() if p.in_play]

    def blade_distance(self, centre_W: np.ndarray) -> float:
        """Distance (m) from a point to the blade box."""
        blade = self.ninja.blade
        p_K = self.X_WK.inverse().multiply(centre_W) - np.array(blade.centre_K)
        half = 0.5 * np.array([blade.width, blade.y_max - blade.y_min, blade.thickness])
        return float(np.linalg.norm(np.maximum(np.abs(p_K) - half, 0.0)))


def ballistic(start_W, velocity_W, t):
    return np.asarray(start_W) + np.asarray(velocity_W) * t + 0.5 * GRAVITY_W * t**2


def _fast_throw(ninja, monkeypatch) -> tuple:
    """A fruit thrown at 25 m/s from 2 m away along the edge normal: the contact event and how many steps
    ran the monitor's distance test, of how many."""
    rig = StillBladeRig(ninja, "cutting: {spin_radps: 0.0}")
    tests = []
    measure = rig.monitor._blade_box_distance
    monkeypatch.setattr(rig.monitor, "_blade_box_distance", lambda *args: tests.append(1) or measure(*args))
    velocity = -25.0 * rig.edge_W
    flight_s = 2.0 / 25.0
    start = rig.edge_point_W + rig.edge_W * (rig.radius + 0.01) - velocity * flight_s - 0.5 * GRAVITY_W * flight_s**2
    set_fruit_state(rig.dojo.plant, rig.context, rig.fruit, start, velocity)
    rig.simulator.Initialize()
    assert rig.monitor.advance_to_contact(rig.simulator, 0.2)
    event = rig.monitor.apply_pending(rig.simulator)
    steps = round(rig.simulator.get_context().get_time() / rig.scenario.sim.time_step_s)
    return event, len(tests), steps


def test_monitor_skips_its_test_while_nothing_can_reach_the_blade_and_still_meets_a_fast_fruit(ninja, monkeypatch):
    """Far from the blade the monitor skips its per-step test for as long as no object could close the gap
    (at the arm's fastest plus the object's own speed); a fruit thrown fast from 2 m away is met exactly as
    by a monitor that tests every step."""
    import fruitninja.cutting

    event, tests, steps = _fast_throw(ninja, monkeypatch)
    assert steps >= 75 and tests < steps / 2, "most steps skip the test"
    monkeypatch.setattr(fruitninja.cutting, "QUIET_HORIZON_MAX_S", 0.0)
    every_step, tests_every_step, _ = _fast_throw(ninja, monkeypatch)
    assert tests_every_step > steps
    assert event.outcome == every_step.outcome == "sliced"
    assert event.time_s == every_step.time_s and np.array_equal(event.point_W, every_step.point_W)


def test_slow_edge_first_touch_is_a_bump_judged_where_the_blade_meets_the_fruit(ninja):
    rig = StillBladeRig(ninja)
    start = rig.edge_point_W + rig.edge_W * (rig.radius + 0.01)
    rig.throw(start, -0.6 * rig.edge_W, 0.15)
    (event,) = rig.events()
    assert event.outcome == "bumped" and event.energy_margin_j < 0.0 and "needed" in event.reason
    assert event.edge_angle_deg < 10.0
    assert not rig.sliced()
    # Judged at contact: at the recorded time the fruit's surface touches the blade (within 0.2 mm).
    centre = ballistic(start, -0.6 * rig.edge_W, event.time_s)
    assert abs(rig.blade_distance(centre) - rig.radius) < 2e-4
    # The contact model pushed the fruit back: it no longer moves into the blade.
    _, velocity = rig.body_state(rig.fruit.body)
    assert velocity @ (-rig.edge_W) < 0.2


@pytest.mark.parametrize("speed", [1.0, 8.0])
def test_slap_with_the_flat_is_a_bump_even_when_fast(ninja, speed):
    rig = StillBladeRig(ninja)
    start = rig.flat_point_W + rig.normal_W * (rig.radius + 0.01)
    rig.throw(start, -speed * rig.normal_W, 0.1)
    assert rig.events(), "the fruit must touch the blade"
    assert all(e.outcome == "bumped" for e in rig.events()) and not rig.sliced()
    event = rig.events()[0]
    assert event.edge_angle_deg > 80.0 and "edge angle" in event.reason
    com, velocity = rig.body_state(rig.fruit.body)
    if speed < 2.0:
        # The blade stops the fruit (a dissipative, nearly plastic bump) and it stays on its side.
        assert velocity @ -rig.normal_W < 0.4 * speed
        assert (com - rig.flat_point_W) @ rig.normal_W > 0.0
    else:
        requirement = cut_requirement(rig.scenario.object_spec(0), rig.scenario.cutting)
        assert event.relative_speed_mps > 2 * requirement.min_normal_speed_mps(1.0), "fast enough, edge first"
        # Point contact on a 4 mm blade cannot always stop a fast fruit, but it takes momentum from it.
        assert velocity @ -rig.normal_W < 0.8 * speed


@pytest.mark.parametrize(("angle_deg", "outcome"), [(30.0, "sliced"), (60.0, "bumped")])
def test_a_fast_contact_beyond_the_edge_angle_bumps(ninja, angle_deg, outcome):
    """12 m/s onto the edge, slanted along it: 6 m/s along the edge normal is energy enough either way,
    so only the edge-angle condition (45°) tells the two apart."""
    rig = StillBladeRig(ninja)
    angle = math.radians(angle_deg)
    direction = -(math.cos(angle) * rig.edge_W + math.sin(angle) * rig.tip_W)
    start = rig.edge_point_W - direction * (rig.radius + 0.01)
    rig.throw(start, 12.0 * direction, 0.03)
    event = rig.events()[0]
    assert event.edge_angle_deg == pytest.approx(angle_deg, abs=2.0)
    assert event.energy_margin_j > 0.0, "enough energy along the normal"
    assert event.outcome == outcome, event.reason


def test_fast_edge_first_swing_slices_along_the_blade_plane_and_pays_the_cut(ninja):
    rig = StillBladeRig(ninja, "cutting: {spin_radps: 0.0}")
    start = rig.edge_point_W + rig.edge_W * (rig.radius + 0.01)
    assert rig.monitor.advance_to_contact(rig.simulator, 0.0) is False
    set_fruit_state(rig.dojo.plant, rig.context, rig.fruit, start, -6.0 * rig.edge_W)
    rig.simulator.Initialize()
    assert rig.monitor.advance_to_contact(rig.simulator, 0.12)
    # The state just before the cut: the fruit's momentum, the arm's velocities.
    _, v_fruit = rig.body_state(rig.fruit.body)
    p_fruit = rig.fruit.spec.mass_kg * v_fruit
    plant = rig.dojo.plant
    q_arm, v_arm = plant.GetPositions(rig.context, rig.dojo.arm), plant.GetVelocities(rig.context, rig.dojo.arm)
    event = rig.monitor.apply_pending(rig.simulator)
    assert event.outcome == "sliced" and rig.sliced() == {0}
    assert event.edge_angle_deg < 10.0 and event.energy_margin_j > 0.0
    assert event.relative_speed_mps == pytest.approx(6.0, abs=0.1)
    # Judged at contact: the fruit's surface meets the blade at the recorded time.
    assert abs(rig.blade_distance(ballistic(start, -6.0 * rig.edge_W, event.time_s)) - rig.radius) < 2e-4
    # The real section: the blade plane passes this far from the centre, and the cut area is its circle.
    assert event.cut_area_m2 == pytest.approx(math.pi * (rig.radius**2 - event.plane_offset_m**2), rel=1e-6)
    # The cut pays its work: the kinetic energy of the arm and the fruit drops by at least E_cut.
    assert event.kinetic_energy_before_j - event.kinetic_energy_after_j >= event.cut_energy_j * (1 - 1e-6)
    assert event.work_j >= event.cut_energy_j
    # Momentum between the fruit and the arm: what the pieces gained along the edge normal, the arm lost at
    # the contact point through its reflected mass.
    pieces = rig.piece_bodies()
    assert len(pieces) == 2
    p_pieces = sum(body.get_mass(rig.context) * rig.body_state(body)[1] for body in pieces)
    gained = p_pieces - p_fruit
    assert gained @ rig.edge_W == pytest.approx(event.impulse_n_s, rel=1e-6)
    assert np.linalg.norm(gained - (gained @ rig.edge_W) * rig.edge_W) < 0.01 * np.linalg.norm(gained)
    v_arm_after = plant.GetVelocities(rig.context, rig.dojo.arm)
    p_KC = rig.X_WK.inverse().multiply(event.point_W)
    jacobian = ninja.point_jacobian(q_arm, p_KC)[3:]
    arm_lost = event.blade_mass_kg * (jacobian @ (v_arm_after - v_arm)) @ rig.edge_W
    assert arm_lost + gained @ rig.edge_W == pytest.approx(0.0, abs=0.01 * abs(gained @ rig.edge_W))
    # The pieces lie on either side of the cut plane, with the cap's volumes, and move apart along its normal.
    coms_velocities = [rig.body_state(body) for body in pieces]
    sides = [(com - event.point_W) @ rig.normal_W for com, _ in coms_velocities]
    assert sides[0] * sides[1] < 0.0, "the pieces lie on either side of the blade plane"
    (_, v_a), (_, v_b) = coms_velocities
    assert (v_b - v_a) @ rig.normal_W * np.sign(sides[1]) > 0.5, "and move apart along its normal"
    density = rig.fruit.spec.density_kg_m3
    small = density * cap_volume_m3(rig.radius, rig.radius - event.plane_offset_m)
    assert min(event.piece_masses_kg) == pytest.approx(small, rel=0.01)
    assert sum(event.piece_masses_kg) == pytest.approx(rig.fruit.spec.mass_kg, rel=1e-9)


def test_after_a_cut_the_pieces_pass_the_blade_untouched(ninja):
    rig = StillBladeRig(ninja)
    start = rig.edge_point_W + rig.edge_W * (rig.radius + 0.01)
    rig.throw(start, -6.0 * rig.edge_W, 0.08)
    assert rig.sliced() == {0}
    rig.monitor.advance(rig.simulator, 0.2)
    assert [e.outcome for e in rig.events()] == ["sliced"], "no contact after the cut"
    query = rig.dojo.plant.get_geometry_query_input_port().Eval(rig.context)
    pieces = {rig.dojo.piece_slot_geometry[p.slot] for p in rig.pieces()}
    for pair in query.ComputePointPairPenetration():
        assert not ({pair.id_A, pair.id_B} & pieces and rig.dojo.blade_geometry in (pair.id_A, pair.id_B))
    # The blade passed between the pieces: they are beyond it, flying apart, and touchable again.
    centres = [rig.body_state(body)[0] for body in rig.piece_bodies()]
    assert (np.mean(centres, axis=0) - rig.edge_point_W) @ rig.edge_W < -0.3
    assert all(p.collidable for p in rig.pieces())


def test_the_pieces_of_a_cut_fruit_pass_through_the_other_fruit_and_each_other(ninja):
    # Reshaping a piece body drops its collision filters: a piece flying on with the fruit launched beside
    # it would knock that fruit off the path the camera tracks and the planner swings at.
    rig = StillBladeRig(ninja, fruit_text="fruit: {count: 2}")
    start = rig.edge_point_W + rig.edge_W * (rig.radius + 0.01)
    rig.throw(start, -6.0 * rig.edge_W, 0.08)
    assert rig.sliced() == {0}
    scene_graph = rig.dojo.scene_graph
    inspector = scene_graph.get_query_output_port().Eval(
        scene_graph.GetMyContextFromRoot(rig.simulator.get_context())).inspector()
    other = rig.dojo.fruits[1].geometry
    slots = rig.dojo.piece_slot_geometry
    in_play = [slots[p.slot] for p in rig.pieces() if p.in_play]
    assert len(in_play) == 2
    assert all(inspector.CollisionFiltered(other, slot) for slot in slots)
    assert all(inspector.CollisionFiltered(a, b) for a in in_play for b in slots if a != b)


def test_a_piece_is_cut_a_second_time_and_no_more_than_the_generations_allow(ninja):
    for generations, second in ((2, "sliced"), (1, "bumped")):
        rig = StillBladeRig(ninja, f"cutting: {{max_generations: {generations}}}")
        start = rig.edge_point_W + rig.edge_W * (rig.radius + 0.01) + 0.03 * rig.normal_W
        rig.throw(start, -6.0 * rig.edge_W, 0.06)
        assert [e.outcome for e in rig.events()] == ["sliced"]
        # Throw the larger piece back at the blade, edge first, its flat face across the blade's plane.
        piece = max((p for p in rig.pieces()), key=lambda p: p.shape.mass.mass_kg)
        body = rig.dojo.piece_slots[piece.slot]
        plant = rig.dojo.plant
        X = plant.EvalBodyPoseInWorld(rig.context, body)
        shift = rig.edge_point_W + rig.edge_W * (piece.shape.bounding_radius_m + 0.01) - X.translation()
        plant.SetFreeBodyPose(rig.context, body, type(X)(X.rotation(), X.translation() + shift))
        from pydrake.multibody.math import SpatialVelocity
        plant.SetFreeBodySpatialVelocity(rig.context, body, SpatialVelocity(np.zeros(3), -6.0 * rig.edge_W))
        rig.monitor.advance(rig.simulator, 0.12)
        events = [e for e in rig.events() if e.piece_id == piece.piece_id]
        assert events and events[0].outcome == second, events[0].reason
        assert events[0].generation == 1
        if second == "sliced":
            assert {p.piece_id for p in rig.pieces()} == {1, 2, 2 * piece.piece_id + 1, 2 * piece.piece_id + 2}
            assert sum(p.in_play for p in rig.pieces()) == 3
            assert events[0].cut_area_m2 < math.pi * rig.radius**2, "the piece's own, smaller section"
        else:
            assert "last generation" in events[0].reason


def test_tougher_fruit_needs_a_faster_blade(ninja):
    """The energy model's threshold moves with the toughness: the same 6 m/s throw bumps a potato-like fruit."""
    rig = StillBladeRig(ninja, "cutting: {fracture_toughness_j_m2: 1300.0, work_factor: 2.0}")
    start = rig.edge_point_W + rig.edge_W * (rig.radius + 0.01)
    rig.throw(start, -6.0 * rig.edge_W, 0.08)
    assert rig.events() and rig.events()[0].outcome == "bumped"
    requirement = cut_requirement(rig.scenario.object_spec(0), rig.scenario.cutting)
    assert requirement.cut_energy_j == pytest.approx(2.0 * 1300.0 * math.pi * rig.radius**2, rel=1e-9)


def test_a_rind_adds_to_the_cut(ninja):
    scenario = oracle_scenario("fruit: {kind: orange}")
    spec = scenario.object_spec(0)
    requirement = cut_requirement(spec, scenario.cutting)
    r, t = spec.radius_m, spec.rind_thickness_m
    flesh = spec.flesh_toughness_j_m2 * math.pi * (r - t) ** 2
    rind = spec.rind_toughness_j_m2 * math.pi * (r**2 - (r - t) ** 2)
    assert requirement.cut_energy_j == pytest.approx(scenario.cutting.work_factor * (flesh + rind), rel=1e-9)
    assert rind > 0.0


def test_under_the_any_touch_rule_a_slow_touch_or_a_slap_splits(ninja):
    for start_point, direction, speed in (("edge", "edge", 0.6), ("flat", "normal", 1.0)):
        rig = StillBladeRig(ninja, "cutting: {rule: any-touch}")
        point = rig.edge_point_W if start_point == "edge" else rig.flat_point_W
        axis = rig.edge_W if direction == "edge" else rig.normal_W
        rig.throw(point + axis * (rig.radius + 0.01), -speed * axis, 0.1)
        assert rig.events()[0].outcome == "sliced" and rig.events()[0].cut_energy_j == 0.0
        assert len(rig.piece_bodies()) == 2


def test_cut_requirements_give_every_kind_its_middle_cut_and_the_scenario_its_default():
    """What the planner is told a cut needs: per catalogue kind, the energy of a cut through the middle
    (work factor × (flesh toughness × flesh area + rind toughness × rind ring)), the kind's mass and the
    edge-angle limit; the default is the scenario's ``fruit.kind``, and the scenario's overrides apply."""
    from fruitninja.catalogue import fruit_kind_names
    from fruitninja.cutting import cut_requirements
    from tests.conftest import oracle_scenario

    scenario = oracle_scenario("fruit: {kind: apple}, cutting: {work_factor: 2.0, max_edge_angle_deg: 30}")
    requirements = cut_requirements(scenario)
    assert set(requirements.by_kind) == set(fruit_kind_names())
    assert requirements.default is requirements.by_kind["apple"]
    energies = set()
    for name in fruit_kind_names():
        spec = scenario.object_spec(0, name)
        inner = max(spec.radius_m - spec.rind_thickness_m, 0.0)
        expected = 2.0 * (spec.flesh_toughness_j_m2 * math.pi * inner**2
                          + spec.rind_toughness_j_m2 * math.pi * (spec.radius_m**2 - inner**2))
        requirement = requirements.by_kind[name]
        assert requirement.cut_energy_j == pytest.approx(expected, rel=2e-3), name
        assert requirement.fruit_mass_kg == pytest.approx(spec.mass_kg), name
        assert requirement.max_edge_angle_deg == 30.0
        energies.add(round(requirement.cut_energy_j, 6))
    assert len(energies) == len(fruit_kind_names()), "each kind has its own requirement"
    tougher = cut_requirements(oracle_scenario("fruit: {kind: apple}, cutting: {fracture_toughness_j_m2: 900}"))
    assert tougher.default.cut_energy_j > requirements.default.cut_energy_j / 2.0 * 1.5


def test_the_pieces_leave_apart_and_spinning_as_configured_and_the_cut_costs_exactly_its_energy(ninja):
    """A fast cut has energy to spare: the pieces then leave at the configured speeds, 2·separation apart
    along the blade plane's normal and 2·spin relative spin about the axis across the plane's normal and
    the edge, and all the kinetic energy lost is the cut's (the separation is paid from the work taken)."""
    separation, spin = 0.7, 5.0
    rig = StillBladeRig(ninja, f"cutting: {{separation_speed_mps: {separation}, spin_radps: {spin}}}")
    start = rig.edge_point_W + rig.edge_W * (rig.radius + 0.01) + 0.02 * rig.normal_W
    set_fruit_state(rig.dojo.plant, rig.context, rig.fruit, start, -8.0 * rig.edge_W)
    rig.simulator.Initialize()
    assert rig.monitor.advance_to_contact(rig.simulator, 0.12)
    plant = rig.dojo.plant
    before = plant.CalcKineticEnergy(rig.context)
    fruit_energy = 0.5 * rig.fruit.spec.mass_kg * float(rig.body_state(rig.fruit.body)[1] @ rig.body_state(
        rig.fruit.body)[1])
    event = rig.monitor.apply_pending(rig.simulator)
    assert event.outcome == "sliced" and event.energy_margin_j > 1.0, "energy to spare"
    # The cut fruit's body flies on unseen with its energy; the arm and the pieces lost exactly E_cut.
    lost = before - (plant.CalcKineticEnergy(rig.context) - fruit_energy)
    assert lost == pytest.approx(event.cut_energy_j, rel=1e-3)
    assert event.kinetic_energy_before_j - event.kinetic_energy_after_j == pytest.approx(lost, rel=1e-3)
    pieces = [p for p in rig.pieces() if p.in_play]
    bodies = [rig.dojo.piece_slots[p.slot] for p in pieces]
    (com_a, v_a), (com_b, v_b) = (rig.body_state(b) for b in bodies)
    outward = np.sign((com_b - com_a) @ rig.normal_W)
    assert (v_b - v_a) @ rig.normal_W * outward == pytest.approx(2.0 * separation, rel=1e-3)
    # No other relative motion of the centres: only the parent's motion, the impulse and the push.
    relative = v_b - v_a
    assert np.linalg.norm(relative - (relative @ rig.normal_W) * rig.normal_W) < 1e-3
    axis = np.cross(rig.normal_W, rig.edge_W)
    axis = axis / np.linalg.norm(axis)
    w_a, w_b = (plant.EvalBodySpatialVelocityInWorld(rig.context, b).rotational() for b in bodies)
    assert abs((w_b - w_a) @ axis) == pytest.approx(2.0 * spin, rel=0.1)
    assert np.linalg.norm(w_a) > 0.5 * spin * min(p.shape.mass.mass_kg for p in pieces) / rig.fruit.spec.mass_kg
    # The spin is a torque pair: the pieces' angular momentum about their common centre stays the parent's
    # (none: the fruit was thrown without spin).
    masses = [b.get_mass(rig.context) for b in bodies]
    centre = (masses[0] * com_a + masses[1] * com_b) / sum(masses)
    momentum = np.zeros(3)
    for body, mass, com, velocity in zip(bodies, masses, (com_a, com_b), (v_a, v_b), strict=True):
        X = plant.EvalBodyPoseInWorld(rig.context, body)
        w = plant.EvalBodySpatialVelocityInWorld(rig.context, body).rotational()
        inertia = body.CalcSpatialInertiaInBodyFrame(rig.context).Shift(
            body.CalcCenterOfMassInBodyFrame(rig.context)).CalcRotationalInertia().CopyToFullMatrix3()
        R = X.rotation().matrix()
        momentum += R @ inertia @ R.T @ w + mass * np.cross(com - centre, velocity)
    parent_linear = sum(m * v for m, v in zip(masses, (v_a, v_b), strict=True))
    assert np.linalg.norm(momentum - np.cross(np.zeros(3), parent_linear)) < 1e-3 * sum(masses) * 8.0 * rig.radius


def test_too_thin_a_slice_is_a_bump_naming_its_mass(ninja, monkeypatch):
    """A blade meeting the fruit near its side cuts off a cap of a few percent of it (here 39 g of 1.41 kg);
    with the least piece raised to 5% of the fruit that is too thin a slice: a bump that names the mass."""
    import fruitninja.cutting
    monkeypatch.setattr(fruitninja.cutting, "MIN_PIECE_MASS_FRACTION", 0.05)
    rig = StillBladeRig(ninja)
    start = rig.edge_point_W + rig.edge_W * (rig.radius + 0.01) + 0.97 * rig.radius * rig.normal_W
    rig.throw(start, -8.0 * rig.edge_W, 0.06)
    events = rig.events()
    assert events and not rig.sliced() and not rig.pieces()
    event = events[0]
    assert event.outcome == "bumped" and event.reason.startswith("too thin a slice to cut off ("), event.reason
    grams = float(event.reason.split("(")[1].split(" g")[0])
    assert 20.0 < grams < 1000 * 0.05 * rig.fruit.spec.mass_kg


def test_piece_ids_count_their_generations():
    """Piece ids number a binary tree: 0 the fruit, 1–2 its halves, 3–6 theirs."""
    from fruitninja.cutting import piece_generation
    assert [piece_generation(i) for i in range(8)] == [0, 1, 1, 2, 2, 2, 2, 3]


def test_the_cut_log_is_named_for_the_diagram_s_readers():
    builder = DiagramBuilder()
    log = add_cut_log(builder)
    assert log.get_name() == "cut_log"
    assert log.GetOutputPort("cut_events") is not None


@pytest.mark.parametrize("spin", [40.0, -40.0])
def test_the_fruit_s_spin_counts_in_the_relative_velocity_at_the_contact(ninja, spin):
    """Thrown at 6 m/s onto the edge and spinning at 40 rad/s about the blade's normal, the fruit's surface
    at the contact moves 3 m/s along the blade: the relative velocity meets the edge 26.6° off its normal."""
    from pydrake.multibody.math import SpatialVelocity
    rig = StillBladeRig(ninja)
    start = rig.edge_point_W + rig.edge_W * (rig.radius + 0.01)
    set_fruit_state(rig.dojo.plant, rig.context, rig.fruit, start, -6.0 * rig.edge_W)
    rig.dojo.plant.SetFreeBodySpatialVelocity(rig.context, rig.fruit.body,
                                              SpatialVelocity(spin * rig.normal_W, -6.0 * rig.edge_W))
    rig.simulator.Initialize()
    assert rig.monitor.advance_to_contact(rig.simulator, 0.05)
    event = rig.monitor.apply_pending(rig.simulator)
    surface = spin * rig.radius
    assert event.edge_angle_deg == pytest.approx(math.degrees(math.atan2(abs(surface), 6.0)), abs=1.5)
    assert event.relative_speed_mps == pytest.approx(math.hypot(6.0, surface), rel=0.03)
    assert event.normal_speed_mps == pytest.approx(6.0, rel=0.03)


def test_a_cut_with_little_energy_to_spare_pushes_the_pieces_apart_only_with_what_is_left(ninja):
    """Just fast enough: the cut takes E_cut, and the pieces get only the few tenths of a joule left over,
    so they part slower than the configured 2·separation; the kinetic energy lost is still exactly E_cut."""
    separation = 0.6
    probe = StillBladeRig(ninja, f"cutting: {{separation_speed_mps: {separation}, spin_radps: 0.0}}")
    start = probe.edge_point_W + probe.edge_W * (probe.radius + 0.01)
    probe.throw(start, -6.0 * probe.edge_W, 0.05)
    (first,) = [e for e in probe.events() if e.outcome == "sliced"]
    mu = first.blade_mass_kg * probe.fruit.spec.mass_kg / (first.blade_mass_kg + probe.fruit.spec.mass_kg)
    speed = math.sqrt(2.0 * 1.03 * first.cut_energy_j / mu)  # 3% more than the cut takes
    rig = StillBladeRig(ninja, f"cutting: {{separation_speed_mps: {separation}, spin_radps: 0.0}}")
    set_fruit_state(rig.dojo.plant, rig.context, rig.fruit, start, -speed * rig.edge_W)
    rig.simulator.Initialize()
    assert rig.monitor.advance_to_contact(rig.simulator, 0.12)
    plant = rig.dojo.plant
    before = plant.CalcKineticEnergy(rig.context)
    v_fruit = rig.body_state(rig.fruit.body)[1]
    fruit_energy = 0.5 * rig.fruit.spec.mass_kg * float(v_fruit @ v_fruit)
    event = rig.monitor.apply_pending(rig.simulator)
    assert event.outcome == "sliced" and 0.0 < event.energy_margin_j < 0.1 * event.cut_energy_j
    available = 0.5 * mu * event.normal_speed_mps**2
    assert event.work_j == pytest.approx(available, rel=1e-3), "all the relative motion's energy is taken"
    lost = before - (plant.CalcKineticEnergy(rig.context) - fruit_energy)
    assert lost == pytest.approx(event.cut_energy_j, rel=2e-3)
    bodies = rig.piece_bodies()
    (com_a, v_a), (com_b, v_b) = (rig.body_state(b) for b in bodies)
    parting = abs((v_b - v_a) @ rig.normal_W)
    assert 0.05 < parting < 2.0 * separation * 0.95
    # What parts them is what was left: ½·μ_pieces·(parting speed)² = available − E_cut.
    m_a, m_b = (b.get_mass(rig.context) for b in bodies)
    left = 0.5 * (m_a * m_b / (m_a + m_b)) * parting**2
    assert left == pytest.approx(available - event.cut_energy_j, rel=0.02)


def test_when_piece_bodies_run_short_a_cut_piece_gives_its_own_body_and_then_the_lowest_piece_s(ninja, monkeypatch):
    """With three piece bodies: the fruit's two halves take two; cutting one half again needs two more, the
    free one and the body of the half being cut (it leaves the simulation), so its sibling stays in play.
    Cutting a third time, with no body free, retires the lowest piece in play for it."""
    import fruitninja.world
    monkeypatch.setattr(fruitninja.world, "PIECE_SLOT_LIMIT", 3)
    from pydrake.multibody.math import SpatialVelocity
    rig = StillBladeRig(ninja, "cutting: {max_generations: 3}")
    assert len(rig.dojo.piece_slots) == 3
    start = rig.edge_point_W + rig.edge_W * (rig.radius + 0.01) + 0.03 * rig.normal_W
    rig.throw(start, -6.0 * rig.edge_W, 0.06)
    plant = rig.dojo.plant

    def throw_back(piece, height_m):
        body = rig.dojo.piece_slots[piece.slot]
        X = plant.EvalBodyPoseInWorld(rig.context, body)
        shift = rig.edge_point_W + rig.edge_W * (piece.shape.bounding_radius_m + 0.01) - X.translation()
        plant.SetFreeBodyPose(rig.context, body, type(X)(X.rotation(), X.translation() + shift))
        plant.SetFreeBodySpatialVelocity(rig.context, body, SpatialVelocity(np.zeros(3), -6.0 * rig.edge_W))
        for other in rig.pieces():
            if other.in_play and other is not piece:  # out of the way, at a known height
                other_body = rig.dojo.piece_slots[other.slot]
                Y = plant.EvalBodyPoseInWorld(rig.context, other_body)
                plant.SetFreeBodyPose(rig.context, other_body, type(Y)(Y.rotation(), np.array([3.0, 3.0, height_m])))
                plant.SetFreeBodySpatialVelocity(rig.context, other_body, SpatialVelocity(np.zeros(3), np.zeros(3)))
                height_m += 1.0
        rig.monitor.advance(rig.simulator, rig.simulator.get_context().get_time() + 0.06)

    halves = [p for p in rig.pieces() if p.in_play]
    big = max(halves, key=lambda p: p.shape.mass.mass_kg)
    sibling = next(p for p in halves if p is not big)
    throw_back(big, 1.0)
    sliced = [e for e in rig.events() if e.outcome == "sliced"]
    assert [e.piece_id for e in sliced] == [0, big.piece_id]
    in_play = {p.piece_id for p in rig.pieces() if p.in_play}
    assert in_play == {sibling.piece_id, 2 * big.piece_id + 1, 2 * big.piece_id + 2}, "the sibling stays in play"
    assert len({p.slot for p in rig.pieces() if p.in_play}) == 3
    # No body free now: cutting a quarter retires the lowest piece in play that is not being cut.
    quarter = max((p for p in rig.pieces() if p.in_play and p.generation == 2), key=lambda p: p.shape.mass.mass_kg)
    throw_back(quarter, 1.0)
    events = [e for e in rig.events() if e.piece_id == quarter.piece_id]
    assert events and events[0].outcome == "sliced", events
    pieces = rig.pieces()
    in_play = [p for p in pieces if p.in_play]
    assert len(in_play) == 3 and len({p.slot for p in in_play}) == 3
    assert {2 * quarter.piece_id + 1, 2 * quarter.piece_id + 2} <= {p.piece_id for p in in_play}
    retired = [p for p in pieces if not p.in_play and p.piece_id not in (0, big.piece_id, quarter.piece_id)]
    assert len(retired) == 1, "one piece gave its body"


@pytest.mark.parametrize("wrist_speed", [2.0, -2.0])
def test_a_turning_blade_meets_the_fruit_with_its_point_s_own_velocity(ninja, wrist_speed):
    """The blade turning about the wrist (joint 6 at ±2 rad/s) moves its points at different speeds: the
    contact is judged with the velocity of the blade point that meets the fruit, as the arm's Jacobian
    gives it (not the katana origin's, nor the rotation's sign flipped)."""
    rig = StillBladeRig(ninja)
    start = rig.edge_point_W + rig.edge_W * (rig.radius + 0.004)
    set_fruit_state(rig.dojo.plant, rig.context, rig.fruit, start, -3.0 * rig.edge_W)
    qdot = np.zeros(7)
    qdot[5] = wrist_speed
    rig.dojo.plant.SetVelocities(rig.context, rig.dojo.arm, qdot)
    rig.simulator.Initialize()
    assert rig.monitor.advance_to_contact(rig.simulator, 0.05)
    plant = rig.dojo.plant
    q, v = plant.GetPositions(rig.context, rig.dojo.arm), plant.GetVelocities(rig.context, rig.dojo.arm)
    assert abs(v[5]) > 0.5, "the wrist still turns at the contact"
    event = rig.monitor.apply_pending(rig.simulator)
    X_WK = ninja.katana_pose(q)
    p_KC = X_WK.inverse().multiply(event.point_W)
    p_KC[0] = ninja.blade.edge_x  # the edge point the fruit meets
    v_point = ninja.point_jacobian(q, p_KC)[3:] @ v
    edge_W = X_WK.rotation().matrix()[:, 0]
    assert event.blade_normal_speed_mps == pytest.approx(float(v_point @ edge_W), abs=0.05)
    v_origin = ninja.point_jacobian(q, np.zeros(3))[3:] @ v
    assert abs(float((v_point - v_origin) @ edge_W)) > 0.2, "the turn matters at the point (else this tests nothing)"


def test_a_piece_spinning_fast_in_free_flight_keeps_its_spin(ninja):
    """The discrete plant takes a free body's gyroscopic term (ω × Iω) explicitly: a cap flying with its own
    unequal inertia, spun at 300 rad/s off its axis, spins faster and faster (within a second the plant's
    state is NaN, as in a `bombs` episode where a cap knocked by the blade went on spinning faster). With the
    isotropic inertia of the same trace that pieces fly with (``tumbling_mass``), its spin stays what it was."""
    from pydrake.math import RigidTransform
    from pydrake.multibody.math import SpatialVelocity

    from fruitninja.cutting import tumbling_mass
    from fruitninja.world import set_mass_properties

    cap = cap_mass_properties(0.075, 0.04, 600.0)
    tumbling = tumbling_mass(cap)
    assert tumbling.mass_kg == cap.mass_kg and np.allclose(tumbling.com, cap.com)
    assert np.trace(tumbling.inertia) == pytest.approx(np.trace(cap.inertia))
    assert np.allclose(tumbling.inertia, tumbling.inertia[0, 0] * np.eye(3))
    w0 = 300.0 * np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)

    def spin_after(mass, duration_s: float) -> float:
        rig = StillBladeRig(ninja)
        body = rig.dojo.piece_slots[0]
        set_mass_properties(rig.dojo.plant, rig.context, body, mass)
        rig.dojo.plant.SetFreeBodyPose(rig.context, body, RigidTransform([0.0, 5.0, 10.0]))
        rig.dojo.plant.SetFreeBodySpatialVelocity(rig.context, body, SpatialVelocity(w0, np.zeros(3)))
        rig.simulator.Initialize()
        rig.monitor.advance(rig.simulator, duration_s)
        return float(np.linalg.norm(rig.dojo.plant.EvalBodySpatialVelocityInWorld(rig.context, body).rotational()))

    assert spin_after(cap, 0.1) > 1.05 * 300.0, "the instability the isotropic inertia avoids"
    assert spin_after(tumbling, 1.0) == pytest.approx(300.0, rel=1e-9)
