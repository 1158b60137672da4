"""rl_hil.safety.command_auth: only the holder of the run's key makes commands the plant takes; a
reader of the topic can neither forge, alter nor replay one; the key file is private."""

from __future__ import annotations

import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rl_hil.config.checks import ConfigError
from rl_hil.safety.command_auth import (
    FLAG_CUTOFF,
    CommandSigner,
    CommandTag,
    CommandVerifier,
    encode_tag,
    parse_tag,
    read_key_file,
    write_key_file,
)

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def test_a_signed_command_verifies_once():
    signer, verifier = CommandSigner(KEY), CommandVerifier(KEY)
    tag = signer.sign(10_000_000, 3.5)
    assert verifier.verify(10_000_000, 3.5, tag) == ("authentic", 0)
    assert verifier.verify(10_000_000, 3.5, tag) == ("replayed", 0)  # the same message again
    assert verifier.counts == {"authentic": 1, "no_tag": 0, "bad_tag": 0, "replayed": 1}


@pytest.mark.parametrize(
    ("what", "stamp_ns", "volts"),
    [("another voltage", 10_000_000, 12.0), ("another stamp", 20_000_000, 3.5), ("-0.0 for 0.0", 10_000_000, 3.5000001)],
)
def test_an_altered_command_is_refused(what, stamp_ns, volts):
    tag = CommandSigner(KEY).sign(10_000_000, 3.5)
    assert CommandVerifier(KEY).verify(stamp_ns, volts, tag)[0] == "bad_tag", what


def test_a_forger_without_the_key_and_a_flag_flip_are_refused():
    verifier = CommandVerifier(KEY)
    forged = CommandSigner(OTHER_KEY).sign(10_000_000, 12.0)
    assert verifier.verify(10_000_000, 12.0, forged)[0] == "bad_tag"
    tag = parse_tag(CommandSigner(KEY).sign(10_000_000, 0.0, flags=FLAG_CUTOFF))
    flipped = encode_tag(CommandTag(tag.sequence, 0, tag.mac))  # strip the cutoff flag
    assert verifier.verify(10_000_000, 0.0, flipped)[0] == "bad_tag"
    # A forged tag does not take the sequence number: the real command with it still verifies.
    real = CommandSigner(KEY, clock_ns=lambda: 5).sign(10_000_000, 1.0)
    fake = encode_tag(CommandTag(5, 0, b"\0" * 16))
    assert verifier.verify(10_000_000, 1.0, fake)[0] == "bad_tag"
    assert verifier.verify(10_000_000, 1.0, real)[0] == "authentic"


def test_flags_are_signed_and_returned():
    tag = CommandSigner(KEY).sign(1, 0.0, flags=FLAG_CUTOFF)
    assert CommandVerifier(KEY).verify(1, 0.0, tag) == ("authentic", FLAG_CUTOFF)


def test_sequence_numbers_increase_across_signers_on_one_clock():
    """A policy node restarted in the run signs with a new signer: its commands still verify."""
    clock = iter(range(100, 10_000, 7))
    verifier = CommandVerifier(KEY)
    for _ in range(3):
        signer = CommandSigner(KEY, clock_ns=lambda: next(clock))
        for k in range(5):
            assert verifier.verify(k, 1.0, signer.sign(k, 1.0))[0] == "authentic"


def test_a_clock_that_stands_still_still_gives_new_numbers():
    signer = CommandSigner(KEY, clock_ns=lambda: 42)
    assert [parse_tag(signer.sign(0, 0.0)).sequence for _ in range(3)] == [42, 43, 44]


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(max_size=200), st.binary(max_size=64), st.integers(), st.none()))
def test_any_frame_id_is_parsed_without_raising(text):
    tag = parse_tag(text)
    assert tag is None or isinstance(tag, CommandTag)
    outcome, flags = CommandVerifier(KEY).verify(0, 0.0, text)
    assert outcome in ("no_tag", "bad_tag") and flags == 0


@pytest.mark.parametrize(
    "text",
    ["", "rlhil1", "rlhil2:1:0:" + "00" * 16, "rlhil1:-1:0:" + "00" * 16, "rlhil1:1:2:" + "00" * 16,
     "rlhil1:1:0:" + "00" * 15, "rlhil1:1:0:" + "zz" * 16, "rlhil1:" + "9" * 21 + ":0:" + "00" * 16, "x" * 10_000],
)  # fmt: skip
def test_malformed_tags_are_not_tags(text):
    assert parse_tag(text) is None


def test_the_key_file_is_private_and_checked(tmp_path):
    path = tmp_path / "command.key"
    key = write_key_file(path)
    assert os.stat(path).st_mode & 0o777 == 0o600
    assert read_key_file(path) == key
    with pytest.raises(FileExistsError):
        write_key_file(path)  # never overwritten
    os.chmod(path, 0o644)
    with pytest.raises(ConfigError, match="accessible by others"):
        read_key_file(path)
    bad = tmp_path / "bad.key"
    bad.write_text("not hex")
    os.chmod(bad, 0o600)
    with pytest.raises(ConfigError, match="32-byte key"):
        read_key_file(bad)
    with pytest.raises(ConfigError, match="missing.key"):
        read_key_file(tmp_path / "missing.key")


@pytest.mark.parametrize("digits", ["²", "١٢", "１２"])  # superscript, Arabic-Indic, full-width
def test_non_ascii_digits_are_not_tags(digits):
    # str.isdigit() holds for all three and int("²") raises: found by bench/fuzz_decoders.py.
    mac = "00" * 16
    for text in (f"rlhil1:{digits}:0:{mac}", f"rlhil1:1:{digits}:{mac}"):
        assert parse_tag(text) is None
        assert CommandVerifier(KEY).verify(0, 0.0, text) == ("no_tag", 0)
