"""Task files: the declarative catalogue in the top-level ``envs/`` folder.

Over 500 lines: the task file's schema, documented key by key below, and the check of each key
(a task file is user input: every bad value gets its own error).

One TOML file per environment id. Adding a task mostly means adding a file; reward terms are the
named functions of :mod:`xgo_gym.envs.rewards`. The keys, all required unless a default is given:

``id`` (str), ``description`` (str), ``max_episode_steps`` (int), ``scene`` (``flat``, ``slope`` or
``rough``).

``[action]``: ``max_speed`` (m/s at action[0] = +1), ``max_yaw_rate`` (rad/s at action[1] = +1),
``height_range`` ([m, m], the height register's nominal scale at action[2] = -1 and +1),
``max_change`` (largest change of any action component per step, in action units), ``deadzone``
(optional, default 0: speed and yaw-rate actions within ``±deadzone`` send the neutral set-point,
the rest of [-1, 1] is stretched over the whole set-point range, so that a policy can ask for
exactly nothing, which the firmware turns into holding its place and heading).

``[command]``: ``speed_range`` and ``yaw_rate_range`` ([lo, hi] in m/s and rad/s, drawn
uniformly), ``resample_seconds`` ([lo, hi]: how long each command holds).

``[termination]``: ``max_tilt`` (rad of pitch or roll beyond which the episode ends).

``[observation]`` (optional): ``set``, the observation set the policy sees: ``"stock"`` (default:
what a stock robot streams, with the pitch rate and the forward motion computed on the host),
``"stream"`` (every field of the invented rich stream: gyroscope, wheel speeds; simulation and
robots that send them) or ``"documented"`` (only what documented registers hold: what polled
feedback provides on a robot without a stream); see :mod:`xgo_gym.envs.observations`.

``[waypoints]`` (optional; makes the task a waypoint task, :mod:`xgo_gym.envs.waypoints`): ``count``
(waypoints per course), ``segment_length`` ([m, m], drawn uniformly for each leg), ``turn_deg``
([lo, hi], degrees: the change of direction at the start and at each waypoint, drawn uniformly,
left or right at random), ``reach_radius`` (m: a waypoint is reached within this distance, by dead
reckoning; the course is done at the last). ``[waypoints.pursuit]``: the gains of the task's
scripted baseline (:class:`PursuitGains`), as ``train/tune_pursuit.py``
chose them. A waypoint task's command ranges must be zero: its goal is the course.

``[reference]`` (optional, command tasks): the gains of the task's reference controller
(:class:`TrackingGains`: ``feedforward``, ``speed_kp``, ``speed_ki``, ``position_kp``,
``yaw_feedforward``), as ``train/tune_controllers.py`` chose them; absent gains pass the command
straight through.

``[rewards]``: ``upright_gate_sigma`` (rad), then one table per term, ``name = { weight = w, ... }``
with the term's parameters. Weights are >= 0: a penalty term (``drift``, ``action_rate``,
``action_magnitude``, ``time``) is negative by itself, so a negative weight would turn it into a
reward. ``sigma`` is > 0.

``[randomization]`` (read into a :class:`Randomization`): ranges ``[lo, hi]`` (or one number)
drawn uniformly at every reset (``body_mass_scale``,
``payload_mass``, ``com_offset_x``, ``friction_scale``, ``motor_strength_scale``, ``gain_scale``,
``latency``, ``sensor_noise_scale``, ``servo_delay``, ``wheel_friction``, ``drive_dead_time``,
``drive_lag``, ``dead_zone``, ``imu_delay``, ``com_offset_z``, ``tick_period``, ``leg_backlash``, ``slope_deg``, ``push_impulse``, ``initial_speed``,
``initial_pitch_rate``) and ``push_probability`` (per step). All optional; absent means nominal.
Each range must lie inside its physical bounds (:data:`RANDOMIZATION_BOUNDS`): a negative payload
or a mass scale of zero would make the simulation meaningless.
"""

from __future__ import annotations

import math
import sys
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from xgo_gym.checks import is_finite_number, is_number
from xgo_gym.data import task_folder
from xgo_gym.envs.observations import OBSERVATION_SETS
from xgo_gym.errors import TaskFileError
from xgo_gym.files import read_user_file
from xgo_gym.protocol.registers import HEIGHT_RANGE, MAX_SPEED, MAX_YAW_RATE
from xgo_gym.sim import SCENES
from xgo_gym.sim.parameters import PARAMETERS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


#: The widest action deadzone a task may declare: beyond, most of the action range would do nothing.
MAX_DEADZONE = 0.5
#: Each randomization entry and the physically meaningful bounds of its values (units as in the
#: task files): the robot's parameters (:data:`~xgo_gym.sim.parameters.PARAMETERS`), then the
#: episode's conditions. Generous, but they keep the simulation physical: beyond them MuJoCo diverges.
RANDOMIZATION_BOUNDS: dict[str, tuple[float, float]] = {
    **{name: (p.low, p.high) for name, p in PARAMETERS.items()},
    "slope_deg": (-20.0, 20.0),
    "push_impulse": (0.0, 2.0),  # N s
    "initial_speed": (-1.0, 1.0),  # m/s
    "initial_pitch_rate": (-3.0, 3.0),  # rad/s
}
RANDOMIZATION_RANGES = tuple(RANDOMIZATION_BOUNDS)

Span = tuple[float, float]


@dataclass(frozen=True)
class Randomization:
    """What is drawn anew at every reset: each a uniform range ``(low, high)`` in the task files'
    units (``None``: nominal), validated once against :data:`RANDOMIZATION_BOUNDS`."""

    body_mass_scale: Span | None = None
    payload_mass: Span | None = None
    com_offset_x: Span | None = None
    friction_scale: Span | None = None
    motor_strength_scale: Span | None = None
    gain_scale: Span | None = None
    latency: Span | None = None
    sensor_noise_scale: Span | None = None
    servo_delay: Span | None = None
    wheel_friction: Span | None = None
    drive_dead_time: Span | None = None
    drive_lag: Span | None = None
    dead_zone: Span | None = None
    imu_delay: Span | None = None
    com_offset_z: Span | None = None
    tick_period: Span | None = None
    leg_backlash: Span | None = None
    slope_deg: Span | None = None
    push_impulse: Span | None = None
    initial_speed: Span | None = None
    initial_pitch_rate: Span | None = None
    push_probability: float = 0.0
    """Chance of a push at each step."""

    @classmethod
    def from_mapping(cls, data: Any, where: str = "randomization") -> Randomization:
        """Validated ranges from plain data (a task file's table, or ``gym.make`` overrides): a
        number is a range of one value; anything else is a :class:`TaskFileError` naming the key."""
        return cls().overridden(data, where)

    def overridden(self, overrides: Any, where: str = "randomization") -> Randomization:
        """A copy with ``overrides`` (plain data, validated as :meth:`from_mapping`) applied."""
        if overrides is None:
            return self
        if not isinstance(overrides, dict):
            raise TaskFileError(f"{where} must be a table of ranges, got {type(overrides).__name__}")
        changes: dict[str, Any] = {}
        for key, value in overrides.items():
            if key == "push_probability":
                if not is_number(value) or not 0.0 <= value <= 1.0:
                    raise TaskFileError(f"{where}.push_probability must be in [0, 1], got {value!r}")
                changes[key] = float(value)
                continue
            if key not in RANDOMIZATION_BOUNDS:
                known = ", ".join([*RANDOMIZATION_BOUNDS, "push_probability"])
                raise TaskFileError(f"{where}: unknown randomization {key!r}; known: {known}")
            low, high = RANDOMIZATION_BOUNDS[key]
            span = (value, value) if is_number(value) else value
            if (
                not isinstance(span, (list, tuple))
                or len(span) != 2
                or not all(is_number(v) for v in span)
                or not low <= span[0] <= span[1] <= high  # NaN fails too
            ):
                raise TaskFileError(
                    f"{where}.{key} must be a number or [low, high] within [{low:g}, {high:g}], got {value!r}"
                )
            changes[key] = (float(span[0]), float(span[1]))
        return replace(self, **changes)

    def recentred(self, intervals: dict[str, tuple[float, float]]) -> Randomization:
        """A copy whose randomized entries named in ``intervals`` draw from those intervals
        instead (a calibration's: ranges around the fitted values); the others are unchanged."""
        changes = {n: (float(lo), float(hi)) for n, (lo, hi) in intervals.items() if getattr(self, n, None)}
        return replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """The entries that are set, as plain data (what a task file would hold)."""
        data = {key: getattr(self, key) for key in RANDOMIZATION_BOUNDS if getattr(self, key) is not None}
        if self.push_probability:
            data["push_probability"] = self.push_probability
        return data


@dataclass(frozen=True)
class ActionSpec:
    """How an action in [-1, 1]^3 maps to set-points."""

    max_speed: float
    max_yaw_rate: float
    height_range: tuple[float, float]
    max_change: float
    deadzone: float = 0.0


@dataclass(frozen=True)
class CommandSpec:
    """The commands a task asks the policy to track."""

    speed_range: tuple[float, float]
    yaw_rate_range: tuple[float, float]
    resample_seconds: tuple[float, float]


#: Each gain's meaningful range.
GAIN_BOUNDS: dict[str, tuple[float, float]] = {
    "cruise": (0.0, 1.0),
    "lookahead": (0.01, 5.0),
    "slowdown": (0.0, 20.0),
    "spin": (0.0, 20.0),
}


@dataclass(frozen=True)
class PursuitGains:
    """The waypoint baseline's pure-pursuit gains (:mod:`xgo_gym.evaluation.pursuit`, which
    drives with them, says what each does); units: fraction of top speed, m, -, 1/s."""

    cruise: float
    lookahead: float
    slowdown: float
    spin: float

    @classmethod
    def from_mapping(cls, data: Any, where: str = "pursuit") -> PursuitGains:
        """Validated gains from plain data; a problem is a :class:`TaskFileError` naming the key."""
        if not isinstance(data, dict):
            raise TaskFileError(f"{where} must be a table of gains ({', '.join(GAIN_BOUNDS)})")
        names = [f.name for f in fields(cls)]
        if set(data) != set(names):
            raise TaskFileError(
                f"{where} must give exactly {', '.join(names)}, got {', '.join(sorted(data))}"
            )
        _check_gains(data, GAIN_BOUNDS, where)
        return cls(**{n: float(data[n]) for n in names})

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _check_gains(data: dict, bounds: dict[str, tuple[float, float]], where: str) -> None:
    """Every gain of ``data`` a finite number within its ``bounds``, or a :class:`TaskFileError`."""
    for name, value in data.items():
        low, high = bounds[name]
        if not is_finite_number(value) or not low <= value <= high:
            raise TaskFileError(f"{where}.{name} must be a number in [{low:g}, {high:g}], got {value!r}")


#: Each tracking gain's meaningful range (:class:`TrackingGains`).
TRACKING_GAIN_BOUNDS: dict[str, tuple[float, float]] = {
    "feedforward": (0.0, 2.0),
    "speed_kp": (0.0, 5.0),
    "speed_ki": (0.0, 10.0),
    "position_kp": (0.0, 10.0),
    "yaw_feedforward": (0.0, 2.0),
}


@dataclass(frozen=True)
class TrackingGains:
    """A command task's reference controller (:mod:`xgo_gym.evaluation.controllers`, which says
    what each gain does); units: -, -, 1/s, 1/s, -. The defaults pass the command straight through."""

    feedforward: float = 1.0
    speed_kp: float = 0.0
    speed_ki: float = 0.0
    position_kp: float = 0.0
    yaw_feedforward: float = 1.0

    @classmethod
    def from_mapping(cls, data: Any, where: str = "reference") -> TrackingGains:
        """Validated gains from plain data (absent ones take their defaults); a problem is a
        :class:`TaskFileError` naming the key."""
        if not isinstance(data, dict):
            raise TaskFileError(f"{where} must be a table of gains ({', '.join(TRACKING_GAIN_BOUNDS)})")
        unknown = sorted(set(data) - set(TRACKING_GAIN_BOUNDS))
        if unknown:
            raise TaskFileError(
                f"{where}.{unknown[0]} is not a tracking gain; known: {', '.join(TRACKING_GAIN_BOUNDS)}"
            )
        _check_gains(data, TRACKING_GAIN_BOUNDS, where)
        return cls(**{name: float(value) for name, value in data.items()})

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class WaypointSpec:
    """How a waypoint task draws its courses, and its baseline's gains."""

    count: int
    segment_length: tuple[float, float]
    turn_deg: tuple[float, float]
    reach_radius: float
    pursuit: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class RewardTerm:
    """One weighted term: a function of :mod:`xgo_gym.envs.rewards` and its parameters."""

    name: str
    weight: float
    params: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class TaskSpec:
    """A parsed, validated task file."""

    id: str
    description: str
    max_episode_steps: int
    scene: str
    action: ActionSpec
    command: CommandSpec
    max_tilt: float
    upright_gate_sigma: float
    rewards: tuple[RewardTerm, ...]
    randomization: Randomization
    path: str = ""
    observation_set: str = "stock"
    waypoints: WaypointSpec | None = None
    """A waypoint task's courses; None for a command-tracking task."""
    reference: TrackingGains = field(default_factory=TrackingGains)
    """A command task's reference controller (a waypoint task's is its pursuit)."""

    @property
    def name(self) -> str:
        """The file's stem, e.g. ``rider_balance_v1``."""
        return Path(self.path).stem


def task_dir() -> Path:
    """The task catalogue (``envs/`` in the checkout, installed as ``xgo_gym.tasks``)."""
    return task_folder()


def task_files() -> list[Path]:
    """Every task file of the catalogue, sorted."""
    return sorted(Path(str(p)) for p in task_dir().iterdir() if str(p).endswith(".toml"))


def load_task(name_or_path: str | Path) -> TaskSpec:
    """Load a task by catalogue name (``"rider_balance_v1"``) or by path to a TOML file."""
    if not isinstance(name_or_path, (str, Path)):
        raise TaskFileError(f"task must be a catalogue name or a path, got {type(name_or_path).__name__}")
    path = Path(name_or_path)
    if path.is_dir():
        raise TaskFileError(f"task {path} is a directory, not a task file (a .toml file or a catalogue name)")
    if path.suffix != ".toml":
        path = Path(str(task_dir() / f"{name_or_path}.toml"))
    if not path.exists():
        known = ", ".join(p.stem for p in task_files())
        raise TaskFileError(f"task file not found: {path} (catalogue: {known})")
    text = read_user_file(path, TaskFileError, "task file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise TaskFileError(f"{path} is not valid TOML: {exc}") from None
    return parse_task(data, str(path))


class _Reader:
    """Typed access to one table of a task file, with errors that name the file and key."""

    def __init__(self, table: Any, where: str, path: str) -> None:
        if not isinstance(table, dict):
            raise TaskFileError(f"{path}: [{where}] must be a table")
        self.table, self.where, self.path = dict(table), where, path

    def _fail(self, key: str, message: str) -> TaskFileError:
        prefix = f"{self.where}." if self.where else ""
        return TaskFileError(f"{self.path}: {prefix}{key} {message}")

    def take(self, key: str, default: Any = ...) -> Any:
        """Remove and return a key's value (missing is an error unless a default is given)."""
        if key not in self.table:
            if default is ...:
                raise self._fail(key, "is missing")
            return default
        return self.table.pop(key)

    def number(self, key: str, low: float = -math.inf, high: float = math.inf, default: Any = ...) -> float:
        """A finite number within [low, high]."""
        value = self.take(key, default)
        if not is_finite_number(value):
            raise self._fail(key, f"must be a number, got {value!r}")
        if not low <= value <= high:
            raise self._fail(key, f"must be in [{low:g}, {high:g}], got {value!r}")
        return float(value)

    def span(self, key: str, low: float = -math.inf, high: float = math.inf, default: Any = ...) -> tuple:
        """A [low, high] pair inside the given bounds."""
        value = self.take(key, default)
        if not isinstance(value, (list, tuple)) or len(value) != 2 or not all(is_number(v) for v in value):
            raise self._fail(key, f"must be [low, high], got {value!r}")
        lo, hi = float(value[0]), float(value[1])
        if not (math.isfinite(lo) and math.isfinite(hi) and low <= lo <= hi <= high):
            raise self._fail(key, f"must satisfy {low:g} <= low <= high <= {high:g}, got {value!r}")
        return (lo, hi)

    def done(self) -> None:
        """Every key has been read: anything left is unknown, hence an error."""
        if self.table:
            raise self._fail(", ".join(sorted(self.table)), "unknown key(s)")


def parse_task(data: dict[str, Any], path: str = "<task>") -> TaskSpec:
    """Validate a task file's content; every problem is a :class:`TaskFileError`."""
    from xgo_gym.envs.rewards import REWARD_TERMS

    top = _Reader(data, "", path)
    task_id = top.take("id")
    if not isinstance(task_id, str) or "/" not in task_id or not task_id.split("-")[-1].startswith("v"):
        raise TaskFileError(f"{path}: id must look like 'XGO/Name-vN', got {task_id!r}")
    description = str(top.take("description", ""))
    steps = top.number("max_episode_steps", 1, 10**7)
    if steps != int(steps):
        raise TaskFileError(f"{path}: max_episode_steps must be an integer")
    scene = top.take("scene", "flat")
    if scene not in SCENES:
        raise TaskFileError(f"{path}: scene must be one of {SCENES}, got {scene!r}")

    action = _Reader(top.take("action"), "action", path)
    action_spec = ActionSpec(
        max_speed=action.number("max_speed", 0.0, MAX_SPEED),
        max_yaw_rate=action.number("max_yaw_rate", 0.0, MAX_YAW_RATE),
        height_range=action.span("height_range", *HEIGHT_RANGE),
        max_change=action.number("max_change", 1e-6, 2.0),
        deadzone=action.number("deadzone", 0.0, MAX_DEADZONE, default=0.0),
    )
    action.done()

    command = _Reader(top.take("command"), "command", path)
    command_spec = CommandSpec(
        speed_range=command.span("speed_range", -action_spec.max_speed, action_spec.max_speed),
        yaw_rate_range=command.span("yaw_rate_range", -action_spec.max_yaw_rate, action_spec.max_yaw_rate),
        resample_seconds=command.span("resample_seconds", 0.02, 1e6),
    )
    command.done()

    termination = _Reader(top.take("termination"), "termination", path)
    max_tilt = termination.number("max_tilt", 0.01, math.pi / 2)
    termination.done()

    rewards = _Reader(top.take("rewards"), "rewards", path)
    gate = rewards.number("upright_gate_sigma", 1e-3, 10.0)
    terms = []
    for name in list(rewards.table):
        if name not in REWARD_TERMS:
            raise TaskFileError(
                f"{path}: rewards.{name} is not a reward term; known: {', '.join(sorted(REWARD_TERMS))}"
            )
        term = _Reader(rewards.take(name), f"rewards.{name}", path)
        weight = term.number("weight", 0.0)
        params = {key: term.number(key, 1e-6 if key == "sigma" else -math.inf) for key in list(term.table)}
        expected = REWARD_TERMS[name].params
        if set(params) != set(expected):
            raise TaskFileError(
                f"{path}: rewards.{name} takes parameters {sorted(expected) or 'none'}, got {sorted(params)}"
            )
        terms.append(RewardTerm(name, weight, params))
    if not terms:
        raise TaskFileError(f"{path}: [rewards] declares no term")

    randomization = Randomization.from_mapping(top.take("randomization", {}), f"{path}: randomization")

    observation = _Reader(top.take("observation", {}), "observation", path)
    observation_set = observation.take("set", "stock")
    if observation_set not in OBSERVATION_SETS:
        raise TaskFileError(
            f"{path}: observation.set must be one of {', '.join(OBSERVATION_SETS)}, got {observation_set!r}"
        )
    observation.done()
    waypoints = _waypoints(top.take("waypoints", None), command_spec, path)
    reference = top.take("reference", None)
    if reference is not None and waypoints is not None:
        raise TaskFileError(
            f"{path}: a waypoint task's reference is its [waypoints.pursuit], not [reference]"
        )
    gains = (
        TrackingGains() if reference is None else TrackingGains.from_mapping(reference, f"{path}: reference")
    )
    top.done()
    return TaskSpec(
        id=task_id,
        description=description,
        max_episode_steps=int(steps),
        scene=scene,
        action=action_spec,
        command=command_spec,
        max_tilt=max_tilt,
        upright_gate_sigma=gate,
        rewards=tuple(terms),
        randomization=randomization,
        path=path,
        observation_set=observation_set,
        waypoints=waypoints,
        reference=gains,
    )


def _waypoints(table: Any, command: CommandSpec, path: str) -> WaypointSpec | None:
    if table is None:
        return None
    reader = _Reader(table, "waypoints", path)
    count = reader.number("count", 1, 100)
    if count != int(count):
        raise TaskFileError(f"{path}: waypoints.count must be an integer, got {count!r}")
    if command.speed_range != (0.0, 0.0) or command.yaw_rate_range != (0.0, 0.0):
        raise TaskFileError(
            f"{path}: a waypoint task's command ranges must be [0, 0]: its goal is the course"
        )
    spec = WaypointSpec(
        count=int(count),
        segment_length=reader.span("segment_length", 0.05, 20.0),
        turn_deg=reader.span("turn_deg", 0.0, 180.0),
        reach_radius=reader.number("reach_radius", 0.01, 5.0),
        pursuit=PursuitGains.from_mapping(reader.take("pursuit"), f"{path}: waypoints.pursuit").as_dict(),
    )
    reader.done()
    return spec
