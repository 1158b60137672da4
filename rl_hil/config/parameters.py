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

The range is closed, ``[low, high]``; ``None`` leaves a side open. The dataclass's own ``__post_init__``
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

    @property
    def type(self) -> type:
        """bool, int, float or str: the type of the default (an int default means an integer parameter)."""
        return type(self.default)

    def check(self, value: Any, owner: str = "") -> Any:
        """``value`` as this parameter's type, or :class:`ConfigError` naming ``owner.name``."""
        where = f"{owner}.{self.name}" if owner else self.name
        kind = self.type
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if kind is bool or isinstance(value, bool):
            if not isinstance(value, bool) or kind is not bool:
                raise ConfigError(f"{where} must be a {kind.__name__}, got {value!r}")
            return value
        if not isinstance(value, kind):
            raise ConfigError(f"{where} must be a {kind.__name__}, got {value!r}")
        if kind is float and not math.isfinite(value):
            raise ConfigError(f"{where} must be finite, got {value!r}")
        if self.low is not None and value < self.low or self.high is not None and value > self.high:
            raise ConfigError(f"{where} must lie in {self.range_text()}, got {value!r}")
        if self.choices and value not in self.choices:
            raise ConfigError(f"{where} must be one of {', '.join(self.choices)}; got {value!r}")
        return value

    def range_text(self) -> str:
        """``[low, high]`` with ``-inf``/``inf`` for an open side; the choices for a string."""
        if self.choices:
            return " / ".join(self.choices)
        if self.low is None and self.high is None:
            return ""
        low = "-inf" if self.low is None else _number_text(self.low)
        high = "inf" if self.high is None else _number_text(self.high)
        return f"[{low}, {high}]"


def parameter(
    default: Any,
    description: str,
    *,
    unit: str = "",
    low: float | None = None,
    high: float | None = None,
    choices: tuple[str, ...] = (),
) -> Any:
    """A dataclass field with ``default`` that declares a user-settable parameter (see the module)."""
    if type(default) not in _TYPES:
        raise TypeError(f"a parameter's default must be bool, int, float or str, got {default!r}")
    info = Parameter("", default, description, unit, low, high, tuple(choices))
    return dataclasses.field(default=default, metadata={METADATA_KEY: info})


def declared(cls: Any) -> tuple[Parameter, ...]:
    """The parameters a dataclass (or instance) declares, in field order, with their names filled in."""
    found = []
    for f in dataclasses.fields(cls):
        info = f.metadata.get(METADATA_KEY)
        if info is not None:
            found.append(dataclasses.replace(info, name=f.name))
    return tuple(found)


def check_range(owner: Any) -> None:
    """Check every declared field of a dataclass instance (``__post_init__`` calls this)."""
    name = type(owner).__name__
    for p in declared(owner):
        value = p.check(getattr(owner, p.name), name)
        if value is not getattr(owner, p.name):  # an int given for a float: store the float
            object.__setattr__(owner, p.name, value)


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
        default = f'"{p.default}"' if isinstance(p.default, str) else _number_text(p.default)
        meaning = p.description.replace("|", "\\|")
        rows.append(f"| `{p.name}` | {p.type.__name__} | {default} | {p.range_text()} | {p.unit} | {meaning} |")
    return "\n".join(rows) + "\n"


def _number_text(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)
