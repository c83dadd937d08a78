"""One configuration schema: typed, ranged, described fields, their one error, and YAML reading.

Patient and device files, exercise files, the simulated plant's settings and every node's
declared parameters are checked by the same `Field`, so a value that is missing, of the wrong
type, not finite or out of range fails the same way everywhere: one line naming the source, the
field, the value and what is allowed (`ConfigError`), never a traceback. The nodes turn a field
into a ROS ``ParameterDescriptor`` (`exo_ros.nodes.params.ParamSpec`), so ``ros2 param
describe`` shows the range the file validation uses, and docs/parameters.md is generated from
the same tables. No ROS import here: the core and the CLIs use it too.

Example:
    >>> mass = Field("patient.mass_kg", float, "body mass", unit="kg", lo=20.0, hi=250.0)
    >>> mass.check(65, "p.yaml")
    65.0
    >>> mass.problem(300.0)
    '300 outside the allowed range [20, 250]'
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from exo_ros.errors import ExoError

__all__ = [
    "REQUIRED",
    "ConfigError",
    "Field",
    "Section",
    "config_error",
    "flatten",
    "format_value",
    "parameters_of",
    "parse_yaml",
    "read_parameters_file",
    "read_yaml",
    "refuse_unknown",
]


class ConfigError(ExoError, ValueError):
    """A configuration value is missing or invalid; the message names source, key and range."""


class _Required:
    """The default of a field that must be given (a value of its own: None may be a default)."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "REQUIRED"


#: `Field.default` of a field without a default: a missing value is an error.
REQUIRED: Final = _Required()

#: The value types a field can hold (ROS parameter types: bool, integer, double, string, arrays).
KINDS = (bool, int, float, str, list)


def format_value(value: Any) -> str:
    """A value as an error message shows it: numbers short (``650``, ``0.25``) unless that
    would hide a digit (``2.0000001``, never ``2`` beside a bound of 2), others as repr.
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    short = f"{value:g}"
    return short if not math.isfinite(value) or float(short) == value else repr(value)


def config_error(source: str, key: str, message: str) -> ConfigError:
    """``source: key: message`` (either part left out when empty) as a ConfigError."""
    return ConfigError(": ".join(part for part in (source, key, message) if part))


@dataclass(frozen=True, slots=True)
class Field:
    """One configuration value: name, type, description, unit, default and what is allowed.

    Bounds are inclusive unless `lo_open`/`hi_open` (``(0, 5]``: zero refused); None = no
    bound. `choices` lists the strings a str field accepts; `nonempty` refuses ``""``. A float
    field takes an int (``65`` → ``65.0``), an int field an integral float (``1e6`` written
    ``1.0e6``); bool is never a number, NaN and ±inf are never accepted.
    """

    name: str
    kind: type
    description: str
    default: Any = REQUIRED
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] | None = None
    nonempty: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise TypeError(f"{self.name}: kind {self.kind!r} is not one of "
                            f"{', '.join(k.__name__ for k in KINDS)}")
        if (self.lo is not None or self.hi is not None) and self.kind not in (int, float):
            raise TypeError(f"{self.name}: a range needs an int or float field")
        if self.lo is not None and self.hi is not None and not self.lo <= self.hi:
            raise ValueError(f"{self.name}: range [{self.lo:g}, {self.hi:g}] is empty")
        if self.choices is not None and self.kind is not str:
            raise TypeError(f"{self.name}: choices need a str field")

    @property
    def required(self) -> bool:
        """No default: a missing value is an error."""
        return self.default is REQUIRED

    @property
    def range(self) -> tuple[float, float] | None:
        """(lo, hi) with ±inf for a missing side, None for a field without bounds."""
        if self.lo is None and self.hi is None:
            return None
        return (-math.inf if self.lo is None else self.lo,
                math.inf if self.hi is None else self.hi)

    def allowed(self) -> str:
        """What the field accepts, as the messages and the docs say it: ``[0, 15]``, ``(0, 5]``,
        ``one of left, right``; empty when any value of its type is.
        """
        if self.choices:
            return "one of " + ", ".join(self.choices)
        bounds = self.range
        if bounds is None:
            return ""
        left = "(" if self.lo_open or self.lo is None else "["
        right = ")" if self.hi_open or self.hi is None else "]"
        lo, hi = (str(int(b)) if self.kind is int and math.isfinite(b) else f"{b:g}"
                  for b in bounds)
        return f"{left}{lo}, {hi}{right}"

    def problem(self, value: Any) -> str:
        """Why `value` is refused, naming the value and what is allowed; empty when accepted.

        The field's name is not in it (the caller adds source and name: `check`, `ParamSpec`).
        """
        if self.kind in (int, float):
            if isinstance(value, bool) or not isinstance(value, int | float):
                kind = "an integer" if self.kind is int else "a number"
                return f"expected {kind}, got {value!r}"
            if not math.isfinite(value):
                return f"must be finite, got {value}"
            if self.kind is int and int(value) != value:
                return f"expected an integer, got {value!r}"
            lo, hi = self.range or (-math.inf, math.inf)
            if value < lo or value > hi or (self.lo_open and value == lo) or (
                    self.hi_open and value == hi):
                return f"{format_value(value)} outside the allowed range {self.allowed()}"
            return ""
        if self.kind is bool:
            return "" if isinstance(value, bool) else f"expected true or false, got {value!r}"
        if self.kind is str:
            if not isinstance(value, str):
                return f"expected a string, got {value!r}"
            if self.nonempty and not value.strip():
                return f"expected a non-empty string, got {value!r}"
            if self.choices is not None and value not in self.choices:
                return f"{value!r} is not {self.allowed()}"
            return ""
        if not isinstance(value, list | tuple):
            return f"expected a list, got {value!r}"
        return ""

    def convert(self, value: Any) -> Any:
        """An accepted value in the field's type (int → float, integral float → int)."""
        if self.kind is float:
            return float(value)
        if self.kind is int:
            return int(value)
        if self.kind is list:
            return list(value)
        return value

    def check(self, value: Any, source: str = "") -> Any:
        """`value` converted to the field's type, or ConfigError ``source: name: problem``."""
        problem = self.problem(value)
        if problem:
            raise config_error(source, self.name, problem)
        return self.convert(value)

    def take(self, params: Mapping[str, Any], source: str = "", key: str | None = None) -> Any:
        """The checked value of ``params[key or name]``; the default when absent, ConfigError
        naming the field (and what it is) when absent and required.
        """
        key = self.name if key is None else key
        if key not in params:
            if self.required:
                what = f" ({self.description})" if self.description else ""
                raise config_error(source, key, f"missing{what}")
            return self.default
        problem = self.problem(params[key])
        if problem:
            raise config_error(source, key, problem)
        return self.convert(params[key])


def refuse_unknown(keys: Iterable[Any], known: Collection[str], source: str,
                   where: str = "") -> None:
    """ConfigError on the first key (sorted) not in `known`: a typo would otherwise silently
    use a default. `where` prefixes the key (``ex1.knee.frequencey``).
    """
    for key in sorted(map(str, keys)):
        if key not in known:
            raise config_error(source, f"{where}.{key}" if where else key,
                               "unknown key (check the spelling)")


class Section:
    """One YAML mapping read field by field, every error naming ``source: where.key``; keys
    no field read are refused by `finish`.
    """

    def __init__(self, source: str, where: str, data: Any) -> None:
        self.source, self.where = source, where
        if not isinstance(data, Mapping):
            raise self.error("", f"expected a mapping, got {data!r}")
        self.data: Mapping[Any, Any] = data
        self.used: set[str] = set()

    def error(self, key: str, message: str) -> ConfigError:
        """A ConfigError naming ``where.key`` (``where`` alone for an empty key)."""
        name = f"{self.where}.{key}" if key and self.where else key or self.where
        return config_error(self.source, name, message)

    def __contains__(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = None) -> Any:
        """The value as written (marked as read), for what a `Field` cannot say."""
        self.used.add(key)
        return self.data.get(key, default)

    def get(self, field: Field) -> Any:
        """`field`'s checked value in this mapping (marked as read)."""
        if field.name in self.data:
            self.used.add(field.name)
        elif field.required:
            raise self.error(field.name, "missing")
        else:
            return field.default
        problem = field.problem(self.data[field.name])
        if problem:
            raise self.error(field.name, problem)
        return field.convert(self.data[field.name])

    def finish(self) -> None:
        """Refuse keys no field read."""
        refuse_unknown(self.data, self.used, self.source, self.where)


# ----- YAML -----------------------------------------------------------------------------------

def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested YAML mapping → flat ROS parameter names (``a: {b: 1}`` → ``a.b``)."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def read_yaml(path: str | Path) -> Any:
    """A YAML file's document; ConfigError naming the file (and the line) instead of a
    traceback when it cannot be read or parsed.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return parse_yaml(text, str(path))


def parse_yaml(text: str, source: str) -> Any:
    """A YAML document from text (a patient file stored in a bag, ...); ConfigError naming
    `source` (and the line) when it does not parse.
    """
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(f"{source}: not valid YAML{where}") from None


def read_parameters_file(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """Flat parameters of a ROS 2 params YAML: the ``/**`` section, then the node's own section.

    Raises ConfigError (never a YAML traceback) for unreadable or malformed files.
    """
    return parameters_of(read_yaml(path), str(path), node_name)


def parameters_of(document: Any, source: str, node_name: str | None = None) -> dict[str, Any]:
    """Flat parameters of a parsed ROS 2 params document (see `read_parameters_file`)."""
    if not isinstance(document, Mapping):
        raise ConfigError(f"{source}: expected a mapping with '/**: ros__parameters:'")
    params: dict[str, Any] = {}
    sections = ["/**"] + ([node_name, "/" + node_name] if node_name else [])
    found = False
    for section in sections:
        block = document.get(section)
        if block is None:
            continue
        if not isinstance(block, Mapping) or not isinstance(block.get("ros__parameters"), Mapping):
            raise ConfigError(f"{source}: {section}: expected a 'ros__parameters:' mapping")
        params.update(flatten(block["ros__parameters"]))
        found = True
    if not found:
        raise ConfigError(f"{source}: no '/**: ros__parameters:' section")
    return params
