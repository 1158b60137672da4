"""One declaration per parameter: a dataclass field that carries its default, range, unit and meaning.

A node parameter, a safety limit or a device setting is declared once, as a field of the frozen
dataclass that uses it::

    @dataclass(frozen=True)
    class SafetyLimits:
        deadline_s: float = parameter(0.01, "a command older than this is late: counted", unit="s", low=1e-4, high=1.0)

From that one declaration follow:

- the ROS 2 parameter declarations of a node (``rl_hil_nodes.parameters.declare``: type, range and
  description of each ``ParameterDescriptor``);
- the checks of a YAML file's values (:func:`check_values`: unknown names, wrong types, out of range);
- the tables in the docs (:func:`markdown_table`), which a test holds against the files.

The range is closed, ``[low, high]``; ``None`` leaves a side open. ``low_open`` excludes the low end,
``(low, high]``, for a rate or a period that must be > 0 (a node's rclpy range is closed: there the
dataclass refuses ``low`` itself). A float must be finite unless ``allow_inf``: ``inf`` meaning
"never", as a fault's start time (NaN is refused always). The dataclass's own ``__post_init__``
still checks relations between fields (``hard_deadline_s >= deadline_s``); :func:`check_range` is the
one range check a ``__post_init__`` calls for every declared field.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from rl_hil.config.checks import ConfigError

METADATA_KEY = "rl_hil.parameter"
"""Key of a field's metadata under which :func:`parameter` stores its :class:`Parameter`."""

_TYPES = (bool, int, float, str)
_ARRAY_ITEM_TYPES = (float, str)
"""Item types of an array parameter (a tuple default): ROS 2 ``double[]`` and ``string[]``."""


@dataclass(frozen=True)
class Parameter:
    """What a user may set: name, type, default, closed range, unit and one line of meaning."""

    name: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    low_open: bool = False
    """The range excludes ``low``: ``(low, high]``."""
    allow_inf: bool = False
    """A float may be ``inf`` or ``-inf`` (still within the range); NaN never."""

    @property
    def type(self) -> type:
        """bool, int, float, str or tuple: the type of the default (an int default means an integer
        parameter, a tuple an array of :attr:`item_type`)."""
        return type(self.default)

    @property
    def item_type(self) -> type | None:
        """float or str for an array parameter (the type of its default's items), else None."""
        if not isinstance(self.default, tuple):
            return None
        return type(self.default[0]) if self.default else str

    @property
    def type_name(self) -> str:
        """``bool``, ``int``, ``float``, ``str``, ``float[]`` or ``str[]``."""
        item = self.item_type
        return f"{item.__name__}[]" if item is not None else self.type.__name__

    def check(self, value: Any, owner: str = "") -> Any:
        """``value`` as this parameter's type, or :class:`ConfigError` naming ``owner.name``.

        An array parameter takes a list or tuple and returns a tuple; each item is checked as a
        scalar of the item type against the same range."""
        where = f"{owner}.{self.name}" if owner else self.name
        item = self.item_type
        if item is not None:
            if not isinstance(value, (list, tuple)):
                raise ConfigError(f"{where} must be a list of {item.__name__}, got {value!r}")
            return tuple(
                dataclasses.replace(self, name=f"{self.name}[{i}]", default=item()).check(entry, owner)
                for i, entry in enumerate(value)
            )
        kind = self.type
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if kind is bool or isinstance(value, bool):
            if not isinstance(value, bool) or kind is not bool:
                raise ConfigError(f"{where} must be a {kind.__name__}, got {value!r}")
            return value
        if not isinstance(value, kind):
            raise ConfigError(f"{where} must be a {kind.__name__}, got {value!r}")
        if kind is float and not math.isfinite(value) and not (self.allow_inf and math.isinf(value)):
            raise ConfigError(f"{where} must be {'a number or inf' if self.allow_inf else 'finite'}, got {value!r}")
        below = self.low is not None and (value <= self.low if self.low_open else value < self.low)
        if below or self.high is not None and value > self.high:
            raise ConfigError(f"{where} must lie in {self.range_text()}, got {value!r}")
        if self.choices and value not in self.choices:
            raise ConfigError(f"{where} must be one of {', '.join(self.choices)}; got {value!r}")
        return value

    def range_text(self) -> str:
        """``[low, high]``; an open side is ``(-inf`` or ``inf)``, or ``[-inf`` / ``inf]`` where
        ``allow_inf`` takes it; ``(low`` when ``low_open``. The choices for a string."""
        if self.choices:
            return " / ".join(self.choices)
        if self.low is None and self.high is None:
            return ""
        if self.low is None:
            low = "[-inf" if self.allow_inf else "(-inf"
        else:
            low = ("(" if self.low_open else "[") + _number_text(self.low)
        if self.high is None:
            high = "inf]" if self.allow_inf else "inf)"
        else:
            high = _number_text(self.high) + "]"
        return f"{low}, {high}"


def parameter(
    default: Any,
    description: str,
    *,
    unit: str = "",
    low: float | None = None,
    high: float | None = None,
    choices: tuple[str, ...] = (),
    low_open: bool = False,
    allow_inf: bool = False,
) -> Any:
    """A dataclass field with ``default`` that declares a user-settable parameter (see the module)."""
    if low_open and low is None:
        raise TypeError("low_open needs a low end")
    if isinstance(default, tuple):
        kinds = {type(item) for item in default}
        if len(kinds) > 1 or not kinds <= set(_ARRAY_ITEM_TYPES):
            raise TypeError(f"an array parameter's default must be a tuple of floats or of strs, got {default!r}")
    elif type(default) not in _TYPES:
        raise TypeError(f"a parameter's default must be bool, int, float, str or a tuple, got {default!r}")
    info = Parameter("", default, description, unit, low, high, tuple(choices), low_open, allow_inf)
    if allow_inf and float not in (info.type, info.item_type):
        raise TypeError(f"allow_inf is for a float parameter, got the default {default!r}")
    return dataclasses.field(default=default, metadata={METADATA_KEY: info})


def declared(cls: Any) -> tuple[Parameter, ...]:
    """The parameters a dataclass (or instance) declares, in field order, with their names filled in."""
    found = []
    for f in dataclasses.fields(cls):
        info = f.metadata.get(METADATA_KEY)
        if info is not None:
            found.append(dataclasses.replace(info, name=f.name))
    return tuple(found)


MAPPING_KEY = "rl_hil.mapping"
"""Key of a field's metadata under which :func:`mapping` stores its one line of meaning."""


def mapping(description: str) -> Any:
    """A field that holds a free mapping its dataclass checks itself (a rig's plant parameters):
    not a node parameter (rclpy has no mapping type), a nested mapping in a YAML file, listed in the
    docs by :func:`mappings` with ``description``. Default: empty."""
    return dataclasses.field(default_factory=dict, metadata={MAPPING_KEY: description})


def mappings(cls: Any) -> dict[str, str]:
    """The :func:`mapping` fields of a dataclass, ``{field name: description}``, in field order."""
    return {f.name: f.metadata[MAPPING_KEY] for f in dataclasses.fields(cls) if MAPPING_KEY in f.metadata}


def sections(cls: Any) -> dict[str, type]:
    """The nested dataclass fields of a dataclass (a YAML file's nested mappings, such as a board's
    ``faults:``), ``{field name: dataclass}``, in field order; a nested section is not a parameter."""
    return {
        f.name: f.default_factory  # type: ignore[misc]
        for f in dataclasses.fields(cls)
        if METADATA_KEY not in f.metadata and isinstance(f.default_factory, type) and dataclasses.is_dataclass(f.default_factory)
    }


def check_range(owner: Any) -> None:
    """Check every declared field of a dataclass instance (``__post_init__`` calls this)."""
    name = type(owner).__name__
    for p in declared(owner):
        value = p.check(getattr(owner, p.name), name)
        if value is not getattr(owner, p.name):  # an int given for a float: store the float
            object.__setattr__(owner, p.name, value)


def union(*groups: Iterable[Parameter]) -> tuple[Parameter, ...]:
    """The parameters of several dataclasses as one set (a node's), in order.

    A name may come twice only with the same declaration (two configs fed from one node parameter);
    a name declared twice differently is a :class:`ConfigError`: one parameter, one declaration.
    """
    merged: dict[str, Parameter] = {}
    for group in groups:
        for p in group:
            if p.name in merged and merged[p.name] != p:
                raise ConfigError(f"parameter {p.name} is declared twice, differently: {merged[p.name]} and {p}")
            merged.setdefault(p.name, p)
    return tuple(merged.values())


def from_values(cls: type, values: Mapping[str, Any]) -> Any:
    """``cls(...)`` from the entries of ``values`` that are parameters ``cls`` declares (a node's
    values hold several dataclasses' parameters; each takes its own, the others are ignored)."""
    return cls(**{p.name: values[p.name] for p in declared(cls) if p.name in values})


def defaults(parameters: Iterable[Parameter]) -> dict[str, Any]:
    """``{name: default}``."""
    return {p.name: p.default for p in parameters}


def check_values(parameters: Iterable[Parameter], values: Mapping[str, Any], owner: str = "") -> dict[str, Any]:
    """The values of a YAML mapping checked against the declarations: every name known, typed, in range.

    Returns the checked values (ints widened to floats where the parameter is a float). Raises
    :class:`ConfigError` listing every unknown name at once (a typo must not be ignored silently).
    """
    table = {p.name: p for p in parameters}
    unknown = sorted(set(values) - set(table))
    if unknown:
        where = f"{owner}: " if owner else ""
        raise ConfigError(f"{where}unknown parameter(s) {', '.join(unknown)}; known: {', '.join(sorted(table))}")
    return {name: table[name].check(value, owner) for name, value in values.items()}


def markdown_table(parameters: Iterable[Parameter]) -> str:
    """The docs table of a set of parameters: name, type, default, range, unit, meaning."""
    rows = ["| name | type | default | range | unit | meaning |", "| --- | --- | --- | --- | --- | --- |"]
    for p in parameters:
        meaning = p.description.replace("|", "\\|")
        rows.append(f"| `{p.name}` | {p.type_name} | {_value_text(p.default)} | {p.range_text()} | {p.unit} | {meaning} |")
    return "\n".join(rows) + "\n"


def _value_text(value: Any) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_value_text(item) for item in value) + "]"
    return _number_text(value)


def _number_text(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)
