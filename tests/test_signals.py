"""Reference signals: each kind, seeded randomness, ranges, values, config validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rl_hil.config.checks import ConfigError
from rl_hil.envs.signals import (
    REFERENCE_KINDS,
    PiecewiseConstant,
    Ramp,
    ReferenceConfig,
    Sine,
    Step,
    build_reference,
    random_steps,
)


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


@pytest.mark.parametrize(
    ("kind", "cls"), [("step", Step), ("random_steps", PiecewiseConstant), ("sine", Sine), ("ramp", Ramp)]
)
def test_each_kind_builds_its_signal(kind: str, cls: type) -> None:
    reference = build_reference(ReferenceConfig(kind=kind), _rng())
    assert isinstance(reference, cls)
    t = np.linspace(0.0, 60.0, 601)
    values = np.asarray(reference(t))
    assert values.shape == t.shape
    assert np.all(np.isfinite(values))


def test_kinds_listed() -> None:
    assert set(REFERENCE_KINDS) == {"step", "random_steps", "sine", "ramp"}


def test_random_steps_same_seed_identical_different_seed_different() -> None:
    config = ReferenceConfig(kind="random_steps")
    a, b = build_reference(config, _rng(7)), build_reference(config, _rng(7))
    c = build_reference(config, _rng(8))
    assert a == b
    t = np.arange(6001) * 0.01
    np.testing.assert_array_equal(a(t), b(t))
    assert not np.array_equal(a(t), c(t))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    amplitude_min=st.floats(-5.0, 5.0),
    amplitude_span=st.floats(0.0, 5.0),
    hold_min_s=st.floats(0.05, 3.0),
    hold_span_s=st.floats(0.0, 3.0),
    duration_s=st.floats(1.0, 60.0),
)
def test_random_steps_levels_and_holds_within_range_and_cover_the_duration(
    seed: int, amplitude_min: float, amplitude_span: float, hold_min_s: float, hold_span_s: float, duration_s: float
) -> None:
    config = ReferenceConfig(
        kind="random_steps",
        amplitude_min=amplitude_min,
        amplitude_max=amplitude_min + amplitude_span,
        hold_min_s=hold_min_s,
        hold_max_s=hold_min_s + hold_span_s,
        duration_s=duration_s,
    )
    signal = build_reference(config, _rng(seed))
    assert isinstance(signal, PiecewiseConstant)
    levels = np.array(signal.levels)
    times = np.array(signal.switch_times_s)
    assert np.all(levels >= config.amplitude_min) and np.all(levels <= config.amplitude_max)
    assert times[0] == 0.0
    holds = np.diff(times)
    assert np.all(holds >= config.hold_min_s - 1e-9) and np.all(holds <= config.hold_max_s + 1e-9)
    # The last switch is before the end and its level holds at least to the end.
    assert times[-1] < config.duration_s
    assert times[-1] + config.hold_max_s >= config.duration_s
    t = np.linspace(0.0, config.duration_s, 257)
    values = signal(t)
    assert np.all(np.isin(values, levels))


def test_default_random_steps_cover_60_s() -> None:
    signal = build_reference(ReferenceConfig(kind="random_steps"), _rng(3))
    assert signal.switch_times_s[-1] < 60.0 <= signal.switch_times_s[-1] + 3.0
    assert len(signal.levels) >= 20  # 60 s of 1–3 s holds
    values = signal(np.array([0.0, 30.0, 59.99, 60.0, 100.0]))
    assert np.all((values >= 0.1) & (values <= 1.1))
    assert values[-1] == signal.levels[-1]


def test_random_steps_function_takes_explicit_ranges() -> None:
    signal = random_steps(_rng(1), duration_s=10.0, amplitude_range=(2.0, 2.0), hold_range_s=(0.5, 0.5))
    assert signal.levels == (2.0,) * 20
    np.testing.assert_allclose(signal.switch_times_s, np.arange(20) * 0.5)


def test_piecewise_constant_values_and_boundaries() -> None:
    signal = PiecewiseConstant((0.0, 1.0, 2.5), (0.3, 0.7, 0.1))
    t = np.array([-1.0, 0.0, 0.999, 1.0, 2.499, 2.5, 100.0])
    np.testing.assert_array_equal(signal(t), [0.3, 0.3, 0.3, 0.7, 0.7, 0.1, 0.1])


@pytest.mark.parametrize(
    ("times", "levels"), [((0.0, 1.0), (1.0,)), ((), ()), ((0.5,), (1.0,)), ((0.0, 2.0, 1.0), (1.0, 2.0, 3.0))]
)
def test_piecewise_constant_rejects_inconsistent_switches(times: tuple, levels: tuple) -> None:
    with pytest.raises(ConfigError, match="PiecewiseConstant"):
        PiecewiseConstant(times, levels)


def test_step_values() -> None:
    signal = build_reference(ReferenceConfig(kind="step", amplitude=0.8, time_s=1.5), _rng())
    np.testing.assert_array_equal(signal(np.array([0.0, 1.49, 1.5, 10.0])), [0.0, 0.0, 0.8, 0.8])
    assert float(signal(1.5)) == 0.8


def test_sine_values() -> None:
    signal = build_reference(ReferenceConfig(kind="sine", amplitude=0.4, frequency_hz=0.5, offset=0.6), _rng())
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0])  # quarter periods of a 2 s sine
    np.testing.assert_allclose(signal(t), [0.6, 1.0, 0.6, 0.2, 0.6], atol=1e-12)
    assert float(signal(0.25)) == pytest.approx(0.6 + 0.4 * math.sin(math.pi / 4), rel=1e-12)


def test_ramp_values() -> None:
    config = ReferenceConfig(kind="ramp", slope=0.5, amplitude=1.0, time_s=1.0, offset=0.2)
    signal = build_reference(config, _rng())
    t = np.array([0.0, 1.0, 1.4, 2.0, 2.6, 3.0, 10.0])
    np.testing.assert_allclose(signal(t), [0.2, 0.2, 0.4, 0.7, 1.0, 1.0, 1.0], atol=1e-12)


def test_falling_ramp_values() -> None:
    signal = Ramp(slope=-1.0, final=0.0, time_s=0.0, initial=1.0)
    np.testing.assert_allclose(signal(np.array([0.0, 0.25, 1.0, 2.0])), [1.0, 0.75, 0.0, 0.0])


def test_deterministic_kinds_ignore_the_generator() -> None:
    for kind in ("step", "sine", "ramp"):
        t = np.linspace(0, 10, 101)
        a = build_reference(ReferenceConfig(kind=kind), _rng(1))(t)
        b = build_reference(ReferenceConfig(kind=kind), _rng(2))(t)
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("kind", "square"),
        ("kind", None),
        ("amplitude", math.nan),
        ("amplitude", "1"),
        ("amplitude_min", math.inf),
        ("amplitude_max", -math.inf),
        ("offset", math.nan),
        ("slope", math.inf),
        ("time_s", -1.0),
        ("hold_min_s", 0.0),
        ("hold_max_s", -1.0),
        ("duration_s", 0.0),
        ("frequency_hz", 0.0),
        ("frequency_hz", math.nan),
    ],
)
def test_invalid_field_raises_naming_it(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=rf"ReferenceConfig\.{field}\b"):
        ReferenceConfig(**{field: value})


@settings(max_examples=30, deadline=None)
@given(low=st.floats(-10, 10), gap=st.floats(1e-6, 10))
def test_amplitude_min_above_max_raises(low: float, gap: float) -> None:
    with pytest.raises(ConfigError, match=r"ReferenceConfig\.amplitude_min"):
        ReferenceConfig(amplitude_min=low + gap, amplitude_max=low)


@settings(max_examples=30, deadline=None)
@given(low=st.floats(0.01, 10), gap=st.floats(1e-6, 10))
def test_hold_min_above_max_raises(low: float, gap: float) -> None:
    with pytest.raises(ConfigError, match=r"ReferenceConfig\.hold_min_s"):
        ReferenceConfig(hold_min_s=low + gap, hold_max_s=low)
