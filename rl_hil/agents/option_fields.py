"""Option fields under the Reinforcement Learning Toolbox's names: declaring, checking, loading, writing.

Every option of rl_hil is a field of a frozen dataclass with a snake_case name and, in its
metadata, the toolbox's property name (``metadata["toolbox"]``; None for an rl_hil field) and its
meaning (``metadata["doc"]``); :func:`option` declares one. :func:`load_options` builds an options
object from a mapping written with either spelling, so a MATLAB user can paste
``DiscountFactor: 0.99`` and a Python user can write ``discount_factor: 0.99``; :func:`to_mapping`
writes one back. The options themselves live with what they configure: the agents' in
:mod:`rl_hil.agents.options` and :mod:`rl_hil.agents.network_options`, training's in
:mod:`rl_hil.training.options` and :mod:`rl_hil.training.config`.

Two class attributes widen what a mapping may say: ``aliases`` (older toolbox name → field name)
and ``list_shorthand`` (the field a bare list stands for, e.g. a network's ``layers``).

Numbers: a mapping that holds a numeric string for a numeric field (PyYAML's YAML 1.1 reads ``2e6``
and ``1e-4`` -- exponents without a decimal point and sign -- as strings) is rejected with a
message that says so and suggests ``2.0e+6``; strings are never silently parsed. Integer options
accept integral floats (``ExperienceBufferLength: 2e6`` is 2000000).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import field
from typing import Any, TypeVar, Union

from rl_hil.config.checks import ConfigError

T = TypeVar("T")


def option(default: Any = dataclasses.MISSING, *, toolbox: str | None, doc: str, factory: Any = None) -> Any:
    """A dataclass field carrying its toolbox name (None: an rl_hil field) and its meaning."""
    metadata = {"toolbox": toolbox, "doc": doc}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


# --------------------------------------------------------------------------------------------------
# Checks of one field (the range checks shared with other configs are in rl_hil.config.checks)


def qualified(owner: object, name: str) -> str:
    """``Class.field``, the name an error message gives."""
    return f"{type(owner).__name__}.{name}"


def require_bool(owner: object, *names: str) -> None:
    for name in names:
        if not isinstance(getattr(owner, name), bool):
            raise ConfigError(f"{qualified(owner, name)} must be true or false, got {getattr(owner, name)!r}")


def require_number(owner: object, name: str, *, allow_inf: bool = False) -> float:
    value = getattr(owner, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{qualified(owner, name)} must be a number, got {value!r}")
    if math.isnan(value) or (math.isinf(value) and not allow_inf):
        raise ConfigError(f"{qualified(owner, name)} must be finite, got {value!r}")
    return float(value)


def canonical_choice(owner: object, name: str, choices: tuple[str, ...]) -> None:
    """Match ``choices`` case-insensitively (the toolbox does) and store the canonical spelling."""
    value = getattr(owner, name)
    if isinstance(value, str):
        for choice in choices:
            if value.lower() == choice.lower():
                object.__setattr__(owner, name, choice)
                return
    raise ConfigError(f"{qualified(owner, name)} must be one of {choices}, got {value!r}")


def require_instance(owner: object, name: str, cls: type) -> None:
    if not isinstance(getattr(owner, name), cls):
        raise ConfigError(f"{qualified(owner, name)} must be a {cls.__name__}, got {getattr(owner, name)!r}")


def require_threshold(owner: object, name: str) -> None:
    """A gradient clipping threshold: > 0, inf meaning no clipping."""
    if require_number(owner, name, allow_inf=True) <= 0:
        raise ConfigError(f"{qualified(owner, name)} must be > 0 (inf: no clipping)")


# --------------------------------------------------------------------------------------------------
# Loading from a mapping and writing back


_NUMERIC_STRING = re.compile(
    r"^\s*[-+]?(?:\d[\d_]*\.?[\d_]*|\.\d[\d_]*)(?:[eE][-+]?\d+)?\s*$|^\s*[-+]?\.?inf\s*$", re.I
)


def _field_kinds(cls: type) -> dict[str, tuple[type, ...]]:
    """Field name → the plain types its annotation allows (``float | None`` → (float, NoneType))."""
    hints = typing.get_type_hints(cls)
    kinds: dict[str, tuple[type, ...]] = {}
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        origin = typing.get_origin(hint)
        if origin is Union or origin is types.UnionType:
            kinds[f.name] = tuple(a for a in typing.get_args(hint) if isinstance(a, type))
        else:
            kinds[f.name] = (origin or hint,) if isinstance(origin or hint, type) else ()
    return kinds


def coerce_scalar(where: str, kinds: tuple[type, ...], value: Any) -> Any:
    """Integral floats into int fields, ints into float fields; numeric strings are refused with advice."""
    numeric = int in kinds or float in kinds
    if not numeric:
        return value
    if isinstance(value, str) and _NUMERIC_STRING.match(value):
        raise ConfigError(
            f"{where} must be a number, got the string {value!r}. PyYAML reads exponent numbers without a "
            f"decimal point and signed exponent (2e6, 1e-4) as text: write 2.0e+6 / 1.0e-4, or load the "
            f"file with rl_hil.training.config.load_yaml (load_train_config does), which reads 2e6 as a number"
        )
    if isinstance(value, bool):
        return value
    if int in kinds and isinstance(value, float) and value.is_integer():
        return int(value)
    if float in kinds and int not in kinds and isinstance(value, int):
        return float(value)
    return value


def _key_map(cls: type) -> dict[str, str]:
    """Accepted key → field name: field names, toolbox names and the class's aliases."""
    keys: dict[str, str] = {}
    for f in dataclasses.fields(cls):
        keys[f.name] = f.name
        if f.metadata.get("toolbox"):
            keys[f.metadata["toolbox"]] = f.name
    keys.update(getattr(cls, "aliases", {}))
    return keys


def _given_fields(cls: type, values: Mapping[str, Any], where: str) -> dict[str, str]:
    """Field name → the key of ``values`` that sets it; unknown keys and two keys for one field raise."""
    keys = _key_map(cls)
    unknown = [k for k in values if k not in keys]
    if unknown:
        known = sorted({f.metadata.get("toolbox") or f.name for f in dataclasses.fields(cls)})
        raise ConfigError(f"{where} has no option(s) {unknown}; known: {known} (or their snake_case field names)")
    given: dict[str, str] = {}
    for key in values:
        name = keys[key]
        if name in given:
            raise ConfigError(f"{where}: {given[name]!r} and {key!r} both set {name}; give one of them")
        given[name] = key
    return given


def load_options(cls: type[T], values: Any, *, base: T | None = None, where: str | None = None) -> T:
    """Build options class ``cls`` from a mapping of toolbox names and/or field names.

    Nested option objects take nested mappings, merged onto ``base`` (default ``cls()``) field by
    field; a class with a ``list_shorthand`` (a network's layers) also takes a bare list. An
    instance of ``cls`` is returned as it is, ``None`` gives ``base``. Unknown keys, and two keys
    naming the same field (e.g. ``DiscountFactor`` and ``discount_factor``, or ``Variance`` and
    ``StandardDeviation``), raise :class:`ConfigError` naming them; range checks are the dataclass's
    own and name the field.
    """
    where = where or cls.__name__
    if isinstance(values, cls):
        return values
    start = base if base is not None else cls()
    if values is None:
        return start
    shorthand = getattr(cls, "list_shorthand", None)
    if shorthand and isinstance(values, Sequence) and not isinstance(values, (str, bytes)):
        values = {shorthand: values}
    if not isinstance(values, Mapping):
        expected = f"a {shorthand.removesuffix('s')} list or a mapping" if shorthand else "a mapping of options"
        raise ConfigError(f"{where} expects {expected}, got {type(values).__name__} {values!r}")
    kinds = _field_kinds(cls)
    changes: dict[str, Any] = {}
    for name, key in _given_fields(cls, values, where).items():
        value = values[key]
        current = getattr(start, name)
        sub_where = f"{where}.{name}"
        if dataclasses.is_dataclass(current):
            value = load_options(type(current), value, base=current, where=sub_where)
        else:
            value = coerce_scalar(sub_where, kinds[name], value)
        changes[name] = value
    try:
        return dataclasses.replace(start, **changes)  # type: ignore[type-var]
    except ConfigError as exc:
        if where == cls.__name__:
            raise
        raise ConfigError(f"{where}: {exc}") from None
    except TypeError as exc:  # a value of a type __post_init__ did not anticipate
        raise ConfigError(f"{where}: {exc}") from None


def to_mapping(options: Any, *, toolbox_names: bool = False) -> dict[str, Any]:
    """Options object → plain nested dict (lists, floats, str), e.g. for a checkpoint or YAML.

    ``toolbox_names=True`` writes toolbox names where a field has one. ``load_options`` of the
    result gives an equal object.
    """
    out: dict[str, Any] = {}
    for f in dataclasses.fields(options):
        key = (f.metadata.get("toolbox") or f.name) if toolbox_names else f.name
        value = getattr(options, f.name)
        if dataclasses.is_dataclass(value):
            value = to_mapping(value, toolbox_names=toolbox_names)
        elif isinstance(value, tuple):
            value = [dict(v) if isinstance(v, Mapping) else v for v in value]
        elif isinstance(value, Mapping):
            value = copy.deepcopy(dict(value))
        out[key] = value
    return out


__all__ = [
    "canonical_choice",
    "coerce_scalar",
    "load_options",
    "option",
    "require_bool",
    "require_instance",
    "require_number",
    "require_threshold",
    "qualified",
    "to_mapping",
]
