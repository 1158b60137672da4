"""rl_hil.loop.command_log: the plant's record of every write, capped, written atomically, and only
written again when it holds something new."""

from __future__ import annotations

import json

from rl_hil.loop.command_log import CommandLog


def test_plant_command_log_is_capped_and_written_atomically(tmp_path):
    log = CommandLog(capacity=3)
    for k in range(5):
        log.append(CommandLog.ACCEPTED, 1000 + k, k + 1, (k + 1) & 0xFF, 7)
    assert len(log) == 3 and log.dropped == 2
    path = tmp_path / "sub/plant_commands.json"
    log.write(path, control_rate_hz=500.0)
    payload = json.loads(path.read_text())
    assert payload["columns"] == list(CommandLog.COLUMNS) and payload["kinds"] == list(CommandLog.KINDS)
    assert payload["rows"] == [[0, 1000, 1, 1, 7], [0, 1001, 2, 2, 7], [0, 1002, 3, 3, 7]]
    assert payload["dropped"] == 2 and payload["control_rate_hz"] == 500.0
    assert log.saved == (3, 2) and not list(path.parent.glob("*.tmp"))


def test_a_log_is_unsaved_until_written_and_again_after_a_new_row_or_drop(tmp_path):
    log = CommandLog(capacity=1)
    assert log.unsaved  # never written: an empty log is written once too
    log.write(tmp_path / "log.json")
    assert not log.unsaved
    log.append(CommandLog.ZERO, 5, 1, 1, 9)
    assert log.unsaved
    log.write(tmp_path / "log.json")
    log.append(CommandLog.ZERO, 6, 2, 2, 9)  # over capacity: dropped, still news
    assert log.unsaved and log.dropped == 1
