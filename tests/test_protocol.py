"""The QUBE wire protocol: DBC, CRC, round trips, range errors, corruption detection, rolling counters."""

from __future__ import annotations

import math
from dataclasses import replace

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rl_hil.hal.errors import EncodeError, ProtocolError
from rl_hil.wire import protocol
from rl_hil.wire.protocol import (
    COMMAND_ID,
    DBC_PATH,
    HEARTBEAT_ID,
    STATE_ENCODERS_ID,
    STATE_STATUS_ID,
    Command,
    CounterCheck,
    EncoderState,
    Heartbeat,
    StatusState,
    Verdict,
    crc8_sae_j1850,
    decode,
    encode,
    quantize_voltage,
)

INT24 = (-(1 << 23), (1 << 23) - 1)
UINT8 = st.integers(0, 255)

# --- strategies ----------------------------------------------------------------------------------

voltages_on_grid = st.integers(-12_000, 12_000).map(lambda k: k * 0.001)
currents_on_grid = st.integers(-2_047, 2_047).map(lambda k: k * 0.001)

commands = st.builds(Command, voltage_v=voltages_on_grid, amplifier_enable=st.booleans(), counter=UINT8)
encoder_states = st.builds(
    EncoderState, arm_counts=st.integers(*INT24), pendulum_counts=st.integers(*INT24), sequence=UINT8
)
status_states = st.builds(
    StatusState,
    timestamp_us=st.integers(0, (1 << 24) - 1),
    current_a=currents_on_grid,
    amplifier_on=st.booleans(),
    amplifier_fault=st.booleans(),
    watchdog_tripped=st.booleans(),
    stall=st.booleans(),
    last_command_counter=UINT8,
    sequence=UINT8,
)
heartbeats = st.builds(
    Heartbeat, uptime_ms=st.integers(0, (1 << 32) - 1), overruns=UINT8, rx_rejected=UINT8, counter=UINT8
)
messages = st.one_of(commands, encoder_states, status_states, heartbeats)

# Extremes and ordinary values of every frame type; the corruption tests run over these.
SAMPLES = [
    Command(0.0, False, 0),
    Command(-12.0, True, 255),
    Command(11.999, True, 128),
    EncoderState(0, 0, 0),
    EncoderState(INT24[0], INT24[1], 255),
    EncoderState(1024, -5 * 2048 - 3, 17),
    StatusState(0, 0.0, False, False, False, False, 0, 0),
    StatusState((1 << 24) - 1, -2.047, True, True, True, True, 255, 255),
    StatusState(123_456, 0.5, True, False, False, False, 42, 17),
    Heartbeat(0, 0, 0, 0),
    Heartbeat((1 << 32) - 1, 255, 255, 255),
    Heartbeat(86_400_000, 3, 1, 9),
]
IDS = {Command: COMMAND_ID, EncoderState: STATE_ENCODERS_ID, StatusState: STATE_STATUS_ID, Heartbeat: HEARTBEAT_ID}
DLCS = {COMMAND_ID: 5, STATE_ENCODERS_ID: 8, STATE_STATUS_ID: 8, HEARTBEAT_ID: 8}


def sealed(arbitration_id: int, body: bytes) -> bytes:
    """A payload with a correct checksum: forges frames that only the value/reserved-bit checks catch."""
    return body + bytes((crc8_sae_j1850(arbitration_id.to_bytes(2, "big") + body),))


# --- checksum ------------------------------------------------------------------------------------


def crc8_bitwise(data: bytes) -> int:
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_crc8_sae_j1850_check_value():
    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert crc8_sae_j1850(b"") == 0x00  # init 0xFF, xorout 0xFF


@given(st.binary(max_size=16))
def test_crc8_table_matches_bitwise_definition(data):
    assert crc8_sae_j1850(data) == crc8_bitwise(data)


@pytest.mark.parametrize("message", SAMPLES, ids=repr)
def test_checksum_covers_id_and_payload(message):
    can_id, payload = encode(message)
    assert payload[-1] == crc8_bitwise(can_id.to_bytes(2, "big") + payload[:-1])


# --- the DBC -------------------------------------------------------------------------------------

EXPECTED_SIGNALS = {
    # frame id: (name, DLC, cycle time ms, {signal: (start bit, length, signed, scale, minimum, maximum, unit)})
    COMMAND_ID: (
        "COMMAND",
        5,
        10,
        {
            "voltage": (0, 16, True, 0.001, -12, 12, "V"),
            "amplifier_enable": (16, 1, False, 1, 0, 1, ""),
            "counter": (24, 8, False, 1, 0, 255, ""),
            "checksum": (32, 8, False, 1, 0, 255, ""),
        },
    ),
    STATE_ENCODERS_ID: (
        "STATE_ENCODERS",
        8,
        1,
        {
            "arm_counts": (0, 24, True, 1, *INT24, "counts"),
            "pendulum_counts": (24, 24, True, 1, *INT24, "counts"),
            "sequence": (48, 8, False, 1, 0, 255, ""),
            "checksum": (56, 8, False, 1, 0, 255, ""),
        },
    ),
    STATE_STATUS_ID: (
        "STATE_STATUS",
        8,
        1,
        {
            "timestamp_us": (0, 24, False, 1, 0, (1 << 24) - 1, "us"),
            "current": (24, 12, True, 0.001, -2.047, 2.047, "A"),
            "amplifier_on": (36, 1, False, 1, 0, 1, ""),
            "amplifier_fault": (37, 1, False, 1, 0, 1, ""),
            "watchdog_tripped": (38, 1, False, 1, 0, 1, ""),
            "stall": (39, 1, False, 1, 0, 1, ""),
            "last_command_counter": (40, 8, False, 1, 0, 255, ""),
            "sequence": (48, 8, False, 1, 0, 255, ""),
            "checksum": (56, 8, False, 1, 0, 255, ""),
        },
    ),
    HEARTBEAT_ID: (
        "HEARTBEAT",
        8,
        100,
        {
            "uptime_ms": (0, 32, False, 1, 0, (1 << 32) - 1, "ms"),
            "overruns": (32, 8, False, 1, 0, 255, ""),
            "rx_rejected": (40, 8, False, 1, 0, 255, ""),
            "heartbeat_counter": (48, 8, False, 1, 0, 255, ""),
            "checksum": (56, 8, False, 1, 0, 255, ""),
        },
    ),
}


def test_dbc_declares_exactly_the_four_frames_with_their_signals():
    db = cantools.database.load_file(DBC_PATH, strict=True)
    assert sorted(m.frame_id for m in db.messages) == sorted(EXPECTED_SIGNALS)
    for message in db.messages:
        name, dlc, cycle_ms, signals = EXPECTED_SIGNALS[message.frame_id]
        assert (message.name, message.length, message.cycle_time) == (name, dlc, cycle_ms)
        assert not message.is_extended_frame and not message.is_fd
        assert message.frame_id < 0x800  # 11-bit id
        actual = {
            s.name: (s.start, s.length, s.is_signed, s.scale, s.minimum, s.maximum, s.unit or "")
            for s in message.signals
        }
        assert actual == signals
        assert all(s.byte_order == "little_endian" for s in message.signals)
        assert message.comment  # timing and meaning are documented in the DBC


def test_dbc_comment_states_timing_and_checksum():
    db = cantools.database.load_file(DBC_PATH)
    text = DBC_PATH.read_text()
    for phrase in ("1 ms", "100 ms", "10 ms", "50 ms", "CRC-8/SAE-J1850", "0x1D"):
        assert phrase in text
    assert "watchdog" in db.get_message_by_frame_id(COMMAND_ID).comment


def test_module_ids_match_dbc():
    db = cantools.database.load_file(DBC_PATH)
    assert db.get_message_by_name("COMMAND").frame_id == COMMAND_ID
    assert db.get_message_by_name("STATE_ENCODERS").frame_id == STATE_ENCODERS_ID
    assert db.get_message_by_name("STATE_STATUS").frame_id == STATE_STATUS_ID
    assert db.get_message_by_name("HEARTBEAT").frame_id == HEARTBEAT_ID


# --- known wire bytes (hand-checked: a DBC edit that moves a bit shows up here) ------------------


@pytest.mark.parametrize(
    ("message", "can_id", "body_hex"),
    [
        (Command(-11.999, True, 255), COMMAND_ID, "21d101ff"),  # -11999 = 0xd121 LE, enable, counter
        (Command(1.5, False, 7), COMMAND_ID, "dc050007"),
        (EncoderState(INT24[0], INT24[1], 3), STATE_ENCODERS_ID, "000080ffff7f03"),
        # current -2047 = 0x801 (int12) → byte 3 = 0x01, byte 4 low nibble 0x8; flags on(36) and watchdog(38) → 0x5_
        (StatusState((1 << 24) - 1, -2.047, True, False, True, False, 9, 200), STATE_STATUS_ID, "ffffff015809c8"),
        (Heartbeat((1 << 32) - 1, 255, 0, 17), HEARTBEAT_ID, "ffffffffff0011"),
    ],
    ids=repr,
)
def test_known_wire_bytes(message, can_id, body_hex):
    assert encode(message) == (can_id, sealed(can_id, bytes.fromhex(body_hex)))


# --- round trips ---------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(messages)
def test_round_trip_every_frame_type(message):
    can_id, payload = encode(message)
    assert can_id == IDS[type(message)]
    assert isinstance(payload, bytes) and len(payload) == DLCS[can_id]
    assert decode(can_id, payload) == message


@given(
    st.floats(-12.0, 12.0),
    st.booleans(),
    UINT8,
)
def test_command_round_trip_quantizes_voltage_to_1_mV(voltage, enable, counter):
    decoded = decode(*encode(Command(voltage, enable, counter)))
    assert decoded == Command(quantize_voltage(voltage), enable, counter)
    assert abs(decoded.voltage_v - voltage) <= 0.0005 + 1e-12


@given(st.floats(-2.047, 2.047))
def test_status_round_trip_quantizes_current_to_1_mA(current):
    message = StatusState(0, current, False, False, False, False, 0, 0)
    decoded = decode(*encode(message))
    assert abs(decoded.current_a - current) <= 0.0005 + 1e-12
    assert round(decoded.current_a * 1000) == round(current * 1000)


def test_quantize_voltage():
    assert quantize_voltage(1.23456) == pytest.approx(1.235, abs=1e-12)
    assert quantize_voltage(-0.0004) == 0.0
    assert quantize_voltage(12.0) == 12.0
    assert quantize_voltage(-12.0) == -12.0
    with pytest.raises(EncodeError, match="voltage_v"):
        quantize_voltage(12.01)
    with pytest.raises(EncodeError, match="voltage_v"):
        quantize_voltage(math.nan)


def test_numpy_scalars_are_accepted():
    message = Command(np.float64(2.5), np.bool_(True), np.int64(3))
    assert decode(*encode(message)) == Command(2.5, True, 3)
    assert decode(*encode(EncoderState(np.int32(-7), np.int64(9), np.uint8(1)))) == EncoderState(-7, 9, 1)


def test_decode_accepts_bytearray_and_memoryview():
    can_id, payload = encode(SAMPLES[4])
    assert decode(can_id, bytearray(payload)) == SAMPLES[4]
    assert decode(can_id, memoryview(payload)) == SAMPLES[4]


# --- encode errors -------------------------------------------------------------------------------

OUT_OF_RANGE = [
    (Command(12.001, True, 0), "voltage_v"),
    (Command(-12.001, True, 0), "voltage_v"),
    (Command(100.0, True, 0), "voltage_v"),
    (Command(math.nan, True, 0), "voltage_v"),
    (Command(math.inf, True, 0), "voltage_v"),
    (Command(-math.inf, True, 0), "voltage_v"),
    (Command(0.0, True, 256), "counter"),
    (Command(0.0, True, -1), "counter"),
    (EncoderState(INT24[1] + 1, 0, 0), "arm_counts"),
    (EncoderState(0, INT24[0] - 1, 0), "pendulum_counts"),
    (EncoderState(0, 0, 256), "sequence"),
    (StatusState(1 << 24, 0.0, False, False, False, False, 0, 0), "timestamp_us"),
    (StatusState(-1, 0.0, False, False, False, False, 0, 0), "timestamp_us"),
    (StatusState(0, 2.048, False, False, False, False, 0, 0), "current_a"),
    (StatusState(0, -2.048, False, False, False, False, 0, 0), "current_a"),
    (StatusState(0, math.nan, False, False, False, False, 0, 0), "current_a"),
    (StatusState(0, 0.0, False, False, False, False, 256, 0), "last_command_counter"),
    (StatusState(0, 0.0, False, False, False, False, 0, -1), "sequence"),
    (Heartbeat(1 << 32, 0, 0, 0), "uptime_ms"),
    (Heartbeat(0, 256, 0, 0), "overruns"),
    (Heartbeat(0, 0, -1, 0), "rx_rejected"),
    (Heartbeat(0, 0, 0, 256), "counter"),
]


@pytest.mark.parametrize(("message", "field"), OUT_OF_RANGE, ids=repr)
def test_out_of_range_raises_encode_error_naming_field_and_range(message, field):
    with pytest.raises(EncodeError, match=rf"{type(message).__name__}\.{field} = .*expected \[") as info:
        encode(message)
    assert isinstance(info.value, ProtocolError) and isinstance(info.value, ValueError)


@given(st.one_of(st.floats(12.0011, 1e6), st.floats(-1e6, -12.0011)))
def test_any_voltage_beyond_limit_is_rejected(voltage):
    with pytest.raises(EncodeError, match="voltage_v"):
        encode(Command(voltage, True, 0))


@given(st.one_of(st.integers(max_value=INT24[0] - 1), st.integers(min_value=INT24[1] + 1)))
def test_any_count_beyond_int24_is_rejected(counts):
    with pytest.raises(EncodeError, match="pendulum_counts"):
        encode(EncoderState(0, counts, 0))


WRONG_TYPES = [
    (Command("1.0", True, 0), "voltage_v"),
    (Command(True, True, 0), "voltage_v"),
    (Command(1.0, 1, 0), "amplifier_enable"),
    (Command(1.0, None, 0), "amplifier_enable"),
    (Command(1.0, True, 1.0), "counter"),
    (Command(1.0, True, True), "counter"),
    (EncoderState(1.5, 0, 0), "arm_counts"),
    (StatusState(0, 0.0, 0, False, False, False, 0, 0), "amplifier_on"),
]


@pytest.mark.parametrize(("message", "field"), WRONG_TYPES, ids=repr)
def test_wrong_types_raise_encode_error(message, field):
    with pytest.raises(EncodeError, match=rf"\.{field} = "):
        encode(message)


def test_encoding_a_non_message_raises():
    with pytest.raises(EncodeError, match="dict"):
        encode({"voltage_v": 1.0})


# --- decode errors: corruption, wrong length, wrong id -------------------------------------------


@pytest.mark.parametrize("message", SAMPLES, ids=repr)
def test_every_single_bit_flip_is_detected(message):
    can_id, payload = encode(message)
    for bit in range(8 * len(payload)):
        corrupted = bytearray(payload)
        corrupted[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(ProtocolError):
            decode(can_id, bytes(corrupted))


@pytest.mark.parametrize("message", SAMPLES, ids=repr)
def test_every_id_bit_flip_is_detected(message):
    can_id, payload = encode(message)
    for bit in range(11):
        with pytest.raises(ProtocolError):
            decode(can_id ^ (1 << bit), payload)


@pytest.mark.parametrize("message", SAMPLES, ids=repr)
def test_wrong_dlc_is_detected(message):
    can_id, payload = encode(message)
    for length in range(9):
        if length != len(payload):
            frame = (payload + bytes(8))[:length]
            with pytest.raises(ProtocolError, match="data bytes"):
                decode(can_id, frame)


def test_unknown_id_is_detected():
    for can_id in (0x000, 0x101, 0x200, 0x203, 0x7FF):
        with pytest.raises(ProtocolError, match="unknown arbitration id"):
            decode(can_id, bytes(8))


@pytest.mark.parametrize("message", SAMPLES, ids=repr)
def test_payload_sent_under_another_id_is_detected(message):
    can_id, payload = encode(message)
    for other_id in DLCS:
        if other_id != can_id:
            with pytest.raises(ProtocolError):
                decode(other_id, payload)


def test_status_payload_sent_as_encoders_fails_checksum():
    _, payload = encode(SAMPLES[8])
    with pytest.raises(ProtocolError, match="checksum"):
        decode(STATE_ENCODERS_ID, payload)


def test_reserved_bits_set_are_rejected_even_with_a_valid_checksum():
    body = bytearray(encode(Command(1.0, True, 5))[1][:-1])
    for bit in range(1, 8):  # bits 17..23 are reserved
        forged = bytearray(body)
        forged[2] |= 1 << bit
        with pytest.raises(ProtocolError, match="reserved"):
            decode(COMMAND_ID, sealed(COMMAND_ID, bytes(forged)))


def test_values_outside_dbc_range_are_rejected_at_decode():
    # int16 holds ±32.767 V and int12 holds -2.048 A; the DBC allows ±12 V and ±2.047 A.
    for raw in (12_001, -12_001, 32_767, -32_768):
        body = raw.to_bytes(2, "little", signed=True) + bytes((1, 0))
        with pytest.raises(ProtocolError, match="voltage"):
            decode(COMMAND_ID, sealed(COMMAND_ID, body))
    status_body = bytearray(encode(SAMPLES[6])[1][:-1])
    status_body[3], status_body[4] = 0x00, 0x08  # current raw 0x800 = -2048 mA
    with pytest.raises(ProtocolError, match="current"):
        decode(STATE_STATUS_ID, sealed(STATE_STATUS_ID, bytes(status_body)))


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(sorted(DLCS)), st.binary(min_size=7, max_size=7))
def test_decode_of_any_sealed_payload_is_canonical_or_a_protocol_error(can_id, body):
    # With a valid checksum, a payload either decodes to a message that re-encodes to the same bytes,
    # or is rejected with ProtocolError (reserved bits, value outside the DBC range) — nothing else.
    payload = sealed(can_id, body[: DLCS[can_id] - 1])
    try:
        message = decode(can_id, payload)
    except ProtocolError:
        return
    assert encode(message) == (can_id, payload)


@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_decode_of_random_frames_raises_only_protocol_error(can_id, payload):
    try:
        message = decode(can_id, payload)
    except ProtocolError:
        return
    assert encode(message) == (can_id, payload)


# --- rolling counters ----------------------------------------------------------------------------


def run(check: CounterCheck, counters: list[int]) -> list[Verdict]:
    return [check.check(c) for c in counters]


def test_counter_check_next_through_wrap_around():
    check = CounterCheck()
    assert run(check, [253, 254, 255, 0, 1]) == [Verdict.FIRST] + [Verdict.NEXT] * 4
    assert check.last == 1 and check.missing == 0


def test_counter_check_repeats_reorders_and_gaps():
    check = CounterCheck()
    verdicts = run(check, [10, 10, 11, 13, 12, 14, 20, 20, 19])
    assert verdicts == [
        Verdict.FIRST,
        Verdict.REPEATED,
        Verdict.NEXT,
        Verdict.GAP,  # 12 missing
        Verdict.STALE,  # 12 arrives late: does not move `last` back
        Verdict.NEXT,  # 14 follows 13
        Verdict.GAP,  # 15..19 missing
        Verdict.REPEATED,
        Verdict.STALE,
    ]
    assert check.counts == {
        Verdict.FIRST: 1,
        Verdict.NEXT: 2,
        Verdict.GAP: 2,
        Verdict.REPEATED: 2,
        Verdict.STALE: 2,
    }
    assert check.missing == 1 + 5
    assert check.last == 20


def test_counter_check_gap_and_stale_across_wrap():
    check = CounterCheck()
    assert run(check, [250, 3]) == [Verdict.FIRST, Verdict.GAP]  # 251..255, 0..2 missing
    assert check.missing == 8
    assert run(check, [255, 4]) == [Verdict.STALE, Verdict.NEXT]  # 255 is older than 3


def test_counter_check_half_range_boundary():
    check = CounterCheck()
    assert run(check, [0, 127]) == [Verdict.FIRST, Verdict.GAP]  # +127: newest still newer
    assert check.missing == 126
    assert check.check(255) == Verdict.STALE  # +128 from 127: counted as older
    assert check.last == 127


def test_counter_check_reset_and_invalid_counters():
    check = CounterCheck()
    run(check, [1, 3, 3])
    check.reset()
    assert check.last is None and check.missing == 0 and set(check.counts.values()) == {0}
    assert check.check(200) == Verdict.FIRST
    for bad in (256, -1, True, 1.0):
        with pytest.raises((ValueError, TypeError)):
            check.check(bad)


@given(st.integers(0, 255), st.lists(st.integers(1, 127), max_size=50))
def test_counter_check_newer_counters_account_for_every_missing_frame(start, steps):
    check = CounterCheck()
    counters = [start]
    for step in steps:
        counters.append((counters[-1] + step) % 256)
    verdicts = run(check, counters)
    assert verdicts[0] == Verdict.FIRST
    assert verdicts[1:] == [Verdict.NEXT if step == 1 else Verdict.GAP for step in steps]
    assert check.missing == sum(step - 1 for step in steps)
    assert sum(check.counts.values()) == len(counters)
    assert check.last == counters[-1]


@given(st.integers(0, 255), st.integers(128, 255))
def test_counter_check_older_counters_are_stale_and_do_not_advance(start, back):
    check = CounterCheck()
    check.check(start)
    assert check.check((start + back) % 256) == Verdict.STALE
    assert check.last == start


def test_message_union_names_every_frame_type():
    assert set(protocol.Message.__args__) == {Command, EncoderState, StatusState, Heartbeat}


def test_messages_are_frozen():
    with pytest.raises(AttributeError):
        SAMPLES[0].counter = 1  # type: ignore[misc]
    assert replace(SAMPLES[0], counter=1).counter == 1


def test_counts_mean_one_thing_everywhere_arm_from_zero_pendulum_from_hanging():
    """encoder_counts / encoder_angles: the one convention the board, the HAL and the env's encoder
    observation share; scalars (the board's 1 kHz path) and arrays read alike."""
    q = 2 * math.pi / protocol.COUNTS_PER_REV
    assert protocol.encoder_counts(0.0, math.pi) == (0.0, 0.0)  # power-up: arm at zero, pendulum hanging
    assert protocol.encoder_counts(q * 1.5, math.pi - q * 0.5) == (1.0, -1.0)  # floor, not round
    assert protocol.encoder_counts(2 * math.pi, 3 * math.pi) == (2048.0, 2048.0)  # a turn counts on, no wrap
    rng = np.random.default_rng(1)
    theta, alpha = rng.uniform(-20, 20, 500), rng.uniform(-20, 20, 500)
    arm, pendulum = protocol.encoder_counts(theta, alpha)
    scalars = np.array([protocol.encoder_counts(float(t), float(a)) for t, a in zip(theta, alpha)])
    np.testing.assert_array_equal(scalars, np.stack([arm, pendulum], axis=1))
    back_theta, back_alpha = protocol.encoder_angles(arm, pendulum)
    assert np.all((theta - back_theta >= 0) & (theta - back_theta < q * (1 + 1e-9)))  # each count's interval start
    assert np.all((alpha - back_alpha >= 0) & (alpha - back_alpha < q * (1 + 1e-9)))
    assert protocol.encoder_angles(7, -3, 1024) == pytest.approx(
        (7 * 2 * math.pi / 1024, math.pi - 3 * 2 * math.pi / 1024)
    )
