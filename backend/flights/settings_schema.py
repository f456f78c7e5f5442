"""The estimator settings as a form: a JSON description generated from the ``PipelineSettings`` dataclasses,
and the validation of a user's overrides against them, with one message per field.

    schema = settings_schema()                      # {"fields": {"attitude": {"kind": "group", ...}, ...}}
    settings = settings_from({"attitude": {"kp": 0.5}, "periodic": None}, base)   # or SettingsError

Everything is read from the dataclasses themselves (``dataclasses.fields``, their type hints and defaults):
nothing is copied by hand. A field's help text is its source comment (the comment on its line and the
comment-only lines under it, read with :mod:`tokenize`) or, where a class documents its fields in its
docstring (``name: text``), that text. Its unit is the unit the help text names (``..., 1/s``, ``s of ...``)
or, failing that, the one its name ends with (``_s``, ``_hz``, ``_m``, ``_mps2``); None for a dimensionless
or unitless field. The description of one field:

* ``{"kind": "value", "type": "number" | "integer" | "boolean" | "enum" | "vector", "default", "unit",
  "help"}``; an enum lists its ``choices``, a vector its ``length`` (numbers). An infinite number (an option
  switched off by an infinite bound) is written as the text ``"inf"`` (JSON has no infinity), and accepted so.
* ``{"kind": "group", "optional", "default_enabled", "help", "fields": {...}}``: a nested settings object;
  an optional group is switched off with ``null`` (``"periodic": null``: no periodic-equivalent correction)
  and on with an object (``{}``: its defaults).
* ``{"kind": "calibration", "editable": false, "help"}``: a calibration result, kept from the flight.

Overrides are a nested dict of the fields to change (paths like ``attitude.kp``); :func:`settings_from` type-
checks each, then lets each dataclass's own ``__post_init__`` judge the values, one field at a time so that
every bad field gets its own message, then all together (checks between fields, e.g. ``min_freq_hz`` below
``max_freq_hz``).
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import io
import math
import re
import textwrap
import tokenize
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, Literal

from estimators.calibration import CalibrationResult
from estimators.filters import SlidingWindowFilter, SlidingWindowSettings
from estimators.pipeline import PipelineSettings

INFINITY = "inf"  # how JSON spells an infinite number here (also "-inf")

#: units of the help texts, longest first (a unit is matched as a whole word)
_UNITS = ("(m/s^2)^2/s", "(m/s^2)^2", "(m/s)^2", "rad/s/sqrt(s)", "rad sqrt(s)", "m^2/s", "m/s^2", "1/s^2",
          "rad/s", "m^2", "m/s", "1/s", "sigma", "Hz", "deg", "rad", "Pa", "s", "m", "g")
_UNIT = "|".join(re.escape(u) for u in _UNITS)
_UNIT_PATTERNS = (re.compile(rf"^({_UNIT})(?:$|[ ,;:.])"),  # "s of samples", "m^2, ..."
                  re.compile(rf", ({_UNIT})(?:$|[ ,;:.)])"),  # "... gain, 1/s"
                  re.compile(rf"\(({_UNIT})\)"))  # "... (s)"
_MEASURES = ("number", "integer", "vector")  # the types that have units
_NAME_UNITS = (("_mps2", "m/s^2"), ("_hz", "Hz"), ("_s", "s"), ("_m", "m"))  # a name's ending -> its unit
#: fields whose comment names no unit although they have one, or that have no comment
_EXPLICIT: dict[str, dict[str, str]] = {
    "PositionSettings.p0_e": {"unit": "m^2, (m/s)^2, (m/s^2)^2",
                              "help": "initial variances of the east axis's position, velocity and bias"},
    "PositionSettings.p0_d": {"unit": "m^2, (m/s)^2, (m/s^2)^2",
                              "help": "initial variances of the down axis's position, velocity and bias"},
    "PositionSettings.p0_n": {"unit": "m^2, (m/s)^2, (m/s^2)^2"},
    "PositionSettings.variant": {"help": "the position filter: kalman (linear KF), fading (fading memory, "
                                         "fading_lambda) or hinf (H-infinity, hinf_theta)"},
    "PositionSettings.fuse_gps_vertical_velocity": {"help": "fuse the GPS vertical velocity"},
    "WingbeatSettings.min_freq_hz": {"help": "lowest wingbeat frequency tracked"},
    "WingbeatSettings.max_freq_hz": {"help": "highest wingbeat frequency tracked"},
    "WingbeatSettings.initial_freq_hz": {"help": "frequency the tracker starts from"},
}
#: checks of settings classes that have no ``__post_init__`` (the object using them checks at construction)
_CONSTRUCT_CHECKS: dict[type, Callable[[Any], object]] = {SlidingWindowSettings: SlidingWindowFilter}


class SettingsError(ValueError):
    """Overrides that do not make valid settings; ``errors`` maps each bad field's path (``attitude.kp``, or
    ``""`` for the whole) to what is wrong with it."""

    def __init__(self, errors: dict[str, str]) -> None:
        super().__init__("; ".join(f"{path or 'settings'}: {message}" for path, message in errors.items()))
        self.errors = errors

    def to_list(self) -> list[dict[str, str]]:
        """The errors as ``[{"field", "message"}]`` (the problem detail of a 422)."""
        return [{"field": path, "message": message} for path, message in self.errors.items()]


# ---------------------------------------------------------------------------------------------- introspection
def _settings_class(hint: Any) -> tuple[type | None, bool]:
    """(the dataclass a hint names, whether it may be None) - (None, ...) for a plain value."""
    args = typing.get_args(hint)
    optional = typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in args
    if optional:
        rest = [a for a in args if a is not type(None)]
        hint = rest[0] if len(rest) == 1 else hint
    return (hint if isinstance(hint, type) and dataclasses.is_dataclass(hint) else None), optional


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


@functools.cache
def _comments(cls: type) -> dict[str, str]:
    """Each field's help text from the class's source: the comment on its line(s) and the comment-only lines
    right under it; else the ``name: text`` of the class docstring."""
    out: dict[str, str] = {}
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        source = ""
    if source:
        body = ast.parse(source).body[0]
        assert isinstance(body, ast.ClassDef)
        comments: dict[int, tuple[str, bool]] = {}  # line -> (text, alone on its line)
        lines = source.splitlines()
        for tok in tokenize.generate_tokens(io.StringIO(source).readline):
            if tok.type == tokenize.COMMENT:
                alone = not lines[tok.start[0] - 1][:tok.start[1]].strip()
                comments[tok.start[0]] = (tok.string.lstrip("#").strip(), alone)
        statements = body.body
        for i, node in enumerate(statements):
            if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
                continue
            end = node.end_lineno or node.lineno
            texts = [comments[n][0] for n in range(node.lineno, end + 1) if n in comments and not comments[n][1]]
            stop = statements[i + 1].lineno if i + 1 < len(statements) else len(lines) + 1
            n = end + 1
            while n < stop and n in comments and comments[n][1]:  # continuation lines, up to a blank one
                texts.append(comments[n][0])
                n += 1
            if texts:
                out[node.target.id] = " ".join(texts)
    for line in (cls.__doc__ or "").replace("\n", " ").split(". "):
        m = re.match(r"\s*(\w+): (.+)", line)
        if m and m.group(1) not in out and m.group(1) in {f.name for f in dataclasses.fields(cls)}:
            out[m.group(1)] = m.group(2).strip().rstrip(".")
    return out


def _unit(name: str, help_text: str | None) -> str | None:
    for pattern in _UNIT_PATTERNS:
        if help_text and (m := pattern.search(help_text)):
            return m.group(1)
    return next((unit for suffix, unit in _NAME_UNITS if name.endswith(suffix)), None)


def _json_value(value: Any) -> Any:
    """A default as JSON: infinities as text, tuples as lists, numpy scalars as Python numbers."""
    if isinstance(value, tuple | list):
        return [_json_value(v) for v in value]
    if isinstance(value, bool):
        return value
    if isinstance(value, int | float) or hasattr(value, "item"):
        value = value.item() if hasattr(value, "item") else value
        if isinstance(value, float) and math.isinf(value):
            return INFINITY if value > 0 else f"-{INFINITY}"
        return value
    return value


def _value_type(hint: Any) -> dict[str, Any]:
    """The JSON type of a plain field's hint."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is Literal:
        return {"type": "enum", "choices": list(args)}
    if origin is tuple:
        return {"type": "vector", "length": len(args)}
    if hint is bool:
        return {"type": "boolean"}
    if hint is int:
        return {"type": "integer"}
    if hint is float:
        return {"type": "number"}
    raise TypeError(f"no form type for {hint!r}")


def _describe(cls: type, defaults: Any) -> dict[str, Any]:
    """The ``fields`` of a settings class, with the defaults of the instance ``defaults``."""
    hints, comments = _hints(cls), _comments(cls)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        explicit = _EXPLICIT.get(f"{cls.__name__}.{f.name}", {})
        help_text = explicit.get("help", comments.get(f.name))
        default = getattr(defaults, f.name)
        group, optional = _settings_class(hints[f.name])
        if group is CalibrationResult:
            fields[f.name] = {"kind": "calibration", "editable": False, "optional": optional,
                              "help": help_text or "the calibration in force for the flight (kept from it)"}
        elif group is not None:
            fields[f.name] = {"kind": "group", "optional": optional, "default_enabled": default is not None,
                              "help": help_text or _first_line(group.__doc__),
                              "fields": _describe(group, group() if default is None else default)["fields"]}
        else:
            spec = _value_type(hints[f.name])
            unit = (explicit.get("unit") or _unit(f.name, help_text)) if spec["type"] in _MEASURES else None
            fields[f.name] = {"kind": "value", **spec, "default": _json_value(default), "unit": unit,
                              "help": help_text}
    return {"fields": fields}


def _first_line(doc: str | None) -> str | None:
    return doc.strip().splitlines()[0].strip() if doc else None


@functools.cache
def _default_schema() -> dict[str, Any]:
    return settings_schema_of(PipelineSettings())


def settings_schema_of(base: PipelineSettings) -> dict[str, Any]:
    """The form of the pipeline settings (module docstring) with ``base``'s values as the defaults."""
    return {"title": "Estimator settings", "help": _first_line(PipelineSettings.__doc__),
            "infinity": INFINITY, **_describe(PipelineSettings, base)}


def settings_schema() -> dict[str, Any]:
    """The form of the pipeline settings with the dataclasses' own defaults (a fresh copy: safe to change)."""
    import copy

    return copy.deepcopy(_default_schema())


# ---------------------------------------------------------------------------------------------- validation
def _number(value: Any) -> float | None:
    """A JSON number (or "inf" / "-inf") as a float; None when it is not one (a bool is not a number)."""
    if isinstance(value, str) and value.strip().lower() in (INFINITY, f"+{INFINITY}", f"-{INFINITY}",
                                                            "infinity", "-infinity"):
        return float(value.strip())
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        return float(value)
    except OverflowError:  # an integer beyond any float
        return None


def _kind(value: Any) -> str:
    return "null" if value is None else {dict: "an object", list: "a list", str: "text", bool: "a boolean"}.get(
        type(value), type(value).__name__)


def _coerce(hint: Any, value: Any) -> Any:
    """A JSON value as the field's Python value; raises ValueError saying what was expected."""
    spec = _value_type(hint)
    kind = spec["type"]
    if kind == "boolean":
        if not isinstance(value, bool):
            raise ValueError(f"must be true or false, got {_kind(value)} {value!r}")
        return value
    if kind == "integer":
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float)
                                                                      and value.is_integer())):
            raise ValueError(f"must be an integer, got {_kind(value)} {value!r}")
        return int(value)
    if kind == "number":
        number = _number(value)
        if number is None:
            raise ValueError(f"must be a number (or \"{INFINITY}\"), got {_kind(value)} {value!r}")
        return number
    if kind == "enum":
        if value not in spec["choices"]:
            raise ValueError(f"must be one of {', '.join(map(repr, spec['choices']))}, got {value!r}")
        return value
    numbers = [_number(v) for v in value] if isinstance(value, list) else None
    if numbers is None or len(numbers) != spec["length"] or any(v is None for v in numbers):
        raise ValueError(f"must be a list of {spec['length']} numbers, got {value!r}")
    return tuple(numbers)


def _check(cls: type, obj: Any) -> None:
    """Raise ValueError when ``obj`` (already built, so ``__post_init__`` has run) fails its class's check."""
    if (check := _CONSTRUCT_CHECKS.get(cls)) is not None:
        check(obj)


def _message(exc: Exception, cls: type, name: str | None) -> str:
    """A dataclass's error without the name it starts with ("AttitudeSettings.kp must be ..." -> "must be ...")."""
    text = str(exc)
    if name is not None:
        for prefix in (f"{cls.__name__}.{name} ", f"{name} "):
            if text.startswith(prefix):
                return text[len(prefix):]
    return text


def _merge(cls: type, base: Any, overrides: Any, path: str, errors: dict[str, str]) -> Any:
    """``base`` (an instance of ``cls``) with ``overrides`` applied; errors recorded per field path (the
    returned object is ``base`` where the overrides were bad)."""
    if not isinstance(overrides, Mapping):
        errors[path] = f"must be an object of settings, got {_kind(overrides)}"
        return base
    known = [f.name for f in dataclasses.fields(cls)]
    hints = _hints(cls)
    changes: dict[str, Any] = {}
    for name, value in overrides.items():
        where = f"{path}.{name}" if path else str(name)
        if name not in known:
            errors[where] = f"unknown setting; known here: {', '.join(known)}"
            continue
        group, optional = _settings_class(hints[name])
        if group is CalibrationResult:
            errors[where] = "calibrations are not editable here (the flight's calibration in force is kept)"
        elif group is not None:
            if value is None:
                if optional:
                    changes[name] = None
                else:
                    errors[where] = "cannot be switched off (null); give an object of its settings"
                continue
            current = getattr(base, name)
            before = len(errors)
            merged = _merge(group, group() if current is None else current, value, where, errors)
            if len(errors) == before:
                changes[name] = merged
        else:
            try:
                changes[name] = _coerce(hints[name], value)
            except ValueError as exc:
                errors[where] = str(exc)
    good: dict[str, Any] = {}
    for name, value in changes.items():  # the dataclass's own checks, one field at a time
        try:
            _check(cls, dataclasses.replace(base, **{name: value}))
            good[name] = value
        except (ValueError, TypeError) as exc:
            where = f"{path}.{name}" if path else name
            errors[where] = _message(exc, cls, name)
    if len(good) != len(changes) or not good:
        return base
    try:  # ... then together (checks between fields)
        merged = dataclasses.replace(base, **good)
        _check(cls, merged)
        return merged
    except (ValueError, TypeError) as exc:
        named = [n for n in good if re.search(rf"\b{re.escape(n)}\b", str(exc))]
        where = f"{path}.{named[0]}" if named else path
        errors[where] = _message(exc, cls, named[0] if named else None)
        return base


def settings_from(overrides: Mapping[str, Any], base: PipelineSettings) -> PipelineSettings:
    """``base`` with the nested ``overrides`` applied (module docstring). Raises :class:`SettingsError` with
    one message per bad field: an unknown name (listed with the known ones), a wrong type, a value its
    dataclass refuses, a calibration (not editable: the base's is kept)."""
    errors: dict[str, str] = {}
    merged = _merge(PipelineSettings, base, overrides, "", errors)
    if errors:
        raise SettingsError(errors)
    return merged


__all__ = ["INFINITY", "SettingsError", "settings_from", "settings_schema", "settings_schema_of"]
