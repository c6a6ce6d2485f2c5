"""The receiver's configuration files: strict TOML (or JSON) tables into the frozen
option records, and ``ReceiverSetup``, everything a car's receiver is configured with.

``receiver.toml`` (written beside an exported drive, read by ``drive-sim replay``; the
same tables and keys as a scenario's, ``scenarios/README.md``)::

    [positioning]           # ReceiverConfig, with its sub-tables [positioning.rig], ...
    solvers = ["paper_dlt", "rig"]
    [tracking]              # TrackerParams
    enabled = true
    [sensors]               # SensorSpecs: what the car knows of its sensors
    speedometer_error_fraction = 0.1

Validation is strict and says where in one line (``ConfigError``): an unknown key (with
the nearest known one), a wrong type, NaN or inf (``inf`` only where it means "no gate":
``INF_OK``), a value out of range (each record's own ``__post_init__``), a key of an
earlier version (``MOVED_KEYS``, with its new place).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path

from positioning.receiver import ReceiverConfig, check_tracking
from positioning.tracking import SensorSpecs, TrackerParams


class ConfigError(ValueError):
    """A configuration that cannot be used; the message is one line: where and what."""


# Keys whose value may be +inf (TOML ``inf``; JSON the string "inf"): "no gate".
INF_OK = {"max_rms_px"}

# [positioning] keys of earlier versions, and where they live now (a file that uses
# one is refused with the new place: their meaning did not change).
MOVED_KEYS = {
    "positioning.min_blob_pixels": "[positioning.detect] min_pixels",
    "positioning.pixel_noise_px": "[positioning.rig] pixel_noise_px",
    "positioning.map_std_m": "[positioning.rig] map_std_m",
    "positioning.mount_std_deg": "[positioning.rig] mount_std_deg",
    "positioning.focal_std_fraction": "[positioning.rig] focal_std_fraction",
    "positioning.max_reprojection_rms_px": "[positioning.rig] max_rms_px (and [positioning.poselib] max_rms_px)",
    "positioning.dlt_max_reprojection_rms_px": "[positioning.dlt] max_rms_px",
}


def _check(cond: bool, where: str, msg: str, error: type = ConfigError) -> None:
    if not cond:
        raise error(f"{where}: {msg}")


def convert(value, tp, where: str, error: type = ConfigError):
    """``value`` (parsed TOML or JSON) as the annotated type ``tp``: float, int, bool,
    str, a frozen dataclass (a table), a tuple (an array), ``X | None`` (absent = None);
    ``error`` (one line naming ``where``) otherwise."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is typing.Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
        non_none = [a for a in args if a is not type(None)]
        return convert(value, non_none[0], where, error)
    if tp is float:
        key = where.rpartition(".")[2]
        if value == "inf" and key in INF_OK:  # JSON has no infinity
            value = math.inf
        _check(isinstance(value, (int, float)) and not isinstance(value, bool), where, f"must be a number, got {value!r}",
               error)
        _check(math.isfinite(value) or (value == math.inf and key in INF_OK), where,
               f"must be finite, got {value!r}" + (" (inf = no gate)" if key in INF_OK else ""), error)
        return float(value) + 0.0  # -0.0 -> 0.0: it passes ">= 0" but numpy's normal() rejects it as a scale
    if tp is int:
        _check(isinstance(value, int) and not isinstance(value, bool), where, f"must be an integer, got {value!r}", error)
        return int(value)
    if tp is bool:
        _check(isinstance(value, bool), where, f"must be true or false, got {value!r}", error)
        return value
    if tp is str:
        _check(isinstance(value, str), where, f"must be a string, got {value!r}", error)
        return value
    if dataclasses.is_dataclass(tp):
        _check(isinstance(value, dict), where, f"must be a table, got {value!r}", error)
        return build(tp, value, where, error)
    if origin is tuple:
        _check(isinstance(value, list), where, f"must be an array, got {value!r}", error)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(convert(v, args[0], f"{where}[{k}]", error) for k, v in enumerate(value))
        _check(len(value) == len(args), where, f"must have {len(args)} elements, got {len(value)}", error)
        return tuple(convert(v, a, f"{where}[{k}]", error) for k, (v, a) in enumerate(zip(value, args)))
    raise TypeError(f"unsupported config type {tp} at {where}")


def build(cls, table: dict, where: str = "", error: type = ConfigError, skip: tuple[str, ...] = ()):
    """The dataclass ``cls`` from a table, strictly (``convert`` per field; ``skip``:
    fields a file may not set). The records validate themselves in ``__post_init__``
    (ValueError "key: what"), reported here with ``where``."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)} - set(skip)
    kwargs = {}
    for key, value in table.items():
        at = f"{where}.{key}" if where else key
        moved = MOVED_KEYS.get(at)
        _check(moved is None, at, f"moved: set {moved} instead", error)
        if key not in names:
            near = difflib.get_close_matches(key, sorted(names), n=1)
            hint = f"did you mean {near[0]!r}? " if near else ""
            _check(False, at, f"unknown key ({hint}known: {', '.join(sorted(names))})", error)
        kwargs[key] = convert(value, hints[key], at, error)
    try:
        return cls(**kwargs)
    except ValueError as exc:  # the records validate themselves ("key: what")
        if isinstance(exc, error):
            raise
        raise error(f"{where}.{exc}" if where else str(exc)) from None


def to_table(record) -> dict:
    """A frozen option record as a TOML-ready table (None fields left out: absent is
    None; tuples as lists; nested records as sub-tables)."""
    out = {}
    for f in dataclasses.fields(record):
        value = getattr(record, f.name)
        if value is None:
            continue
        if dataclasses.is_dataclass(value):
            value = to_table(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[f.name] = value
    return out


@dataclass(frozen=True)
class ReceiverSetup:
    """Everything a car's receiver is configured with, besides its rig and lamp map.

    positioning : ``[positioning]`` (``positioning.receiver.ReceiverConfig``)
    tracking : ``[tracking]`` (``positioning.tracking.TrackerParams``)
    sensors : ``[sensors]``, what the car knows of its sensors (``positioning.tracking.SensorSpecs``)
    """

    positioning: ReceiverConfig = ReceiverConfig()
    tracking: TrackerParams = TrackerParams()
    sensors: SensorSpecs = SensorSpecs()

    def __post_init__(self) -> None:
        check_tracking(self.positioning, self.tracking)


def setup_from_table(table: dict, source: str) -> ReceiverSetup:
    """A ``ReceiverSetup`` from a parsed table; ConfigError (one line: ``source``, key, what)."""
    try:
        return build(ReceiverSetup, table)
    except ValueError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def read_receiver_config(path: str | Path) -> ReceiverSetup:
    """Read ``receiver.toml``; ConfigError (one line) for anything wrong with it."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return setup_from_table(table, str(path))


def receiver_config_text(setup: ReceiverSetup) -> str:
    """``receiver.toml``'s text for ``setup`` (every key written, defaults included,
    so that the file says what ran)."""
    import tomli_w

    head = ("# The receiver's configuration (positioning.config.ReceiverSetup): the tables and keys of a\n"
            "# scenario's [positioning] and [tracking] (scenarios/README.md), and [sensors], what the car\n"
            "# knows of its sensors (positioning.tracking.SensorSpecs).\n")
    return head + tomli_w.dumps(to_table(setup))
