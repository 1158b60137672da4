"""ROS 2 parameter declarations from rl_hil's one declaration of each parameter.

A node passes the :class:`rl_hil.config.parameters.Parameter` tuples it takes (from the dataclasses
that use them) to :func:`declare`; type, range and description of every ``ParameterDescriptor``
follow from them, so the node never repeats a default or a range. rclpy then refuses an
out-of-range ``--ros-args -p`` or ``ros2 param set`` at the edge, and the dataclass checks again.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.node import Node

from rl_hil.config.parameters import Parameter

_TYPES = {
    bool: ParameterType.PARAMETER_BOOL,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
}
_ARRAY_TYPES = {float: ParameterType.PARAMETER_DOUBLE_ARRAY, str: ParameterType.PARAMETER_STRING_ARRAY}


def descriptor(parameter: Parameter) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of one parameter: type, description with unit, range."""
    unit = f" [{parameter.unit}]" if parameter.unit else ""
    item = parameter.item_type
    kind = _ARRAY_TYPES[item] if item is not None else _TYPES[parameter.type]
    kwargs: dict[str, Any] = {"type": kind, "description": parameter.description + unit}
    scalar = item or parameter.type
    if parameter.low is not None or parameter.high is not None:
        # rclpy's ranges are closed: an open low end is the next value above it, and an open side
        # reaches inf only where the declaration takes inf.
        unbounded = math.inf if parameter.allow_inf else sys.float_info.max
        if scalar is float:
            low = -unbounded if parameter.low is None else float(parameter.low)
            if parameter.low_open and parameter.low is not None:
                low = math.nextafter(low, math.inf)
            high = unbounded if parameter.high is None else float(parameter.high)
            kwargs["floating_point_range"] = [FloatingPointRange(from_value=low, to_value=high, step=0.0)]
        elif scalar is int:
            low = -(2**63) if parameter.low is None else int(parameter.low) + int(parameter.low_open)
            high = 2**63 - 1 if parameter.high is None else int(parameter.high)
            kwargs["integer_range"] = [IntegerRange(from_value=low, to_value=high, step=1)]
    if parameter.choices:
        kwargs["additional_constraints"] = "one of: " + ", ".join(parameter.choices)
    return ParameterDescriptor(**kwargs)


def declare(node: Node, parameters: Iterable[Parameter]) -> None:
    """Declare every parameter on ``node`` with its default and descriptor (an array as a list)."""
    for p in parameters:
        default = list(p.default) if isinstance(p.default, tuple) else p.default
        node.declare_parameter(p.name, default, descriptor(p))


def values(node: Node, parameters: Iterable[Parameter]) -> dict[str, Any]:
    """``{name: value}`` of the declared parameters, as the node holds them now (arrays as tuples)."""
    found = {}
    for p in parameters:
        value = node.get_parameter(p.name).value
        found[p.name] = tuple(value) if p.item_type is not None and value is not None else value
    return found
