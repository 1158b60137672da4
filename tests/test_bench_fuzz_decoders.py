"""bench/fuzz_decoders.py at a small size: no crash, every slcan line and every message accounted
for, the invariants hold, and the message parts are reproducible from the seed."""

from __future__ import annotations

import json

import pytest
from conftest import load_bench


@pytest.fixture(scope="module")
def bench():
    yield from load_bench("fuzz_decoders.py")


def test_a_small_run_has_no_crash_and_every_count_adds_up(bench, tmp_path):
    out = tmp_path / "fuzz.json"
    assert bench.main(["--lines", "2000", "--messages", "2000", "--seed", "3", "--json", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["passed"]
    parts = payload["parts"]
    assert set(parts) == {"slcan", "joint_states", "commands"}
    for report in parts.values():
        assert report["crashes"] == 0 and all(report["checks"].values())
    slcan = parts["slcan"]
    assert slcan["cases"] == 2000 and "uncounted" not in slcan["line_outcomes"]
    assert sum(slcan["line_outcomes"].values()) == slcan["host_lines"]
    rejected = sum(v for k, v in slcan["line_outcomes"].items() if k.startswith("rejected"))
    assert rejected == slcan["counters"]["rejected"]
    assert slcan["line_outcomes"]["frame decoded"] > 0 and slcan["poll_outcomes"]["sample returned"] > 0
    joint_states, commands = parts["joint_states"], parts["commands"]
    assert sum(joint_states["decode"].values()) == 2000
    assert joint_states["decisions"]["commanded"] > 0
    assert sum(commands["keyed_plant"].values()) == 2000
    assert commands["keyed_plant"]["gate: accepted"] > 0 and commands["verifier_counts"]["bad_tag"] > 0


def test_an_uncounted_line_fails_the_check(bench, monkeypatch):
    # The check is only worth something if it can fail: a HAL that silently ignored unknown lines
    # (as python-can's parser did) would show them as "uncounted".
    monkeypatch.setattr("rl_hil.hal.slcan_host.is_frame_or_reply", lambda line: True)
    report = bench.fuzz_slcan(300, seed=1)
    assert report["line_outcomes"]["uncounted"] > 0
    assert not report["checks"]["every line counted (no 'uncounted', no attribution error)"]


def test_the_message_parts_are_reproducible_from_the_seed(bench):
    first, second = bench.fuzz_commands(500, seed=7), bench.fuzz_commands(500, seed=7)
    assert first["keyed_plant"] == second["keyed_plant"] and first["unsigned_plant"] == second["unsigned_plant"]
    first, second = bench.fuzz_joint_states(300, seed=7), bench.fuzz_joint_states(300, seed=7)
    assert first["decisions"] == second["decisions"]
