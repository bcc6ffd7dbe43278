"""Model files of the fruitninja scene: an offline KUKA LBR iiwa 7, the katana, the launched objects.

Everything here works without network access; the files live beside this module and are found through
:func:`models_dir`. Units are SI throughout: metres, kilograms, radians, seconds, newton metres.

Frames used below:

* ``W``: the world frame (the iiwa base ``iiwa_link_0`` is welded to it at the origin, z up).
* ``iiwa_link_i``: the iiwa link frames, as in the KUKA/Drake convention (see ``iiwa7.sdf``); at
  q = 0 the arm stands straight up along +z of the base.
* ``iiwa_flange``: a frame on ``iiwa_link_7``, 0.0455 m along its +z (0.126 m above the joint 6
  axis): the centre of the flange face.
* ``K``: the katana frame (body frame of link ``katana`` in ``katana.sdf``). The blade lies in K's x-y
  plane, runs from y = +0.10 down to the tip at y = -0.65, its cutting edge faces +x_K, and its face
  normal is z_K.
* ``body``: the body frame of a launched object (fruit or bomb), at its sphere's centre.

Typical use::

    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=1e-3)
    arm, katana = add_arm_and_katana(plant)
    parser = Parser(plant)
    parser.AddModelsFromString(object_sdf("apple", 0.0375, 0.18, (0.85, 0.1, 0.1, 1.0)), "sdf")
    plant.Finalize()
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np
from pydrake.geometry import AddContactMaterial, ProximityProperties
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import JointActuatorIndex, ModelInstanceIndex

__all__ = [
    "EDGE_UP_Q",
    "HOME_Q",
    "REST_POSES",
    "IIWA7_JOINT_NAMES",
    "IIWA7_POSITION_LIMITS",
    "IIWA7_TORQUE_LIMITS",
    "IIWA7_VELOCITY_LIMITS",
    "KATANA_BLADE",
    "KATANA_MASS_KG",
    "OFFICIAL_IIWA7_URL",
    "PACKAGE_NAME",
    "X_LINK7_KATANA",
    "KatanaBlade",
    "add_arm_and_katana",
    "add_package",
    "ARM_LIMITS",
    "ArmLimits",
    "arm_limits",
    "fruit_proximity_properties",
    "object_sdf",
    "iiwa7_sdf_path",
    "katana_composite_inertia",
    "katana_sdf_path",
    "home_katana_origin_W",
    "models_dir",
    "MAX_BLADE_REACH_M",
    "SHOULDER_W",
]

#: Name under which :func:`add_package` registers :func:`models_dir` in a Drake ``PackageMap``.
PACKAGE_NAME = "fruitninja_models"

#: The official Drake model, fetched from the internet on first use (only for ``official=True``).
OFFICIAL_IIWA7_URL = "package://drake_models/iiwa_description/sdf/iiwa7_no_collision.sdf"


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


#: Joint names of the arm, base to flange.
IIWA7_JOINT_NAMES: tuple[str, ...] = tuple(f"iiwa_joint_{i}" for i in range(1, 8))

_POS_LIMIT = [2.96706, 2.0944, 2.96706, 2.0944, 2.96706, 2.0944, 3.05433]

#: Joint position limits [rad], shape (2, 7): row 0 lower, row 1 upper (``lower, upper = ...``).
IIWA7_POSITION_LIMITS: np.ndarray = _frozen([[-x for x in _POS_LIMIT], _POS_LIMIT])

#: Joint speed limits [rad/s] (symmetric), iiwa 7 R800 (not Drake's iiwa 14 figures).
IIWA7_VELOCITY_LIMITS: np.ndarray = _frozen([1.71, 1.71, 1.75, 2.27, 2.44, 3.14, 3.14])

#: Joint torque limits [N m] (symmetric).
IIWA7_TORQUE_LIMITS: np.ndarray = _frozen([176, 176, 110, 110, 110, 40, 40])

#: Joint speed [rad/s] of every joint in Drake's older iiwa model files, which the paper's notebook used.
PAPER_MODEL_VELOCITY_LIMIT = 10.0


@dataclasses.dataclass(frozen=True)
class ArmLimits:
    """The joint limits an episode holds the arm to: planners plan within them, the controller clips its
    torques at them, and the episode's limit check counts samples beyond them.

    ``position`` [rad] has shape (2, 7) (row 0 lower, row 1 upper); ``velocity`` [rad/s] and ``torque``
    [N m] are symmetric, shape (7,); an infinite torque limit means the torque is not limited.
    """

    name: str
    description: str
    position: np.ndarray
    velocity: np.ndarray
    torque: np.ndarray


#: The limit sets a scenario can choose (``sim.arm_limits``).
ARM_LIMITS: dict[str, ArmLimits] = {
    "iiwa7": ArmLimits(
        "iiwa7", "the KUKA LBR iiwa 7 R800's published limits (iiwa7.md)",
        IIWA7_POSITION_LIMITS, IIWA7_VELOCITY_LIMITS, IIWA7_TORQUE_LIMITS),
    "paper": ArmLimits(
        "paper", "the paper's conditions: 10 rad/s on every joint (Drake's older iiwa model files), "
                 "torques not limited; the iiwa 7's position limits",
        IIWA7_POSITION_LIMITS, _frozen([PAPER_MODEL_VELOCITY_LIMIT] * 7), _frozen([math.inf] * 7)),
}


def arm_limits(name: str = "iiwa7") -> ArmLimits:
    """The limit set ``name`` (a key of :data:`ARM_LIMITS`); raises ``KeyError`` naming the choices."""
    if name not in ARM_LIMITS:
        raise KeyError(f"arm limits {name!r} are not one of {', '.join(ARM_LIMITS)}")
    return ARM_LIMITS[name]


#: Home configuration used by the paper [rad].
HOME_Q: np.ndarray = _frozen([0.0, 0.1, 0.0, -1.2, 0.0, 1.6, 0.0])

#: The katana held where :data:`HOME_Q` holds it, along the same line, its edge turned up (home's faces
#: down) [rad]: the pose a cut of a falling fruit is nearest to (found by inverse kinematics from home).
EDGE_UP_Q: np.ndarray = _frozen([-0.946, 0.776, 1.492, -1.627, 2.212, 1.867, -0.638])

#: Resting poses our planners may keep (``planner.rest_pose``), by name.
REST_POSES: dict[str, np.ndarray] = {"home": HOME_Q, "edge-up": EDGE_UP_Q}

#: Position [m, W] of the joint 2 axis (the shoulder), 0.34 m above the base.
SHOULDER_W: tuple[float, float, float] = (0.0, 0.0, 0.34)

#: Distance [m] from the shoulder beyond which no part of the blade can be. Shoulder to flange is
#: 0.926 m when stretched; the blade's far end is about 0.84 m from the flange axis (0.34 m weld offset
#: plus 0.65 m of blade minus the grip): targets farther than this are out of reach.
MAX_BLADE_REACH_M = 1.75

#: Pose of the katana frame K in the ``iiwa_link_7`` frame: p = (-0.34, 0, 0.05) m,
#: rotation RollPitchYaw(0, -pi/2, -pi/2). With it x_K = z_7, y_K = x_7, z_K = y_7, and the katana mount's
#: end point (-0.05, 0.34, 0)_K lands on the link 7 frame origin (the flange axis).
X_LINK7_KATANA: RigidTransform = RigidTransform(
    RollPitchYaw(0.0, -math.pi / 2, -math.pi / 2), [-0.34, 0.0, 0.05]
)


@dataclasses.dataclass(frozen=True)
class KatanaBlade:
    """Geometry of the katana blade box, expressed in the katana frame K (metres).

    The blade spans x in [-width/2, width/2], y in [y_min, y_max], z in [-thickness/2, thickness/2].
    """

    length: float = 0.75
    width: float = 0.035
    thickness: float = 0.004
    y_min: float = -0.65  # the tip
    y_max: float = 0.10  # the guard end
    edge_dir_K: tuple[float, float, float] = (1.0, 0.0, 0.0)  # the cutting edge faces +x_K
    normal_K: tuple[float, float, float] = (0.0, 0.0, 1.0)  # normal of the blade plane
    tip_dir_K: tuple[float, float, float] = (0.0, -1.0, 0.0)  # long axis, guard -> tip

    @property
    def edge_x(self) -> float:
        """x coordinate [m] of the cutting edge face in K."""
        return 0.5 * self.width

    @property
    def centre_K(self) -> tuple[float, float, float]:
        """Centre [m] of the blade box in K."""
        return (0.0, 0.5 * (self.y_min + self.y_max), 0.0)


#: The katana blade as modelled in ``katana.sdf``.
KATANA_BLADE = KatanaBlade()

#: Total katana mass [kg].
KATANA_MASS_KG = 1.0


def models_dir() -> Path:
    """Absolute path of the folder holding the model files (``iiwa7.sdf``, ``katana.sdf``, ...)."""
    return Path(__file__).resolve().parent


def iiwa7_sdf_path() -> Path:
    """Path of the offline iiwa 7 model ``iiwa7.sdf`` (model "iiwa7", base ``iiwa_link_0`` not welded)."""
    return models_dir() / "iiwa7.sdf"


def katana_sdf_path() -> Path:
    """Path of ``katana.sdf`` (model "katana", one link "katana" whose body frame is K)."""
    return models_dir() / "katana.sdf"


@functools.cache
def _model_text(path: Path) -> str:
    """The text of a model file shipped with the package (read once: parsing from a file path makes Drake
    look for package manifests around it, about 30 ms a file, every time; from its text, 1.5 ms)."""
    return path.read_text()


def add_package(parser: Parser) -> None:
    """Register :func:`models_dir` as package ``fruitninja_models`` in ``parser.package_map()``.

    Afterwards ``package://fruitninja_models/hemisphere.obj`` resolves. Calling it again is a no-op;
    a registration of the same name pointing elsewhere raises ``ValueError``.
    """
    package_map = parser.package_map()
    if package_map.Contains(PACKAGE_NAME):
        existing = Path(package_map.GetPath(PACKAGE_NAME)).resolve()
        if existing != models_dir():
            raise ValueError(
                f"package {PACKAGE_NAME!r} is already registered at {existing}, not {models_dir()}"
            )
        return
    package_map.Add(PACKAGE_NAME, str(models_dir()))


# --- katana mass properties --------------------------------------------------------------------------
# (mass kg, centre in K, shape) of each part; see katana.sdf for the geometry.
_KATANA_PARTS: tuple[tuple[str, float, tuple[float, float, float], tuple], ...] = (
    ("blade", 0.60, (0.0, -0.275, 0.0), ("box", (0.035, 0.75, 0.004))),
    ("guard", 0.10, (0.0, 0.105, 0.0), ("cylinder", 0.035, 0.01, 1)),  # radius, length, axis index (y)
    ("handle", 0.25, (0.0, 0.25, 0.0), ("cylinder", 0.015, 0.28, 1)),
    ("mount", 0.05, (-0.025, 0.34, 0.0), ("cylinder", 0.03, 0.05, 0)),  # along x
)


def _solid_inertia(mass: float, shape: tuple) -> np.ndarray:
    """Rotational inertia [kg m^2] of a uniform box or cylinder about its own centre, K axes."""
    if shape[0] == "box":
        a, b, c = shape[1]
        return mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    _, r, h, axis = shape
    i_axial = 0.5 * mass * r * r
    i_trans = mass * (3.0 * r * r + h * h) / 12.0
    d = np.full(3, i_trans)
    d[axis] = i_axial
    return np.diag(d)


def katana_composite_inertia() -> tuple[float, np.ndarray, np.ndarray]:
    """Composite mass properties of the katana: ``(mass kg, p_KScm_K m, I_Scm_K kg m^2)``.

    The parts (blade 0.6 kg box, guard 0.1 kg disc, handle 0.25 kg and mount 0.05 kg cylinders) are
    treated as uniform solids; each part's inertia about its own centre is shifted to the composite
    centre of mass with the parallel-axis theorem, I += m (|d|^2 E - d d^T). ``katana.sdf`` carries these
    numbers (the tests check that they agree).
    """
    masses = np.array([p[1] for p in _KATANA_PARTS])
    centres = np.array([p[2] for p in _KATANA_PARTS])
    mass = float(masses.sum())
    com = masses @ centres / mass
    inertia = np.zeros((3, 3))
    for _, m, c, shape in _KATANA_PARTS:
        d = np.asarray(c) - com
        inertia += _solid_inertia(m, shape) + m * (d @ d * np.eye(3) - np.outer(d, d))
    return mass, com, inertia


# --- fruit and bombs -----------------------------------------------------------------------------
#: Contact properties of every fruit, piece and bomb surface: point-contact stiffness (N/m), Hunt-Crossley
#: dissipation (s/m) and Coulomb friction (the blade: 1e7 N/m, same dissipation and friction).
FRUIT_POINT_CONTACT_STIFFNESS = 1e6
FRUIT_HUNT_CROSSLEY_DISSIPATION = 0.5
FRUIT_FRICTION = 0.3

_PROXIMITY = f"""<drake:proximity_properties>
          <drake:point_contact_stiffness>{FRUIT_POINT_CONTACT_STIFFNESS:g}</drake:point_contact_stiffness>
          <drake:hunt_crossley_dissipation>{FRUIT_HUNT_CROSSLEY_DISSIPATION:g}</drake:hunt_crossley_dissipation>
          <drake:mu_dynamic>{FRUIT_FRICTION:g}</drake:mu_dynamic>
          <drake:mu_static>{FRUIT_FRICTION:g}</drake:mu_static>
        </drake:proximity_properties>"""


def fruit_proximity_properties() -> ProximityProperties:
    """The proximity properties of a fruit surface (as :func:`object_sdf` declares them), for geometry
    registered in a running simulation (the pieces of a cut fruit)."""
    properties = ProximityProperties()
    AddContactMaterial(FRUIT_HUNT_CROSSLEY_DISSIPATION, FRUIT_POINT_CONTACT_STIFFNESS,
                       CoulombFriction(FRUIT_FRICTION, FRUIT_FRICTION), properties)
    return properties


def _rgba_text(rgba: tuple[float, float, float, float], what: str) -> str:
    values = [float(v) for v in rgba]
    if len(values) != 4 or not all(0.0 <= v <= 1.0 for v in values):
        raise ValueError(f"{what} must be 4 numbers in [0, 1], got {rgba!r}")
    return " ".join(f"{v:.6g}" for v in values)


def object_sdf(
    model_name: str,
    radius_m: float,
    mass_kg: float,
    rgba: tuple[float, float, float, float],
    *,
    fuse: bool = False,
) -> str:
    """SDFormat text of one launched object: a solid sphere of radius ``radius_m`` [m] and ``mass_kg`` [kg].

    The model has one link named ``body``; its body frame is at the sphere's centre. Visual: a sphere in
    ``rgba`` (the skin); collision: the same sphere, named ``body_collision``, with point-contact stiffness
    1e6 N/m (the blade: 1e7), Hunt-Crossley dissipation 0.5 s/m and friction 0.3. Inertia: a solid sphere,
    I = 2/5 m r^2 about every axis.

    With ``fuse`` (a bomb) a short cord and a glowing tip stand on top of the sphere (+z; visual only: they
    carry no mass and never collide).
    """
    r = float(radius_m)
    m = float(mass_kg)
    if not (math.isfinite(r) and r > 0.0):
        raise ValueError(f"radius_m must be positive, got {radius_m!r}")
    if not (math.isfinite(m) and m > 0.0):
        raise ValueError(f"mass_kg must be positive, got {mass_kg!r}")
    if not model_name or any(c in model_name for c in "<>&\"'") or model_name.startswith("__"):
        raise ValueError(f"invalid model name {model_name!r}")
    skin = _rgba_text(rgba, "rgba")
    inertia = 2.0 / 5.0 * m * r * r
    return f"""<?xml version="1.0"?>
<sdf version="1.9" xmlns:drake="http://drake.mit.edu">
  <model name="{escape(model_name)}">
    <link name="body">
      <inertial>
        <mass>{m:.9g}</mass>
        <inertia>
          <ixx>{inertia:.9g}</ixx><ixy>0</ixy><ixz>0</ixz>
          <iyy>{inertia:.9g}</iyy><iyz>0</iyz>
          <izz>{inertia:.9g}</izz>
        </inertia>
      </inertial>
      <visual name="skin">
        <geometry><sphere><radius>{r:.9g}</radius></sphere></geometry>
        <material><diffuse>{skin}</diffuse></material>
      </visual>
{_fuse_visuals(r) if fuse else ""}      <collision name="body_collision">
        <geometry><sphere><radius>{r:.9g}</radius></sphere></geometry>
        {_PROXIMITY}
      </collision>
    </link>
  </model>
</sdf>
"""


def _fuse_visuals(radius_m: float) -> str:
    """SDFormat visuals of a bomb's fuse: a cord of 0.4 r and a spark on its end, on top of the sphere."""
    cord = 0.4 * radius_m
    return f"""      <visual name="fuse">
        <pose>0 0 {radius_m + 0.5 * cord:.9g} 0 0 0</pose>
        <geometry><cylinder><radius>{0.06 * radius_m:.9g}</radius><length>{cord:.9g}</length></cylinder></geometry>
        <material><diffuse>0.55 0.45 0.3 1</diffuse></material>
      </visual>
      <visual name="spark">
        <pose>0 0 {radius_m + cord:.9g} 0 0 0</pose>
        <geometry><sphere><radius>{0.12 * radius_m:.9g}</radius></sphere></geometry>
        <material><diffuse>1 0.6 0.1 1</diffuse></material>
      </visual>
"""


# --- arm + katana ------------------------------------------------------------------------------------
def add_arm_and_katana(
    plant: MultibodyPlant, parser: Parser | None = None, *, official: bool = False,
    limits: ArmLimits | None = None,
) -> tuple[ModelInstanceIndex, ModelInstanceIndex]:
    """Add the iiwa 7 (base welded to W at the origin) holding the katana; return (arm, katana).

    ``iiwa_link_0`` is welded to the world frame with the identity pose, and the katana frame K is welded
    to ``iiwa_link_7`` with :data:`X_LINK7_KATANA`. Call before ``plant.Finalize()``. ``parser`` must
    belong to ``plant`` (a new ``Parser(plant)`` is made if omitted).

    ``limits`` (default: the model file's, the iiwa 7's) replace the joints' velocity limits and the
    actuators' effort limits; the plant clamps actuation at the effort limits, so unbounded torque limits
    (the paper's conditions) need them raised here too.

    With ``official=True`` the official Drake model (:data:`OFFICIAL_IIWA7_URL`, fetched from the
    internet) replaces the offline ``iiwa7.sdf``; if it cannot be loaded a ``RuntimeError`` is raised.
    """
    if parser is None:
        parser = Parser(plant)
    elif parser.plant() is not plant:
        raise ValueError("parser belongs to a different MultibodyPlant")
    if official:
        try:
            (arm,) = parser.AddModels(url=OFFICIAL_IIWA7_URL)
        except Exception as exc:  # any failure means "not available here"
            raise RuntimeError(
                f"the official Drake iiwa 7 model ({OFFICIAL_IIWA7_URL}) could not be fetched or loaded "
                f"({type(exc).__name__}: {exc}); the default offline model (official=False) works without "
                "network access"
            ) from exc
    else:
        (arm,) = parser.AddModels(file_contents=_model_text(iiwa7_sdf_path()), file_type="sdf")
    (katana,) = parser.AddModels(file_contents=_model_text(katana_sdf_path()), file_type="sdf")
    if limits is not None:
        for index, name in enumerate(IIWA7_JOINT_NAMES):
            joint = plant.GetJointByName(name, arm)
            joint.set_velocity_limits([-limits.velocity[index]], [limits.velocity[index]])
        for index in range(plant.num_actuators()):
            actuator = plant.get_mutable_joint_actuator(JointActuatorIndex(index))
            if actuator.model_instance() == arm:
                joint_number = IIWA7_JOINT_NAMES.index(actuator.joint().name())
                actuator.set_effort_limit(float(limits.torque[joint_number]))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("iiwa_link_0", arm), RigidTransform())
    plant.WeldFrames(
        plant.GetFrameByName("iiwa_link_7", arm), plant.GetFrameByName("katana", katana), X_LINK7_KATANA
    )
    return arm, katana


@functools.cache
def home_katana_origin_W() -> np.ndarray:
    """Position [m, W] of the katana frame origin at :data:`HOME_Q`: the launch distribution's p0 (§III.2)."""
    plant = MultibodyPlant(0.0)
    _, katana = add_arm_and_katana(plant)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.asarray(HOME_Q))
    p0 = plant.GetFrameByName("katana", katana).CalcPoseInWorld(context).translation().copy()
    p0.setflags(write=False)
    return p0
