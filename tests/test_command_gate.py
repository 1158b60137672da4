"""The plant-side command gate: which commands reach the motor, and that nothing else does."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rl_hil.config.checks import ConfigError
from rl_hil.safety.command_gate import REJECT_REASONS, CommandGate, CommandGateConfig

MS = 1_000_000  # ns


def gate(**overrides) -> CommandGate:
    """A gate for the freshness rules: armed from the start (arming has tests of its own below)."""
    return CommandGate(
        CommandGateConfig(**{"voltage_limit_v": 6.0, "command_max_age_s": 0.02, "require_arm": False, **overrides})
    )


def published(g: CommandGate, *stamps_ms: int) -> None:
    for stamp in stamps_ms:
        assert g.on_sample(stamp * MS)


def test_command_answering_the_newest_sample_is_applied():
    g = gate()
    published(g, 10)
    assert g.on_command(10 * MS, 2.5) == (True, 2.5, "accepted")
    assert g.counters.accepted == 1 and g.counters.rejected_total == 0


def test_command_answering_a_recent_sample_within_the_age_is_applied():
    g = gate(command_max_age_s=0.02)
    published(g, 10, 20, 30)
    accepted, volts, _ = g.on_command(10 * MS, -1.0)  # 20 ms older than the newest: the limit
    assert accepted and volts == -1.0


@pytest.mark.parametrize(
    ("stamp_ms", "volts", "reason"),
    [
        (30, math.nan, "non_finite"),
        (30, math.inf, "non_finite"),
        (30, -math.inf, "non_finite"),
        (30, 6.0001, "over_limit"),
        (30, -1e300, "over_limit"),
        (9, 1.0, "late"),  # 21 ms before the newest (30 ms), limit 20 ms
        (0, 1.0, "late"),
        (31, 1.0, "unknown_stamp"),  # a sample that was never published (from the future)
        (25, 1.0, "unknown_stamp"),  # within the window, never published
        (-1, 1.0, "malformed"),
        (30.0, 1.0, "malformed"),  # stamps are integer nanoseconds
        (30, None, "malformed"),
        (30, "1.0", "malformed"),
        (30, True, "malformed"),
    ],
)
def test_invalid_commands_are_rejected_by_reason_and_apply_zero(stamp_ms, volts, reason):
    g = gate()
    published(g, 10, 20, 30)
    assert g.on_command(20 * MS, 3.0).accepted  # a good voltage is on the motor before
    stamp = stamp_ms * MS if isinstance(stamp_ms, int) and stamp_ms >= 0 else stamp_ms
    decision = g.on_command(stamp, volts)
    assert decision == (False, 0.0, reason)
    assert g.counters.rejected[reason] == 1 and g.counters.rejected_total == 1


def test_a_second_command_for_the_same_sample_is_a_duplicate_even_after_a_rejection():
    g = gate()
    published(g, 10, 20)
    assert g.on_command(20 * MS, 1.0).accepted
    assert g.on_command(20 * MS, 1.0) == (False, 0.0, "duplicate")
    assert g.on_command(10 * MS, math.nan).reason == "non_finite"
    assert g.on_command(10 * MS, 1.0).reason == "duplicate"


def test_command_older_than_the_last_accepted_one_is_out_of_order():
    g = gate()
    published(g, 10, 20)
    assert g.on_command(20 * MS, 1.0).accepted
    assert g.on_command(10 * MS, 2.0) == (False, 0.0, "out_of_order")


def test_command_before_any_sample_is_unknown():
    assert gate().on_command(0, 0.0).reason == "unknown_stamp"


def test_late_counts_commands_past_the_age_limit():
    g = gate(command_max_age_s=0.0)
    published(g, 10, 11)
    assert g.on_command(10 * MS, 1.0).reason == "late"
    assert g.counters.late == 1
    assert g.on_command(11 * MS, 1.0).accepted


def test_missing_commands_are_counted_and_zeroing_starts_after_the_limit_and_ends_with_a_command():
    g = gate(missing_commands_to_zero=3)
    published(g, 1)
    assert g.counters.missing == 0  # the first sample's command may still come
    published(g, 2, 3)
    assert (g.counters.missing, g.should_zero()) == (2, False)
    published(g, 4)
    assert (g.counters.missing, g.counters.consecutive_missing, g.should_zero()) == (3, 3, True)
    assert g.on_command(4 * MS, 1.0).accepted
    assert not g.should_zero() and g.counters.consecutive_missing == 0
    published(g, 5)  # sample 4 was answered: nothing missing
    assert g.counters.missing == 3


def test_a_late_but_accepted_command_still_counts_its_sample_as_missing():
    g = gate(missing_commands_to_zero=1)
    published(g, 10, 20)  # sample 10 had no command when 20 came
    assert g.counters.missing == 1 and g.should_zero()
    assert g.on_command(10 * MS, 1.0).accepted  # 10 ms old, within 20 ms
    assert not g.should_zero()


def test_rejected_commands_do_not_reset_the_missing_count():
    g = gate(missing_commands_to_zero=2)
    published(g, 1, 2, 3)
    assert g.should_zero()
    g.on_command(3 * MS, math.nan)
    assert g.should_zero()


def test_samples_that_do_not_advance_are_ignored_and_counted():
    g = gate()
    published(g, 10)
    assert not g.on_sample(10 * MS) and not g.on_sample(5 * MS)
    assert g.counters.samples == 1 and g.counters.samples_out_of_order == 2
    assert g.newest_stamp_ns == 10 * MS
    with pytest.raises(ValueError, match="sample stamp"):
        g.on_sample(-1)


def test_reset_forgets_samples_and_counters():
    g = gate()
    published(g, 10)
    g.on_command(10 * MS, 1.0)
    g.reset()
    assert g.counters.accepted == 0 and g.newest_stamp_ns is None
    assert g.on_command(10 * MS, 1.0).reason == "unknown_stamp"
    published(g, 5)  # a new session may start its clock over
    assert g.on_command(5 * MS, 1.0).accepted


def test_counters_flatten_for_diagnostics():
    g = gate()
    published(g, 1, 2)
    g.on_command(2 * MS, math.nan)
    flat = g.counters.as_dict()
    assert flat["missing"] == 1 and flat["rejected"] == 1 and flat["rejected_non_finite"] == 1
    assert {f"rejected_{r}" for r in REJECT_REASONS} <= flat.keys()


def test_tracked_samples_stay_within_the_age_window():
    g = gate(command_max_age_s=0.005)
    published(g, *range(1, 10_001))
    assert len(g._answered) == 6  # 9995..10000 ms


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"voltage_limit_v": 0.0}, "voltage_limit_v"),
        ({"voltage_limit_v": 12.5}, "voltage_limit_v"),
        ({"voltage_limit_v": math.nan}, "voltage_limit_v"),
        ({"command_max_age_s": -0.1}, "command_max_age_s"),
        ({"command_max_age_s": 2.0}, "command_max_age_s"),
        ({"missing_commands_to_zero": 0}, "missing_commands_to_zero"),
        ({"missing_commands_to_zero": 2.0}, "missing_commands_to_zero"),
    ],
)
def test_bad_configuration_names_the_field(overrides, field):
    with pytest.raises(ConfigError, match=f"CommandGateConfig.{field}"):
        CommandGateConfig(**overrides)


# -- properties: whatever arrives, only a bounded, finite voltage answering a fresh sample moves the motor

volts_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 6.0, -6.0, 6.000001, 1e308, -1e308, math.nan, math.inf]),
    st.integers(min_value=-(10**20), max_value=10**20),
    st.none(),
    st.booleans(),
    st.text(max_size=3),
)
stamps = st.one_of(st.integers(min_value=-5, max_value=200), st.floats(allow_nan=True), st.none())
events = st.lists(
    st.one_of(
        st.tuples(st.just("sample"), st.integers(min_value=0, max_value=200)),
        st.tuples(st.just("command"), stamps, volts_values),
        st.tuples(st.just("malformed")),
    ),
    max_size=60,
)


@settings(max_examples=400, deadline=None)
@given(events=events, limit=st.floats(min_value=0.1, max_value=12.0), age_ms=st.integers(min_value=0, max_value=50))
def test_property_applied_voltage_is_bounded_finite_and_zero_unless_fresh(events, limit, age_ms):
    g = CommandGate(CommandGateConfig(voltage_limit_v=limit, command_max_age_s=age_ms / 1000.0, require_arm=False))
    published_stamps: list[int] = []
    answered: set[int] = set()
    last_accepted = -1
    for event in events:
        if event[0] == "sample":
            stamp = event[1] * MS
            if g.on_sample(stamp):
                published_stamps.append(stamp)
            else:
                assert published_stamps and stamp <= published_stamps[-1]
            continue
        if event[0] == "malformed":
            decision = g.on_malformed()
        else:
            _, raw_stamp, volts = event
            stamp = raw_stamp * MS if isinstance(raw_stamp, int) and raw_stamp >= 0 else raw_stamp
            decision = g.on_command(stamp, volts)
        accepted, applied, reason = decision
        assert isinstance(applied, float) and math.isfinite(applied) and abs(applied) <= limit
        if not accepted:
            assert applied == 0.0 and reason in REJECT_REASONS
            if event[0] == "command" and isinstance(stamp, int) and stamp in published_stamps:
                answered.add(stamp)
            continue
        # Accepted: it answers a published sample, fresh by stamps, for the first time, in order.
        assert reason == "accepted" and applied == float(volts)
        assert stamp in published_stamps and published_stamps[-1] - stamp <= age_ms * MS
        assert stamp not in answered and stamp >= last_accepted
        answered.add(stamp)
        last_accepted = stamp
    counted = g.counters
    assert counted.samples == len(published_stamps)
    assert counted.missing <= max(0, len(published_stamps) - 1)


@settings(max_examples=200, deadline=None)
@given(answers=st.lists(st.booleans(), min_size=1, max_size=80), to_zero=st.integers(min_value=1, max_value=5))
def test_property_should_zero_follows_consecutive_missing_samples(answers, to_zero):
    """One sample per step, answered or not; should_zero after ``to_zero`` unanswered in a row."""
    g = CommandGate(CommandGateConfig(missing_commands_to_zero=to_zero, require_arm=False))
    run = 0
    for step, answer in enumerate(answers):
        g.on_sample(step * MS)
        assert g.should_zero() == (run >= to_zero)
        if answer:
            assert g.on_command(step * MS, 1.0).accepted
            run = 0
        else:
            run += 1
    assert g.counters.missing == sum(1 for a in answers[:-1] if not a)


# -- arming: only after the supervisor's arm, and never again after a stream gap or a cutoff --------

PERIOD = 10 * MS


def armed_gate(**overrides) -> CommandGate:
    g = CommandGate(CommandGateConfig(**{"voltage_limit_v": 6.0, **overrides}))
    g.on_sample(0)
    assert g.arm()[0]
    return g


def test_nothing_passes_before_the_supervisor_arms():
    g = CommandGate(CommandGateConfig())
    assert g.disarmed == "not_armed" and g.should_zero()
    for k in range(5):
        g.on_sample(k * PERIOD)
        d = g.on_command(k * PERIOD, 3.0)
        assert (d.accepted, d.volts, d.reason) == (False, 0.0, "disarmed")
    ok, message = g.arm()
    assert ok and "not_armed" in message and g.disarmed is None
    g.on_sample(5 * PERIOD)
    assert g.on_command(5 * PERIOD, 3.0) == (True, 3.0, "accepted")
    assert not g.should_zero()
    assert g.counters.rejected["disarmed"] == 5 and g.counters.arms == 1


@pytest.mark.parametrize("missing", [1, 2, 4])
def test_a_few_missing_commands_do_not_disarm(missing):
    g = armed_gate(max_command_gap_s=0.05)
    k = 0
    for _ in range(20):
        k += 1
        g.on_sample(k * PERIOD)
        assert g.on_command(k * PERIOD, 1.0).accepted
        for _ in range(missing):  # the policy skipped these samples
            k += 1
            g.on_sample(k * PERIOD)
    assert g.disarmed is None and g.counters.missing == 20 * missing


def test_a_stream_that_stopped_and_resumes_needs_the_supervisor():
    """SIGSTOP of the policy for 1 s: 0 V on every sample, and its commands after SIGCONT do not
    move the motor until the supervisor arms again."""
    g = armed_gate(max_command_gap_s=0.05)
    for k in range(1, 11):
        g.on_sample(k * PERIOD)
        assert g.on_command(k * PERIOD, 2.0).accepted
    for k in range(11, 111):  # stopped for 1 s
        g.on_sample(k * PERIOD)
        assert g.should_zero() == (k > 11)  # sample 11 may still get its command
    assert g.disarmed == "command_stream_gap" and g.counters.disarms["command_stream_gap"] == 1
    for k in range(111, 131):  # resumed
        g.on_sample(k * PERIOD)
        d = g.on_command(k * PERIOD, 2.0)
        assert (d.volts, d.reason) == (0.0, "disarmed")
        assert g.should_zero()
    assert g.arm()[0]
    g.on_sample(131 * PERIOD)
    assert g.on_command(131 * PERIOD, 2.0).accepted


def test_the_gap_clock_starts_at_the_first_command_after_arming():
    g = CommandGate(CommandGateConfig(max_command_gap_s=0.05))
    for k in range(100):  # a second before the policy was activated and the plant armed
        g.on_sample(k * PERIOD)
    assert g.arm()[0]
    for k in range(100, 300):  # the policy's first command may take seconds of discovery
        g.on_sample(k * PERIOD)
    assert g.on_command(299 * PERIOD, 1.0).accepted and g.disarmed is None
    for k in range(300, 305):
        g.on_sample(k * PERIOD)
    assert g.disarmed is None  # 50 ms after the last command: not yet
    g.on_sample(305 * PERIOD)  # 60 ms: the stream stopped
    assert g.disarmed == "command_stream_gap"


def test_a_policy_cutoff_disarms_the_plant_until_the_policy_and_the_plant_are_re_armed():
    g = armed_gate()
    g.on_sample(PERIOD)
    assert g.on_command(PERIOD, 2.0).accepted
    g.on_sample(2 * PERIOD)
    d = g.on_command(2 * PERIOD, 0.0, sender_cutoff=True)
    assert (d.accepted, d.volts, d.reason) == (False, 0.0, "disarmed") and g.disarmed == "policy_cutoff"
    ok, message = g.arm()
    assert not ok and "re-arm the policy first" in message
    # The policy is re-armed (its commands carry no cutoff flag any more) but the plant is not yet.
    g.on_sample(3 * PERIOD)
    assert g.on_command(3 * PERIOD, 2.0).reason == "disarmed"
    assert g.arm()[0]
    g.on_sample(4 * PERIOD)
    assert g.on_command(4 * PERIOD, 2.0).accepted
    assert g.counters.disarms["policy_cutoff"] == 1


def test_arming_options_are_checked():
    with pytest.raises(ConfigError, match="max_command_gap_s"):
        CommandGateConfig(max_command_gap_s=0.0)
    with pytest.raises(ConfigError, match="require_arm"):
        CommandGateConfig(require_arm="yes")


@pytest.mark.parametrize("volts", [math.nan, math.inf, -math.inf, 1e9, 6.5])
def test_an_invalid_command_from_the_armed_sender_disarms_until_the_next_arm(volts):
    """A broken policy (it signed NaN or too many volts): not 0 V for one sample, 0 V until the arm."""
    g = armed_gate()
    g.on_sample(PERIOD)
    d = g.on_command(PERIOD, volts)
    assert d.volts == 0.0 and not d.accepted and g.disarmed == "invalid_command"
    for k in range(2, 6):
        g.on_sample(k * PERIOD)
        assert g.on_command(k * PERIOD, 1.0).reason == "disarmed"
    assert g.arm()[0]
    g.on_sample(6 * PERIOD)
    assert g.on_command(6 * PERIOD, 1.0).accepted


def test_without_require_arm_the_gate_never_disarms():
    g = gate()  # require_arm=False
    g.on_sample(PERIOD)
    assert g.on_command(PERIOD, math.nan).reason == "non_finite"
    for k in range(2, 20):  # a gap too
        g.on_sample(k * PERIOD)
    g.on_sample(20 * PERIOD)
    assert g.on_command(20 * PERIOD, 0.0, sender_cutoff=True).accepted  # its 0 V is applied as any command
    g.on_sample(21 * PERIOD)
    assert g.disarmed is None and g.on_command(21 * PERIOD, 1.0).accepted


def test_an_arm_nobody_takes_up_expires():
    """The policy died right after the arm: a sender that starts streaming later is not trusted."""
    g = CommandGate(CommandGateConfig())
    g.on_sample(0)
    assert g.arm()[0]
    for k in range(1, 502):  # 5.01 s of samples, no command
        g.on_sample(k * PERIOD)
    assert g.disarmed == "command_stream_gap"
    assert g.on_command(501 * PERIOD, 1.0).reason == "disarmed"
