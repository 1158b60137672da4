"""rl_hil.loop.command_intake: only an active plant's commands from the armed (signing) sender reach
the loop; everything else is counted where the plant's diagnostics show it."""

from __future__ import annotations

import math
import secrets

from rl_hil.loop.command_intake import CommandIntake
from rl_hil.safety.command_auth import FLAG_CUTOFF, KEY_BYTES, CommandSigner, unsigned_tag


class Sink:
    """Records what the intake hands the loop."""

    def __init__(self) -> None:
        self.commands: list[tuple[int, float, bool]] = []
        self.malformed = 0

    def command(self, stamp_ns: int, volts: float, sender_cutoff: bool = False) -> None:
        self.commands.append((stamp_ns, volts, sender_cutoff))

    def command_malformed(self) -> None:
        self.malformed += 1


def active_intake(key: bytes | None = None) -> CommandIntake:
    intake = CommandIntake()
    intake.configure(key)
    intake.active = True
    return intake


def test_an_inactive_plant_and_the_answer_to_the_pre_enable_sample_take_nothing():
    intake, sink = CommandIntake(), Sink()
    intake.configure(None)
    intake.take((1_000, 2.0, ""), sink)  # not active yet
    intake.active, intake.pre_enable_stamp_ns = True, 5_000
    intake.take((5_000, 2.0, ""), sink)  # answers the sample sent before enable
    intake.take(None, sink)  # a malformed one while active is the gate's to count
    intake.take((6_000, 1.5, ""), sink)
    assert (intake.received, intake.ignored_inactive) == (4, 2)
    assert sink.commands == [(6_000, 1.5, False)] and sink.malformed == 1


def test_with_a_key_only_signed_commands_pass_and_each_sequence_number_once():
    key = secrets.token_bytes(KEY_BYTES)
    intake, sink, signer = active_intake(key), Sink(), CommandSigner(key)
    tag = signer.sign(1_000, 3.0)
    intake.take((1_000, 3.0, tag), sink)
    intake.take((1_000, 3.0, tag), sink)  # replayed
    intake.take((2_000, 3.0, ""), sink)  # unsigned
    intake.take((3_000, 4.0, signer.sign(3_000, 3.0)), sink)  # volts changed after signing
    intake.take(None, sink)  # unreadable: cannot prove its sender either
    intake.take((4_000, 0.0, signer.sign(4_000, 0.0, FLAG_CUTOFF)), sink)
    assert sink.commands == [(1_000, 3.0, False), (4_000, 0.0, True)] and sink.malformed == 0
    assert intake.unauthenticated == 4


def test_without_a_key_the_cutoff_flag_is_still_read():
    intake, sink = active_intake(), Sink()
    intake.take((1_000, 0.0, unsigned_tag(FLAG_CUTOFF)), sink)
    intake.take((2_000, 1.0, "not a tag"), sink)
    assert sink.commands == [(1_000, 0.0, True), (2_000, 1.0, False)]


def test_a_reconfigure_with_the_same_key_keeps_refusing_what_was_taken_before():
    key = secrets.token_bytes(KEY_BYTES)
    intake, sink, signer = active_intake(key), Sink(), CommandSigner(key)
    captured = (1_000, 2.0, signer.sign(1_000, 2.0))
    intake.take(captured, sink)
    verifier = intake.verifier
    intake.configure(key)  # cleanup and configure within one run
    intake.active = True
    assert intake.verifier is verifier and intake.unauthenticated == 0 and intake.pre_enable_stamp_ns == -1
    intake.take(captured, sink)
    assert len(sink.commands) == 1 and intake.unauthenticated == 1
    intake.configure(secrets.token_bytes(KEY_BYTES))
    assert intake.verifier is not verifier
    intake.configure(None)
    assert intake.verifier is None


def test_no_loop_takes_nothing_but_counts_it_received():
    intake = active_intake()
    intake.take((1_000, math.nan, ""), None)
    assert intake.received == 1 and intake.ignored_inactive == 0
