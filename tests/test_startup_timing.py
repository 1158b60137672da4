"""rl_hil.loop.startup_timing: one line per activation, its steps timed from the start of enable."""

from __future__ import annotations

import threading

from rl_hil.loop.startup_timing import StartupTimeline, format_steps


def test_steps_are_shown_in_milliseconds_from_the_start_of_enable():
    line = format_steps({"enabled": 10.0, "catch-up began": 9.9975, "first write": 10.0012})
    assert line == "catch-up began -2.5 ms, first write +1.2 ms"


def test_the_first_write_logs_the_timeline_once_with_the_loops_steps():
    logged: list[str] = []
    timeline = StartupTimeline(logged.append)
    timeline.mark("first sample read")  # before begin: no timeline, nothing noted
    timeline.begin({"enabled": 1.0, "enable confirmed": 1.0004})
    timeline.mark("device thread running")
    timeline.mark("device thread running")  # only the first time counts
    timeline.mark("first write (a command)", last=True)
    timeline.mark("first write (the gate's 0 V)", last=True)  # logged already
    assert len(logged) == 1
    steps = [part.rsplit(" ", 2)[0] for part in logged[0].removeprefix("after the enable sequence began: ").split(", ")]
    assert steps == ["enable confirmed", "device thread running", "first write (a command)"]
    assert not timeline.report(" (no write before the fault)")


def test_a_fault_before_the_first_write_says_how_far_it_got():
    logged: list[str] = []
    timeline = StartupTimeline(logged.append)
    timeline.begin({"enabled": 5.0})
    assert timeline.report(" (no write before the fault)", fault=5.05)
    assert logged == ["after the enable sequence began: fault +50.0 ms (no write before the fault)"]


def test_two_threads_reporting_at_once_log_one_line():
    logged: list[str] = []
    timeline = StartupTimeline(logged.append)
    timeline.begin({"enabled": 0.0})
    barrier = threading.Barrier(2)
    results: list[bool] = []

    def report() -> None:
        barrier.wait()
        results.append(timeline.report())

    threads = [threading.Thread(target=report) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(results) == [False, True] and len(logged) == 1
