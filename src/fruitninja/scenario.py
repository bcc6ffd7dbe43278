"""The typed Scenario: every knob of an episode, with defaults in code and YAML overrides.

Loading follows Drake's ``examples/hardware_sim``: one dataclass schema, defaults from the dataclass,
then each YAML document (file, then inline text) is layered on top with ``yaml_load_typed``.
Units: metres, seconds, radians unless a field's name says otherwise (``_deg``, ``_hz``, ``_kg``).

Every field declares what it accepts beside its default (``setting``, see ``fruitninja.validation``);
``load_scenario`` checks the YAML's types before loading and every value after, so a bad scenario is
refused with one line naming the field before anything runs.
"""


import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_load_data, yaml_load_typed

from fruitninja.catalogue import BOMB_KIND, FRUIT_COLORS, ObjectSpec, fruit_kind_names, object_spec
from fruitninja.models import ARM_LIMITS, MAX_BLADE_REACH_M, REST_POSES, SHOULDER_W, home_katana_origin_W
from fruitninja.perception.config import CameraConfig, PerceptionConfig, default_cameras, validate_perception
from fruitninja.validation import ScenarioError, check_document, check_fields, setting, shown

SOLVER_NAMES = ("ik", "kto", "paper-ik", "paper-kto")
"""Planner names a scenario may ask for (see ``fruitninja.planning.registry``)."""

CUT_RULES = ("energy", "any-touch")
"""Cutting rules a scenario may ask for (see ``fruitninja.cutting``)."""

MAX_CUT_GENERATIONS = 4
"""Most generations of pieces a fruit may be cut into (2^4 = 16 pieces)."""

MAX_OBJECTS = 60
"""Most objects (fruit and bombs) one episode may launch: each is a body in the simulated plant."""

MAX_DURATION_S = 120.0
"""Longest episode (s)."""

FRUIT_COLOR_NAMES = tuple(sorted(name for name in FRUIT_COLORS if name != "black"))
"""Colours a fruit may be given (black is the bombs')."""

MAX_SCENARIO_FILE_BYTES = 10_000_000
"""A scenario file larger than this is refused unread."""


@dataclass
class FruitConfig:
    """The fruit launched in one episode: their kind (``fruitninja.catalogue``) and overrides of it.

    ``diameter_m``, ``density_kg_m3`` and ``colors`` left empty (null, []) take the kind's figures; when set
    they apply to every fruit of the episode (never to bombs).
    """

    # Objects launched in one volley (at ``launch.launch_time_s``) when ``waves.count`` is 0.
    count: int = setting(1, f"[1, {MAX_OBJECTS}]")
    kind: str = setting("paper", choices=fruit_kind_names)
    # When not empty, each fruit's kind is drawn (uniformly, from the seed) from these instead.
    mix: list[str] = setting([], choices=fruit_kind_names)
    diameter_m: float | None = setting(None, "[0.02, 0.5]", null="the kind's")
    density_kg_m3: float | None = setting(None, "[50, 2000]", null="the kind's")
    colors: list[str] = setting([], choices=FRUIT_COLOR_NAMES)

    def spec(self, index: int = 0, kind: str | None = None, toughness_j_m2: float | None = None) -> ObjectSpec:
        """Object ``index`` of kind ``kind`` (default ``self.kind``) with this section's overrides."""
        return object_spec(kind or self.kind, index, self.diameter_m, self.density_kg_m3, self.colors,
                           toughness_j_m2)

    @property
    def radius_m(self) -> float:
        """Radius (m) of a fruit of ``kind`` with the overrides."""
        return self.spec().radius_m

    @property
    def mass_kg(self) -> float:
        """Mass (kg) of a whole fruit of ``kind`` with the overrides."""
        return self.spec().mass_kg


@dataclass
class LaunchConfig:
    """The launch distribution (paper §III.2). Every ``[lo, hi]`` pair is a uniform range.

    The target is drawn around the katana frame origin at the home configuration, p0:
    p = p0 + (dx, s·dy, dz) with s = ±1 at equal odds. The launch point is drawn below, and the vertical
    launch speed is the least that reaches the target's height plus ``extra_vertical_speed_mps``; the
    fruit meets its target on the descending branch of its flight.
    """

    target_offset_x_m: list[float] = setting([-0.1, 0.1], "[-2, 2]", pair=True)
    target_offset_y_m: list[float] = setting([0.3, 0.5], "[-2, 2]", pair=True)
    target_offset_z_m: list[float] = setting([-0.1, 0.1], "[-2, 2]", pair=True)
    both_sides: bool = True
    launch_x_m: list[float] = setting([1.0, 1.0], "[-10, 10]", pair=True)
    launch_y_m: list[float] = setting([-2.0, 2.0], "[-10, 10]", pair=True)
    launch_z_m: list[float] = setting([-3.0, -3.0], "[-10, 0]", pair=True)
    extra_vertical_speed_mps: list[float] = setting([0.0, 3.0], "[0, 20]", pair=True)
    # Launch time of each object of a volley (waves off), uniform in this range (s).
    launch_time_s: list[float] = setting([0.0, 0.0], f"[0, {MAX_DURATION_S:g})", pair=True)
    # Each launched object is a bomb with this probability (its own random stream: turning bombs on
    # changes no flight, only which objects are bombs).
    bomb_share: float = setting(0.0, "[0, 1]")


WAVE_SIDES = ("both", "one", "alternate")


@dataclass
class WaveConfig:
    """Waves of objects, as in the game. Off when ``count`` is 0 (then ``fruit.count`` objects fly once).

    Wave k (from 0) starts at ``first_wave_s + k·(spread_s + pause_s)``; it launches a number of objects
    drawn uniformly from ``objects_per_wave`` (inclusive), each at a time uniform within ``spread_s`` of the
    wave's start, on flights drawn from ``launch``. ``sides``: ``both`` draws each object's side of the arm
    (the sign of its target's y offset) on its own, ``one`` draws one side per wave, ``alternate`` alternates
    sides from wave to wave.
    """

    count: int = setting(0, "[0, 50]")
    objects_per_wave: list[int] = setting([3, 5], f"[1, {MAX_OBJECTS}]", pair=True)
    spread_s: float = setting(1.0, "[0, 60]")
    pause_s: float = setting(1.5, "[0, 60]")
    first_wave_s: float = setting(0.0, "[0, 60]")
    sides: str = setting("both", choices=WAVE_SIDES)

    def worst_case_objects(self) -> int:
        """Most objects the waves can launch."""
        return self.count * max(self.objects_per_wave)

    def last_launch_s(self) -> float:
        """Latest time (s) any wave can launch an object."""
        return self.first_wave_s + max(self.count - 1, 0) * (self.spread_s + self.pause_s) + self.spread_s


@dataclass
class PlannerConfig:
    """How swings are planned and when they may start."""

    solver: str = setting("kto", choices=SOLVER_NAMES)
    # Where our planners (ik, kto) keep the arm at rest, and where the episode starts it: "edge-up" (the katana
    # where the paper's home holds it, its edge turned up, so that a swing into a falling fruit need not turn
    # the blade over first: later commitments, on surer predictions) or "home" (the paper's pose, the edge
    # facing down). The paper's planners always use home.
    rest_pose: str = setting("edge-up", choices=tuple(REST_POSES))
    # A plan asked at sim time t cannot move the arm before t + latency_s: a fixed budget charged in
    # simulated time, so the same scenario gives the same episode on any machine load. Plans whose measured
    # solve time exceeds it are flagged "late" (and still charged the budget).
    latency_s: float = setting(0.05, "[0, 1]")
    # Opt-in: charge each plan's measured wall-clock solve time instead of the budget (results then depend
    # on the machine and its load).
    measured_latency: bool = False
    # The planner looks at the predictions this often (s).
    period_s: float = setting(1.0 / 30.0, "[0.001, 1]")
    # Replan when the predicted cut point moved more than this (m).
    replan_threshold_m: float = setting(0.02, "(0, 1]")
    # Blade speed at the cut our planners aim for (m/s), within the joint limits.
    target_blade_speed_mps: float = setting(3.0, "(0, 10]")
    # Fraction of each joint velocity limit our planners may use.
    velocity_limit_fraction: float = setting(0.9, "[0.1, 1]")


@dataclass
class CuttingConfig:
    """The cutting rule (see ``fruitninja.cutting``): edge-first and fast enough, or a bump."""

    max_edge_angle_deg: float = setting(45.0, "(0, 90]")
    # Fracture toughness of the flesh (J/m²) of every fruit; null: each fruit kind's own (see the catalogue).
    fracture_toughness_j_m2: float | None = setting(None, "[0, 1e5]", null="each kind's")
    # Total cutting work over fracture work (friction and deformation add to fracture).
    work_factor: float = setting(1.5, "[1, 100]")
    # Speed at which the two pieces of a cut leave each other along the cut plane's normal (m/s), and the
    # spin each gets (rad/s); paid from the blade's motion like the cut itself.
    separation_speed_mps: float = setting(0.6, "[0, 10]")
    spin_radps: float = setting(4.0, "[0, 100]")
    # How often a fruit can be cut: 1 = into two pieces, 2 = each piece once more (four pieces), ...
    max_generations: int = setting(2, f"[1, {MAX_CUT_GENERATIONS}]")
    # "energy": edge first and fast enough (the energy model), else a bump; "any-touch": every blade
    # contact splits the fruit at no cost (the paper's notebook counted any contact as a hit).
    rule: str = setting("energy", choices=CUT_RULES)


@dataclass
class ControllerConfig:
    """The arm's inverse-dynamics position controller: per-joint gains on the joint error.

    The commanded acceleration is a_d + kp·(q_d − q) + kd·(v_d − v) + ki·∫(q_d − q): kp in 1/s², kd in
    1/s, ki in 1/s³. The ranges keep the loop stable at the 1 ms step (kd·h and kp·h² well below 1);
    torques are clipped to the arm's torque limits (``sim.arm_limits``) whatever the gains, unless
    ``clip_torques`` is off.
    """

    kp: list[float] = setting([800.0, 800.0, 600.0, 600.0, 400.0, 200.0, 200.0], "[0, 1e4]", length=7)
    kd: list[float] = setting([60.0, 60.0, 45.0, 45.0, 30.0, 15.0, 15.0], "[0, 500]", length=7)
    ki: list[float] = setting([0.0] * 7, "[0, 1e4]", length=7)
    # Clip the commanded torques at the arm's torque limits (false: the paper's conditions).
    clip_torques: bool = True


@dataclass
class SimConfig:
    """The simulation itself."""

    duration_s: float = setting(4.0, f"(0, {MAX_DURATION_S:g}]")
    time_step_s: float = setting(0.001, "[1e-4, 0.01]")
    # End the episode before duration_s once nothing can change its outcome any more: every object launched
    # and out of the arm's reach for good, the planner's swings over and the arm at rest.
    stop_when_settled: bool = True
    # Use Drake's official iiwa 7 model (needs the network) instead of the project's own.
    official_arm_model: bool = False
    # The joint limits the arm is held to (planned within, clipped at, checked against): "iiwa7" (the real
    # arm's) or "paper" (10 rad/s on every joint and no torque limit, as in the paper's notebook).
    arm_limits: str = setting("iiwa7", choices=tuple(ARM_LIMITS))


@dataclass
class Scenario:
    """Everything an episode needs. ``fruitninja play --help`` documents the command line over it."""

    seed: int = setting(0, f"[0, {2**63 - 1}]")
    fruit: FruitConfig = field(default_factory=FruitConfig)
    launch: LaunchConfig = field(default_factory=LaunchConfig)
    waves: WaveConfig = field(default_factory=WaveConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    cutting: CuttingConfig = field(default_factory=CuttingConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    # The camera rig: every camera's detections feed one tracker (default: the paper's top camera).
    cameras: list[CameraConfig] = field(default_factory=default_cameras)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    # Where results are written; checked writable before an episode runs (``fruitninja.files``).
    output_dir: str = "fruitninja_out"
    record_replay: bool = True

    def object_spec(self, index: int, kind: str | None = None) -> ObjectSpec:
        """Object ``index`` of kind ``kind`` (default ``fruit.kind``), with the scenario's overrides of
        the fruit's size, density, colours and flesh toughness applied (bombs take none)."""
        return self.fruit.spec(index, kind, self.cutting.fracture_toughness_j_m2)

    def bomb_spec(self, index: int) -> ObjectSpec:
        """Object ``index`` as a bomb."""
        return self.object_spec(index, BOMB_KIND)


BUILTIN_SCENARIOS_DIR = Path(__file__).resolve().parent / "scenarios"
"""Scenario files shipped with the package, named on the command line without their ``.yaml``."""


def builtin_scenarios() -> dict[str, tuple[Path, str]]:
    """Every built-in scenario: name -> (file, one-line description from its first comment line)."""
    found = {}
    for path in sorted(BUILTIN_SCENARIOS_DIR.glob("*.yaml")):
        first = path.read_text(encoding="utf-8").splitlines()[0] if path.stat().st_size else ""
        found[path.stem] = (path, first.lstrip("#").strip())
    return found


def resolve_scenario_file(name_or_path: str | Path) -> Path:
    """The file a ``--scenario`` argument means: an existing file, else the built-in scenario of that name.

    A folder named like a built-in (a study's output folder ``bombs``, say) does not hide the built-in.
    Raises ``ScenarioError`` naming the argument and the built-ins when it is neither, or when it names
    something else that is not a regular file (a folder, a device such as ``/dev/null``).
    """
    path = Path(name_or_path)
    try:
        exists, regular = path.exists(), path.is_file()
    except (OSError, ValueError) as error:  # a name too long, a NUL byte
        raise ScenarioError(f"scenario file {shown(str(name_or_path))} cannot be used ({_os_reason(error)})") from None
    if regular:
        return path
    builtins = builtin_scenarios()
    if str(name_or_path) in builtins:
        return builtins[str(name_or_path)][0]
    if exists:
        raise ScenarioError(f"scenario file {name_or_path!s} is not a regular file (a YAML file is expected)")
    raise ScenarioError(f"scenario file {name_or_path!s} does not exist and is not a built-in scenario "
                        f"(built-in: {', '.join(builtins)})")


def read_scenario_file(path: Path) -> str:
    """The text of the scenario file ``path`` (UTF-8, a leading byte-order mark dropped).

    Raises ``ScenarioError`` when it cannot be read, is too large or is not UTF-8 text.
    """
    try:
        size = path.stat().st_size
        if size > MAX_SCENARIO_FILE_BYTES:
            raise ScenarioError(f"scenario file {path} is {size} bytes, larger than a scenario can be "
                                f"({MAX_SCENARIO_FILE_BYTES} bytes)")
        data = path.read_bytes()
    except OSError as error:
        raise ScenarioError(f"scenario file {path} cannot be read ({_os_reason(error)})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        raise ScenarioError(f"scenario file {path} is not UTF-8 text (byte 0x{data[error.start]:02x} at "
                            f"offset {error.start}); a scenario is a YAML text file") from None


def _os_reason(error: Exception) -> str:
    return getattr(error, "strerror", None) or str(error).splitlines()[0]


def parse_scenario_yaml(text: str, source: str) -> dict | None:
    """The YAML ``text`` parsed as Drake's loader parses it, its types checked against the ``Scenario``
    schema; None for an empty document. ``source`` names the text in errors (a file, ``--set``).

    Raises ``ScenarioError`` (one line) on a YAML syntax error or a key or type that does not fit.
    """
    import yaml

    try:
        data = yaml_load_data(text)
    except yaml.YAMLError as error:
        raise ScenarioError(f"{source}: {_yaml_problem(error)}") from None
    if data is None:
        return None
    if not isinstance(data, dict):
        raise ScenarioError(f"{source} must hold a YAML mapping of scenario fields (field: value), "
                            f"got {shown(data)}")
    check_document(Scenario, data)
    return data


def _yaml_problem(error: Exception) -> str:
    """A YAML error in one line: what is wrong and where (line and column, from 1)."""
    mark = getattr(error, "problem_mark", None)
    problem = getattr(error, "problem", None) or str(error).strip().splitlines()[0]
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    hint = " (YAML indents with spaces, never tabs)" if "\\t" in problem or "\t" in problem else ""
    return f"YAML syntax error{where}: {problem}{hint}"


def load_scenario(filename: str | Path | None = None, text: str | None = None,
                  defaults: Scenario | None = None, text_source: str = "inline scenario text") -> Scenario:
    """Built-in defaults, then the YAML file (a path, or a built-in scenario's name), then the inline YAML
    text; validated. ``text_source`` names the inline text in errors (the CLI says ``--set``).

    An empty file changes nothing; an empty inline text is refused. Raises ``ScenarioError`` with a
    one-line message on unreadable files, YAML syntax errors, unknown fields, wrong types or bad values.
    """
    scenario = defaults if defaults is not None else Scenario()
    sources = []
    if filename is not None:
        path = resolve_scenario_file(filename)
        sources.append((read_scenario_file(path), f"scenario file {path}", True))
    if text is not None:
        sources.append((text, f"{text_source} {shown(text)}", False))
    for source_text, source, empty_is_fine in sources:
        data = parse_scenario_yaml(source_text, source)
        if data is None:
            if empty_is_fine:
                continue
            raise ScenarioError(f"{source} holds no YAML mapping; give fields to change, e.g. "
                                "'{fruit: {count: 3}}'")
        try:
            scenario = yaml_load_typed(schema=Scenario, data=source_text, defaults=scenario)
        except (RuntimeError, ValueError, TypeError, AssertionError) as error:
            first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            raise ScenarioError(f"{source}: {first_line}") from None
    validate(scenario)
    return scenario


FLAG_FIELDS = {
    "seed": "seed: {}",
    "solver": "planner: {{solver: {}}}",
    "fruits": "fruit: {{count: {}}}",
    "duration": "sim: {{duration_s: {}}}",
    "out": "output_dir: {}",
    "oracle": "perception: {{oracle: {}}}",
    "replay": "record_replay: {}",
}
"""Each dedicated flag of the command line (`fruitninja play`, the studies) and the scenario field it sets
(an inline YAML template)."""

FLAG_NAMES = {"seed": "--seed", "solver": "--solver", "fruits": "--fruits", "duration": "--duration",
              "out": "--out", "oracle": "--oracle/--perception", "replay": "--replay/--no-replay"}


def scenario_from_options(scenario_file: str | None, overrides: tuple[str, ...], **flags) -> Scenario:
    """Defaults, then the file, then each ``--set`` text, then the dedicated flags that were given.

    Raises ``ScenarioError`` (one line naming the field) on anything the scenario does not accept.
    """
    scenario = load_scenario(filename=scenario_file)
    for text in overrides:
        scenario = load_scenario(text=text, defaults=scenario, text_source="--set")
    for name, template in FLAG_FIELDS.items():
        value = flags.get(name)
        if value is None:
            continue
        literal = str(value).lower() if isinstance(value, bool) else (
            _yaml_string(value) if isinstance(value, str) else repr(value))
        scenario = load_scenario(text="{" + template.format(literal) + "}", defaults=scenario,
                                 text_source=FLAG_NAMES.get(name, f"--{name}"))
    return scenario


def _yaml_string(text: str) -> str:
    escaped = text.replace("\\", "\\\\").replace('"', '\\"')
    return '"' + "".join(ch if ch.isprintable() else f"\\x{ord(ch):02x}" for ch in escaped) + '"'


def dump_scenario(scenario: Scenario) -> str:
    """The scenario as YAML text, every field included (null ones too); it loads back to an equal Scenario."""
    import yaml

    class _Dumper(yaml.SafeDumper):
        pass

    def flow_list(dumper: yaml.SafeDumper, values: list) -> yaml.Node:
        flow = all(not isinstance(v, (dict, list)) for v in values)
        return dumper.represent_sequence("tag:yaml.org,2002:seq", values, flow_style=flow)

    _Dumper.add_representer(list, flow_list)
    return yaml.dump(dataclasses.asdict(scenario), Dumper=_Dumper, sort_keys=False, default_flow_style=False,
                     width=110)


FREE_TEXT = {"output_dir": "a folder path the results can be written to (checked before an episode runs)",
             "cameras[0].name": "a name of 1 to 40 characters, unique within the rig"}
"""What the fields that take any text accept, in words."""


def accepted_values(scenario: Scenario | None = None) -> list[tuple[str, object, str]]:
    """Every setting of ``scenario`` (default: the defaults): (dotted name, value, what it accepts)."""
    from fruitninja.validation import leaf_fields

    scenario = scenario if scenario is not None else Scenario()
    rows = []
    for name, hint, accepts in leaf_fields(Scenario):
        value = _value_at(scenario, name)
        if value is _MISSING:
            continue  # a field of a section held in a list that is empty here
        is_list = isinstance(value, list)
        if accepts is not None:
            kind = "integer" if hint is int or hint == list[int] else "number"
            words = accepts.describe(kind, is_list)
        else:
            words = FREE_TEXT.get(name) or {bool: "true or false", str: "a string"}.get(hint, str(hint))
        rows.append((name, value, words))
    return rows


_MISSING = object()


def _value_at(section: object, dotted: str) -> object:
    """The value of the dotted field name (``camera.width``, ``cameras[0].width``) in ``section``."""
    value = section
    for part in dotted.split("."):
        name, _, index = part.partition("[")
        value = getattr(value, name)
        if index:
            position = int(index.rstrip("]"))
            if position >= len(value):
                return _MISSING
            value = value[position]
    return value


def scenario_as_dict(scenario: Scenario) -> dict:
    """The scenario as plain JSON-ready values."""
    return dataclasses.asdict(scenario)


def scenario_hash(scenario: Scenario | dict) -> str:
    """A short fingerprint (12 hex digits of SHA-1 over the sorted-key JSON, as the studies' hashes) of every
    setting that can change an episode's results; ``scenario`` may also be given as ``scenario_as_dict``'s
    values (left as they are).

    ``output_dir`` and ``record_replay`` are left out: where results go and whether a replay is recorded
    change no result.
    """
    values = dict(scenario) if isinstance(scenario, dict) else scenario_as_dict(scenario)
    values.pop("output_dir", None)
    values.pop("record_replay", None)
    return hashlib.sha1(json.dumps(values, sort_keys=True).encode("utf-8")).hexdigest()[:12]


def _check(condition: bool, field_name: str, accepted: str, value: object) -> None:
    if not condition:
        raise ScenarioError(f"{field_name} must be {accepted}, got {shown(value)}")


def validate(scenario: Scenario) -> None:
    """Raise ``ScenarioError`` naming the first field whose value is outside its accepted range.

    Each field's own range is declared beside it (``check_fields`` also refuses any non-finite number);
    the checks here relate several fields: launches within the episode, targets within reach.
    """
    check_fields(scenario)
    _check(bool(scenario.output_dir.strip()), "output_dir", "a non-empty path", scenario.output_dir)
    _check_reachable(scenario.launch)
    _check_waves(scenario)
    validate_perception(scenario.cameras, scenario.perception, _check)


def _on_step_grid(t: float, time_step_s: float) -> float:
    """``t`` (s) rounded to the simulation's step grid, as the launcher rounds launch times."""
    return round(t / time_step_s) * time_step_s


def _check_waves(scenario: Scenario) -> None:
    """Objects must be launched before the episode's end (on the step grid), waves within the object cap."""
    w, duration, dt = scenario.waves, scenario.sim.duration_s, scenario.sim.time_step_s
    if w.count == 0:
        _check(_on_step_grid(scenario.launch.launch_time_s[1], dt) < duration, "launch.launch_time_s",
               f"[lo, hi] with hi before the episode's end (sim.duration_s = {duration:g} s)",
               scenario.launch.launch_time_s)
        return
    _check(w.worst_case_objects() <= MAX_OBJECTS, "waves.objects_per_wave",
           f"at most {MAX_OBJECTS} objects over all waves (count × hi)", w.objects_per_wave)
    last = w.last_launch_s()
    _check(_on_step_grid(last, dt) < duration, "waves",
           "launched by first_wave_s + (count - 1)·(spread_s + pause_s) + spread_s < sim.duration_s = "
           f"{duration:g} s", round(last, 9))


def _check_reachable(la: LaunchConfig) -> None:
    """No target of the distribution may lie beyond the blade's reach from the shoulder."""
    p0 = home_katana_origin_W()
    worst = 0.0
    for dx in la.target_offset_x_m:
        for dy in la.target_offset_y_m:
            for dz in la.target_offset_z_m:
                corner = (p0[0] + dx - SHOULDER_W[0], p0[1] + abs(dy) - SHOULDER_W[1], p0[2] + dz - SHOULDER_W[2])
                worst = max(worst, math.dist(corner, (0.0, 0.0, 0.0)))
    if worst > MAX_BLADE_REACH_M:
        raise ScenarioError(
            f"launch.target_offset_x_m/_y_m/_z_m must keep every target within {MAX_BLADE_REACH_M} m of the "
            f"shoulder (the arm's reach), got a target {worst:.2f} m away")
    for lo_z in la.launch_z_m:
        for dz in la.target_offset_z_m:
            _check(lo_z < p0[2] + dz - 0.05, "launch.launch_z_m", "below every target", la.launch_z_m)
