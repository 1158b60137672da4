"""rl_hil.board.watchdog: the board's watchdog counts host silence on the board's running time,
so its own stalls (a paused process) are not the host's, and a dead host is still cut off."""

from __future__ import annotations

import math

import pytest

from rl_hil.board.watchdog import BoardWatchdog, Verdict

TIMEOUT_S = 0.05


def verdicts(dog: BoardWatchdog, start_ms: int, end_ms: int) -> list[tuple[float, Verdict]]:
    """The verdict at every 1 ms tick (the board's physics ticks) from ``start_ms`` to ``end_ms``."""
    return [(k * 1e-3, dog.check(k * 1e-3)) for k in range(start_ms, end_ms + 1)]


def first(found: list[tuple[float, Verdict]], verdict: Verdict) -> float:
    return next(t for t, v in found if v is verdict)


def test_without_stalls_it_expires_just_after_the_timeout() -> None:
    dog = BoardWatchdog(TIMEOUT_S)
    dog.command(0.1005)  # between ticks, so no tick falls on the timeout itself
    found = verdicts(dog, 101, 200)
    assert first(found, Verdict.EXPIRED) == pytest.approx(0.151)
    assert all(v is Verdict.FED for t, v in found if t < 0.1505)
    assert not [t for t, v in found if v is Verdict.EXCUSED]


def test_an_own_stall_extends_the_deadline_by_exactly_its_length() -> None:
    dog = BoardWatchdog(TIMEOUT_S)
    dog.command(0.1005)
    dog.board_stalled(0.12, 0.186)  # 66 ms not running, 19.5 ms after the last command
    assert dog.silence_s(0.15) == pytest.approx(0.0195)  # frozen while the board was stopped
    found = verdicts(dog, 101, 300)
    assert first(found, Verdict.EXCUSED) == pytest.approx(0.151)
    assert first(found, Verdict.EXPIRED) == pytest.approx(0.151 + 0.066)
    assert dog.silence_s(0.3) == pytest.approx(0.1995 - 0.066)


def test_the_hosts_commands_read_after_the_stall_feed_it() -> None:
    # The host kept sending every 10 ms; the board read the waiting commands when it woke.
    dog = BoardWatchdog(TIMEOUT_S)
    dog.command(0.1)
    dog.board_stalled(0.105, 0.171)
    assert {dog.check(0.105 + k * 1e-3) for k in range(67)} <= {Verdict.FED, Verdict.EXCUSED}
    dog.command(0.171)
    assert dog.check(0.2) is Verdict.FED and dog.silence_s(0.2) == pytest.approx(0.029)


def test_stalls_before_the_last_command_do_not_count() -> None:
    dog = BoardWatchdog(TIMEOUT_S)
    dog.command(0.0)
    dog.board_stalled(0.01, 0.03)
    dog.command(0.04)
    assert dog.check(0.0901) is Verdict.EXPIRED


def test_a_stall_spanning_the_command_counts_only_after_it() -> None:
    # Only possible on a simulated clock (a stopped board reads nothing), but well defined.
    dog = BoardWatchdog(TIMEOUT_S)
    dog.board_stalled(0.0, 0.03)
    dog.command(0.01)
    assert dog.silence_s(0.05) == pytest.approx(0.02)


def test_several_stalls_add_up_and_an_overlap_counts_once() -> None:
    dog = BoardWatchdog(TIMEOUT_S)
    dog.command(0.0)
    dog.board_stalled(0.01, 0.02)
    dog.board_stalled(0.03, 0.05)
    dog.board_stalled(0.045, 0.06)  # reported overlapping the previous one: 10 ms more, not 15
    assert dog.silence_s(0.1) == pytest.approx(0.1 - 0.01 - 0.03)
    assert dog.check(0.0899) is Verdict.EXCUSED and dog.check(0.0901) is Verdict.EXPIRED


def test_never_commanded_is_expired() -> None:
    assert BoardWatchdog(TIMEOUT_S).check(0.0) is Verdict.EXPIRED


@pytest.mark.parametrize("timeout", [0.0, -1.0, math.inf, math.nan, "50 ms"])
def test_a_bad_timeout_is_refused(timeout) -> None:
    with pytest.raises(ValueError, match="timeout_s"):
        BoardWatchdog(timeout)
