"""The one declaration of a parameter: checks, YAML values and the docs table follow from it."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import pytest

from rl_hil.config.checks import ConfigError
from rl_hil.config.parameters import (
    check_range,
    check_values,
    declared,
    from_values,
    markdown_table,
    parameter,
    sections,
    union,
)


@dataclass(frozen=True)
class Limits:
    gap_s: float = parameter(0.05, "longest gap", unit="s", low=0.001, high=10.0)
    count: int = parameter(10, "late commands in a row", low=1, high=10_000)
    name: str = parameter("", "a file")
    mode: str = parameter("fast", "how", choices=("fast", "slow"))
    untracked: float = 1.0  # not a parameter: not declared

    def __post_init__(self) -> None:
        check_range(self)


def test_declared_lists_the_fields_with_metadata_in_order():
    names = [p.name for p in declared(Limits)]
    assert names == ["gap_s", "count", "name", "mode"]
    gap = declared(Limits)[0]
    assert (gap.default, gap.unit, gap.low, gap.high, gap.type) == (0.05, "s", 0.001, 10.0, float)


def test_the_dataclass_checks_every_declared_range():
    assert Limits(gap_s=1).gap_s == 1.0 and isinstance(Limits(gap_s=1).gap_s, float)
    with pytest.raises(ConfigError, match=r"Limits.gap_s must lie in \[0.001, 10\]"):
        Limits(gap_s=20.0)
    with pytest.raises(ConfigError, match="Limits.count must be a int"):
        Limits(count=2.5)
    with pytest.raises(ConfigError, match="must be a int"):
        Limits(count=True)
    with pytest.raises(ConfigError, match="one of fast, slow"):
        Limits(mode="medium")
    with pytest.raises(ConfigError, match="finite"):
        Limits(gap_s=float("nan"))


def test_yaml_values_are_checked_and_unknown_names_refused():
    params = declared(Limits)
    assert check_values(params, {"gap_s": 2, "count": 3}) == {"gap_s": 2.0, "count": 3}
    with pytest.raises(ConfigError, match="unknown parameter.*gap_ms"):
        check_values(params, {"gap_ms": 2.0}, owner="policy_node")
    with pytest.raises(ConfigError, match="count must lie in"):
        check_values(params, {"count": 0})


def test_the_docs_table_has_a_row_per_parameter():
    table = markdown_table(declared(Limits)).splitlines()
    assert len(table) == 2 + 4
    assert table[2] == "| `gap_s` | float | 0.05 | [0.001, 10] | s | longest gap |"
    assert table[5] == '| `mode` | str | "fast" | fast / slow |  | how |'


@dataclass(frozen=True)
class Names:
    joints: tuple[str, ...] = parameter(("arm", "pendulum"), "joint names")
    start: tuple[float, ...] = parameter((0.0, 3.0), "start state", unit="rad", low=-4.0, high=4.0)

    def __post_init__(self) -> None:
        check_range(self)


def test_array_parameters_take_lists_check_each_item_and_store_tuples():
    assert Names(start=[1, 2.5]).start == (1.0, 2.5)
    with pytest.raises(ConfigError, match=r"Names.start\[1\] must lie in \[-4, 4\]"):
        Names(start=[0.0, 5.0])
    with pytest.raises(ConfigError, match="Names.joints must be a list of str"):
        Names(joints="arm")
    with pytest.raises(ConfigError, match=r"Names.joints\[1\] must be a str"):
        Names(joints=["arm", 2])
    joints, start = declared(Names)
    assert (joints.type_name, start.type_name, start.item_type) == ("str[]", "float[]", float)
    assert markdown_table([joints]).splitlines()[2] == '| `joints` | str[] | ["arm", "pendulum"] |  |  | joint names |'
    with pytest.raises(TypeError, match="tuple of floats or of strs"):
        parameter((1, 2), "ints are not an array type")


def test_union_merges_repeats_and_refuses_two_different_declarations():
    gap = declared(Limits)[0]
    assert union(declared(Limits), [gap], declared(Names)) == declared(Limits) + declared(Names)
    other = dataclasses.replace(gap, default=0.1)
    with pytest.raises(ConfigError, match="gap_s is declared twice"):
        union(declared(Limits), [other])


def test_from_values_takes_only_the_dataclass_own_parameters():
    limits = from_values(Limits, {"gap_s": 0.5, "joints": ["a", "b"], "mode": "slow"})
    assert limits == Limits(gap_s=0.5, mode="slow")


@dataclass(frozen=True)
class Timing:
    rate_hz: float = parameter(100.0, "a rate: > 0", unit="Hz", low=0.0, low_open=True)
    after_s: float = parameter(float("inf"), "from this time on; inf: never", unit="s", low=0.0, allow_inf=True)
    gain: float = parameter(1.0, "any finite gain", low=0.0)
    times_s: tuple[float, ...] = parameter((0.0, float("inf")), "times, inf: never", unit="s", low=0.0, allow_inf=True)
    limits: Limits = dataclasses.field(default_factory=Limits)  # a nested section, not a parameter

    def __post_init__(self) -> None:
        check_range(self)


def test_an_open_low_end_refuses_the_end_itself():
    assert Timing(rate_hz=1e-9).rate_hz == 1e-9
    with pytest.raises(ConfigError, match=r"Timing.rate_hz must lie in \(0, inf\), got 0.0"):
        Timing(rate_hz=0)
    with pytest.raises(ConfigError, match="Timing.rate_hz must be finite"):
        Timing(rate_hz=float("inf"))
    with pytest.raises(TypeError, match="low_open needs a low end"):
        parameter(1.0, "no low end", low_open=True)


def test_allow_inf_takes_inf_within_the_range_and_never_nan():
    assert Timing().after_s == float("inf") and Timing(after_s=2).after_s == 2.0
    assert Timing(times_s=[1, float("inf")]).times_s == (1.0, float("inf"))
    with pytest.raises(ConfigError, match=r"Timing.after_s must lie in \[0, inf\], got -inf"):
        Timing(after_s=float("-inf"))
    with pytest.raises(ConfigError, match="Timing.after_s must be a number or inf, got nan"):
        Timing(after_s=float("nan"))
    with pytest.raises(ConfigError, match=r"Timing.times_s\[0\] must be a number or inf"):
        Timing(times_s=[float("nan")])
    with pytest.raises(ConfigError, match="Timing.gain must be finite"):
        Timing(gain=float("inf"))
    with pytest.raises(TypeError, match="allow_inf is for a float parameter"):
        parameter(3, "an int cannot be inf", allow_inf=True)


def test_the_docs_table_shows_an_open_end_and_inf():
    rows = markdown_table(declared(Timing)).splitlines()[2:]
    assert rows[0] == "| `rate_hz` | float | 100 | (0, inf) | Hz | a rate: > 0 |"
    assert rows[1] == "| `after_s` | float | inf | [0, inf] | s | from this time on; inf: never |"
    assert rows[2] == "| `gain` | float | 1 | [0, inf) |  | any finite gain |"
    assert rows[3] == "| `times_s` | float[] | [0, inf] | [0, inf] | s | times, inf: never |"


def test_sections_are_the_nested_dataclass_fields_and_not_parameters():
    assert sections(Timing) == {"limits": Limits}
    assert sections(Limits) == {}
    assert [p.name for p in declared(Timing)] == ["rate_hz", "after_s", "gain", "times_s"]


def test_a_node_descriptor_carries_the_declared_range_open_ends_included():
    """rclpy's ranges are closed: (0, 10] becomes [the next float above 0, 10], and a side that takes
    inf reaches inf, so rclpy refuses at the edge what the dataclass would refuse at configure."""
    import math

    from rl_hil.config.parameters import Parameter
    from rl_hil_nodes.parameters import descriptor

    closed = descriptor(Parameter("gap_s", 0.05, "gap", unit="s", low=0.001, high=10.0)).floating_point_range[0]
    assert (closed.from_value, closed.to_value) == (0.001, 10.0)
    opened = descriptor(Parameter("rate_hz", 100.0, "rate", low=0.0, high=10.0, low_open=True)).floating_point_range[0]
    assert 0.0 < opened.from_value < 1e-300 and opened.to_value == 10.0
    forever = descriptor(Parameter("after_s", math.inf, "from", low=0.0, allow_inf=True)).floating_point_range[0]
    assert forever.to_value == math.inf
    count = descriptor(Parameter("count", 3, "count", low=0, high=5, low_open=True)).integer_range[0]
    assert (count.from_value, count.to_value) == (1, 5)
