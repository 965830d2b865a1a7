"""The test file (``test.yaml``): a sequence of steps, read and checked before anything runs.

Levels are in SI units, as everywhere in the package: metres in position control. A
file is refused whole, with one line that names the key (``steps[2].cyclic.frequency``)
and the rule it breaks (:class:`TestFileError`); nothing of it runs. The rig's checks
(the soft limits, Nyquist, the valve's velocity) are made when the steps are laid out
from a start level (:func:`program.layout`), since a relative step's levels depend on
where the test starts.

The steps (docs/tests.md, "The test file"):

- ``ramp``: to ``to`` (absolute, or ``by`` relative) at a mean ``rate`` [m/s] or in a
  ``time`` [s], along the 7th-order smoothstep (zero velocity, acceleration and jerk at
  both ends, as ``core.reference.Segments``);
- ``dwell``: hold the level for ``time`` [s];
- ``cyclic``: ``waveform`` sine, triangle, square or haversine; ``amplitude``, ``mean``
  (default: the level the step starts at), ``frequency``, ``count``, and ``ramp_in`` /
  ``ramp_out`` cycles over which the amplitude grows from and returns to 0;
- ``sweep``: a sine of ``amplitude`` about ``mean`` from ``f_start`` to ``f_end`` over
  ``time`` [s], ``spacing`` linear or log;
- ``profile``: ``points``, pairs [time since the step's start s, level m];
- ``time_history``: a CSV ``file`` (a time column in s and a level column in m) or an
  MCAP ``file`` with its ``topic`` (a JointState's first position), resampled to the
  control rate;
- ``repeat``: ``count`` times its own ``steps`` (nested).

Each step may carry ``name``, ``gains`` (controller parameters set for the step, as
``ros2 param set`` would: ``{pid.p: 4.0}``) and ``detectors`` of its own; the test's
``detectors`` hold for every step.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

__all__ = ["ACTIONS", "SIGNALS", "WAVEFORMS", "Cyclic", "Detector", "Dwell", "Profile",
           "Ramp", "Repeat", "Step", "Sweep", "TestDefinition", "TestFileError",
           "TimeHistory", "load_test", "parse_test"]

#: what a detector may watch: measured (position, the chamber pressures), derived (the
#: load force A_b p_b − A_t p_t, the tracking error x_p − x_d, the current) or counted
SIGNALS = ("position", "pressure_b", "pressure_t", "force", "tracking_error", "current",
           "cycles")
#: a detector's action, mildest first: say it; hold the program at its level (resume
#: goes on); stop the program (taper to the safe level); the interlock (the supervisor's
#: trip: zero current)
ACTIONS = ("indicate", "hold", "stop", "interlock")
WAVEFORMS = ("sine", "triangle", "square", "haversine")
SPACINGS = ("linear", "log")
KINDS = ("ramp", "dwell", "cyclic", "sweep", "profile", "time_history", "repeat")
#: the longest test file's run [s]: a year, beyond any fatigue test's cycles
LONGEST_S = 366 * 86400.0


class TestFileError(ValueError):
    """A test file breaks a rule; the message names the key and the rule."""

    __test__ = False  # not a pytest class, whatever its name


@dataclass(frozen=True)
class Detector:
    """A limit detector (docs/tests.md, "Limit detectors"): ``signal`` outside
    [``low``, ``high``] (a bound is one side, a band both), or, with ``error``, further
    than that from its command, for longer than ``persistence`` [s], takes ``action``."""

    name: str
    signal: str
    low: float = -math.inf
    high: float = math.inf
    error: float = math.nan  # |signal − command| beyond this trips (position only)
    persistence: float = 0.0
    action: str = "indicate"

    @property
    def against_command(self) -> bool:
        return not math.isnan(self.error)


@dataclass(frozen=True)
class Step:
    """What every step has: its name, its gains and its own detectors."""

    name: str = ""
    gains: Mapping[str, float] = field(default_factory=dict)
    detectors: tuple[Detector, ...] = ()


@dataclass(frozen=True)
class Ramp(Step):
    """To a level ([m]; ``relative``: from the step's start) at a mean rate or in a time."""

    level: float = 0.0
    relative: bool = False
    rate: float = math.nan  # [m/s], mean over the ramp
    time: float = math.nan  # [s]


@dataclass(frozen=True)
class Dwell(Step):
    time: float = 0.0


@dataclass(frozen=True)
class Cyclic(Step):
    waveform: str = "sine"
    amplitude: float = 0.0
    mean: float = math.nan  # nan: the level the step starts at
    frequency: float = 1.0
    count: int = 1
    ramp_in: int = 0  # cycles over which the amplitude grows from 0
    ramp_out: int = 0  # cycles over which it returns to 0


@dataclass(frozen=True)
class Sweep(Step):
    amplitude: float = 0.0
    mean: float = math.nan
    f_start: float = 1.0
    f_end: float = 10.0
    time: float = 1.0
    spacing: str = "log"


@dataclass(frozen=True)
class Profile(Step):
    times: tuple[float, ...] = ()
    levels: tuple[float, ...] = ()


@dataclass(frozen=True)
class TimeHistory(Step):
    """A measured history, its samples as read (``times`` from 0, ``levels`` [m])."""

    source: str = ""
    times: tuple[float, ...] = ()
    levels: tuple[float, ...] = ()
    relative: bool = False  # levels added to the step's start level


@dataclass(frozen=True)
class Repeat(Step):
    count: int = 1
    steps: tuple[Step, ...] = ()


@dataclass(frozen=True)
class TestDefinition:
    """A test: its steps, the detectors of every step, where a stop tapers to and how
    fast, and what is captured (docs/tests.md)."""

    __test__ = False

    name: str
    steps: tuple[Step, ...]
    detectors: tuple[Detector, ...] = ()
    safe_level: float = 0.0  # [m]
    taper_time: float = 1.0  # [s], the stop's ramp to the safe level
    level_crossings: tuple[float, ...] = ()  # [m]
    full_cycles_every: int = 0  # record every Nth cycle in full (0: none)
    full_cycles_per_decade: int = 0  # or at this many cycles per decade (log spacing)
    path: Path | None = None


# ---------------------------------------------------------------- reading the file


def _number(key: str, value: object, unit: str, *, positive: bool = False,
            at_least: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value):
        raise TestFileError(f"{key} = {value!r}: must be a finite number [{unit}]")
    if positive and value <= 0.0:
        raise TestFileError(f"{key} = {value!r}: must be positive [{unit}]")
    if at_least is not None and value < at_least:
        raise TestFileError(f"{key} = {value!r}: must be at least {at_least:g} [{unit}]")
    return float(value)


def _count(key: str, value: object, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        rule = "a whole number ≥ 1" if low == 1 else f"a whole number ≥ {low}"
        raise TestFileError(f"{key} = {value!r}: must be {rule}")
    return int(value)


def _choice(key: str, value: object, choices: Sequence[str]) -> str:
    if value not in choices:
        raise TestFileError(f"{key} = {value!r}: must be one of {', '.join(choices)}")
    return str(value)


def _mapping(key: str, value: object) -> dict:
    if not isinstance(value, dict):
        raise TestFileError(f"{key}: must be a mapping of keys to values, not {value!r}")
    return value


def _only(key: str, spec: Mapping, allowed: Sequence[str]) -> None:
    unknown = sorted(set(spec) - set(allowed))
    if unknown:
        raise TestFileError(f"{key}.{unknown[0]}: unknown key (known: {', '.join(allowed)})")


def _detector(key: str, spec: object) -> Detector:
    spec = _mapping(key, spec)
    _only(key, spec, ("name", "signal", "min", "max", "band", "error", "persistence",
                      "action"))
    if "signal" not in spec:
        raise TestFileError(f"{key}.signal: missing (one of {', '.join(SIGNALS)})")
    signal = _choice(f"{key}.signal", spec["signal"], SIGNALS)
    name = str(spec.get("name", signal))
    low, high, error = -math.inf, math.inf, math.nan
    if "band" in spec:
        band = spec["band"]
        if not (isinstance(band, list) and len(band) == 2):
            raise TestFileError(f"{key}.band = {band!r}: must be [low, high]")
        low = _number(f"{key}.band[0]", band[0], "SI")
        high = _number(f"{key}.band[1]", band[1], "SI")
        if "min" in spec or "max" in spec:
            raise TestFileError(f"{key}: a band or min/max, not both")
    if "min" in spec:
        low = _number(f"{key}.min", spec["min"], "SI")
    if "max" in spec:
        high = _number(f"{key}.max", spec["max"], "SI")
    if "error" in spec:
        if signal not in ("position",):
            raise TestFileError(f"{key}.error: a command exists for position only, not "
                                f"for {signal} (bound tracking_error instead)")
        if low != -math.inf or high != math.inf:
            raise TestFileError(f"{key}: an error against the command, or a bound, not both")
        error = _number(f"{key}.error", spec["error"], "m", positive=True)
    elif low == -math.inf and high == math.inf:
        raise TestFileError(f"{key}: needs min, max, band or error")
    if not low < high:
        raise TestFileError(f"{key}: low {low:g} must be below high {high:g}")
    persistence = _number(f"{key}.persistence", spec.get("persistence", 0.0), "s",
                          at_least=0.0)
    action = _choice(f"{key}.action", spec.get("action", "indicate"), ACTIONS)
    return Detector(name, signal, low, high, error, persistence, action)


def _detectors(key: str, value: object) -> tuple[Detector, ...]:
    if value is None:
        return ()
    if not isinstance(value, list):
        raise TestFileError(f"{key}: must be a list of detectors")
    return tuple(_detector(f"{key}[{n}]", d) for n, d in enumerate(value))


def _gains(key: str, value: object) -> dict[str, float]:
    from ehydraulic_control.controller.parameters import INFO

    gains = _mapping(key, value or {})
    for name, v in gains.items():
        if name not in INFO:
            raise TestFileError(f"{key}.{name}: not a controller parameter")
        low, high = INFO[name][1], INFO[name][2]
        if low is None:
            raise TestFileError(f"{key}.{name}: only numbers may change within a test")
        number = _number(f"{key}.{name}", v, "SI")
        if not low <= number <= high:
            raise TestFileError(f"{key}.{name} = {number:g}: must be in [{low:g}, {high:g}]")
    return {str(k): float(v) for k, v in gains.items()}


def _read_csv(key: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A time column [s] and a level column [m] from a CSV with a header naming the units
    (``time_s,position_m`` or ``time [s],position [m]``)."""
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise TestFileError(f"{key}.file: cannot read {path}: {exc}") from None
    if len(lines) < 3:
        raise TestFileError(f"{key}.file: {path} has fewer than two samples")
    header = [h.strip() for h in lines[0].split(",")]
    if len(header) < 2:
        raise TestFileError(f"{key}.file: {path}'s header must name a time and a level column")

    def unit(name: str) -> str:
        if "[" in name and name.endswith("]"):
            return name[name.index("[") + 1:-1].strip()
        return name.rsplit("_", 1)[1] if "_" in name else ""

    if unit(header[0]) != "s":
        raise TestFileError(f"{key}.file: {path}'s first column {header[0]!r} must be the "
                            f"time in s (time_s)")
    if unit(header[1]) != "m":
        raise TestFileError(f"{key}.file: {path}'s level column {header[1]!r} is in "
                            f"{unit(header[1]) or 'no unit'}; the position loop's unit "
                            f"is m (position_m)")
    try:
        data = np.array([[float(x) for x in line.split(",")[:2]] for line in lines[1:]
                         if line.strip()])
    except ValueError as exc:
        raise TestFileError(f"{key}.file: {path}: {exc}") from None
    return data[:, 0], data[:, 1]


def _read_mcap(key: str, path: Path, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """The first position of each JointState on ``topic`` [m], by its header stamp."""
    from ehydraulic_control.data.bag import BagError, read_messages

    try:
        messages = list(read_messages(path, [topic]))
    except (BagError, OSError, ValueError) as exc:
        raise TestFileError(f"{key}.file: cannot read {path}: {exc}") from None
    if not messages:
        raise TestFileError(f"{key}.topic: {topic!r} has no messages in {path}")
    times, levels = [], []
    for m in messages:
        msg = m.message
        if not hasattr(msg, "position") or len(msg.position) == 0:
            raise TestFileError(f"{key}.topic: {topic!r} holds no JointState positions")
        times.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
        levels.append(float(msg.position[0]))
    return np.asarray(times), np.asarray(levels)


def _time_history(key: str, spec: Mapping, base: Path | None, common: dict) -> TimeHistory:
    _only(key, spec, ("file", "topic", "rate_hz", "relative"))
    if "file" not in spec:
        raise TestFileError(f"{key}.file: missing (a CSV, or an MCAP with its topic)")
    path = Path(str(spec["file"]))
    if not path.is_absolute() and base is not None:
        path = base / path
    if not path.exists():
        raise TestFileError(f"{key}.file: {path} does not exist")
    if path.suffix == ".mcap":
        if "topic" not in spec:
            raise TestFileError(f"{key}.topic: missing (the MCAP's JointState topic)")
        t, y = _read_mcap(key, path, str(spec["topic"]))
    else:
        if "topic" in spec:
            raise TestFileError(f"{key}.topic: only an MCAP file has topics")
        t, y = _read_csv(key, path)
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        bad = int(np.flatnonzero(~(np.isfinite(t) & np.isfinite(y)))[0])
        raise TestFileError(f"{key}.file: sample {bad} of {path} is not a finite number")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        bad = int(np.flatnonzero(steps <= 0.0)[0]) + 1
        raise TestFileError(f"{key}.file: the time of sample {bad} of {path} does not "
                            f"increase ({t[bad - 1]:g} s, then {t[bad]:g} s)")
    rate = 1.0 / float(np.median(steps))
    if "rate_hz" in spec:
        declared = _number(f"{key}.rate_hz", spec["rate_hz"], "Hz", positive=True)
        if abs(rate - declared) > 0.01 * declared:
            raise TestFileError(f"{key}.rate_hz = {declared:g} Hz, but {path} is sampled "
                                f"at {rate:.6g} Hz")
    relative = spec.get("relative", False)
    if not isinstance(relative, bool):
        raise TestFileError(f"{key}.relative = {relative!r}: must be true or false")
    return TimeHistory(**common, source=str(path), times=tuple(t - t[0]),
                       levels=tuple(y), relative=relative)


def _oscillation(key: str, body: Mapping) -> dict[str, float]:
    """A cyclic or sweep step's ``amplitude`` [m] and ``mean`` [m] (nan: the level it
    starts at)."""
    mean = _number(f"{key}.mean", body["mean"], "m") if "mean" in body else math.nan
    return {"amplitude": _number(f"{key}.amplitude", body.get("amplitude"), "m",
                                 positive=True), "mean": mean}


def _step(key: str, spec: object, base: Path | None, depth: int) -> Step:
    spec = _mapping(key, spec)
    kinds = [k for k in spec if k in KINDS]
    if len(kinds) != 1:
        raise TestFileError(f"{key}: must name one kind of step ({', '.join(KINDS)}), "
                            f"not {sorted(spec) or 'none'}")
    kind = kinds[0]
    _only(key, spec, (kind, "name", "gains", "detectors"))
    common = {"name": str(spec.get("name", kind)),
              "gains": _gains(f"{key}.gains", spec.get("gains")),
              "detectors": _detectors(f"{key}.detectors", spec.get("detectors"))}
    body = spec[kind] if spec[kind] is not None else {}
    k = f"{key}.{kind}"
    if kind == "repeat":
        body = _mapping(k, body)
        _only(k, body, ("count", "steps"))
        if depth >= 8:
            raise TestFileError(f"{k}: repeat blocks nest at most 8 deep")
        count = _count(f"{k}.count", body.get("count"))
        inner = body.get("steps")
        if not isinstance(inner, list) or not inner:
            raise TestFileError(f"{k}.steps: must be a list of at least one step")
        return Repeat(**common, count=count, steps=tuple(
            _step(f"{k}.steps[{n}]", s, base, depth + 1) for n, s in enumerate(inner)))
    body = _mapping(k, body)
    if kind == "ramp":
        _only(k, body, ("to", "by", "rate", "time"))
        if ("to" in body) == ("by" in body):
            raise TestFileError(f"{k}: needs to (an absolute level) or by (relative), one")
        level = _number(f"{k}.{'to' if 'to' in body else 'by'}",
                        body.get("to", body.get("by")), "m")
        if ("rate" in body) == ("time" in body):
            raise TestFileError(f"{k}: needs a rate [m/s] or a time [s], one")
        rate = _number(f"{k}.rate", body["rate"], "m/s", positive=True) \
            if "rate" in body else math.nan
        time = _number(f"{k}.time", body["time"], "s", positive=True) \
            if "time" in body else math.nan
        return Ramp(**common, level=level, relative="by" in body, rate=rate, time=time)
    if kind == "dwell":
        _only(k, body, ("time",))
        return Dwell(**common, time=_number(f"{k}.time", body.get("time"), "s",
                                            positive=True))
    if kind == "cyclic":
        _only(k, body, ("waveform", "amplitude", "mean", "frequency", "count", "ramp_in",
                        "ramp_out"))
        count = _count(f"{k}.count", body.get("count"))
        ramp_in = _count(f"{k}.ramp_in", body.get("ramp_in", 0), low=0)
        ramp_out = _count(f"{k}.ramp_out", body.get("ramp_out", 0), low=0)
        if ramp_in + ramp_out > count:
            raise TestFileError(f"{k}: ramp_in + ramp_out = {ramp_in + ramp_out} cycles, "
                                f"more than its count {count}")
        return Cyclic(**common,
                      waveform=_choice(f"{k}.waveform", body.get("waveform", "sine"),
                                       WAVEFORMS),
                      **_oscillation(k, body),
                      frequency=_number(f"{k}.frequency", body.get("frequency"), "Hz",
                                        positive=True),
                      count=count, ramp_in=ramp_in, ramp_out=ramp_out)
    if kind == "sweep":
        _only(k, body, ("amplitude", "mean", "f_start", "f_end", "time", "spacing"))
        return Sweep(**common, **_oscillation(k, body),
                     f_start=_number(f"{k}.f_start", body.get("f_start"), "Hz",
                                     positive=True),
                     f_end=_number(f"{k}.f_end", body.get("f_end"), "Hz", positive=True),
                     time=_number(f"{k}.time", body.get("time"), "s", positive=True),
                     spacing=_choice(f"{k}.spacing", body.get("spacing", "log"), SPACINGS))
    if kind == "profile":
        _only(k, body, ("points",))
        points = body.get("points")
        if not isinstance(points, list) or len(points) < 2:
            raise TestFileError(f"{k}.points: must list at least two [time s, level m]")
        times, levels = [], []
        for n, p in enumerate(points):
            if not (isinstance(p, list) and len(p) == 2):
                raise TestFileError(f"{k}.points[{n}] = {p!r}: must be [time s, level m]")
            times.append(_number(f"{k}.points[{n}][0]", p[0], "s", at_least=0.0))
            levels.append(_number(f"{k}.points[{n}][1]", p[1], "m"))
        if times[0] != 0.0:
            raise TestFileError(f"{k}.points[0]: must start at time 0 (the step's start)")
        if any(b <= a for a, b in itertools.pairwise(times)):
            n = next(i for i in range(1, len(times)) if times[i] <= times[i - 1])
            raise TestFileError(f"{k}.points[{n}]: time {times[n]:g} s does not increase")
        return Profile(**common, times=tuple(times), levels=tuple(levels))
    return _time_history(k, body, base, common)


def parse_test(data: object, base: Path | None = None) -> TestDefinition:
    """A test from the parsed YAML ``data`` (``{test: {...}}``); ``base``: the folder
    relative file names are read from. Raises :class:`TestFileError`."""
    top = _mapping("(file)", data)
    _only("(file)", top, ("test",))
    spec = _mapping("test", top.get("test"))
    _only("test", spec, ("name", "steps", "detectors", "safe_level", "taper_time",
                         "acquisition"))
    steps = spec.get("steps")
    if not isinstance(steps, list) or not steps:
        raise TestFileError("test.steps: must be a list of at least one step")
    acq = _mapping("test.acquisition", spec.get("acquisition") or {})
    _only("test.acquisition", acq, ("level_crossings", "full_cycles"))
    crossings = acq.get("level_crossings", [])
    if not isinstance(crossings, list):
        raise TestFileError("test.acquisition.level_crossings: must be a list of levels [m]")
    full = _mapping("test.acquisition.full_cycles", acq.get("full_cycles") or {})
    _only("test.acquisition.full_cycles", full, ("every", "per_decade"))
    if len(full) > 1:
        raise TestFileError("test.acquisition.full_cycles: every or per_decade, not both")
    return TestDefinition(
        name=str(spec.get("name", "test")),
        steps=tuple(_step(f"test.steps[{n}]", s, base, 0) for n, s in enumerate(steps)),
        detectors=_detectors("test.detectors", spec.get("detectors")),
        safe_level=_number("test.safe_level", spec.get("safe_level", 0.0), "m"),
        taper_time=_number("test.taper_time", spec.get("taper_time", 1.0), "s",
                           positive=True),
        level_crossings=tuple(_number(f"test.acquisition.level_crossings[{n}]", v, "m")
                              for n, v in enumerate(crossings)),
        full_cycles_every=_count("test.acquisition.full_cycles.every", full["every"])
        if "every" in full else 0,
        full_cycles_per_decade=_count("test.acquisition.full_cycles.per_decade",
                                      full["per_decade"]) if "per_decade" in full else 0)


def load_test(path: str | Path) -> TestDefinition:
    """Read and check the test file ``path``. Raises :class:`TestFileError` (one line)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise TestFileError(f"{path}: cannot read: {exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise TestFileError(f"{path}: not YAML{where}: {getattr(exc, 'problem', exc)}") \
            from None
    test = parse_test(data, base=path.parent)
    return TestDefinition(**{**test.__dict__, "path": path})
