"""The plant's command log: every voltage the device loop wrote, in columns, for measuring the loop.

Kept by :class:`rl_hil.loop.plant_loop.PlantLoop` when the plant node's ``command_log_file`` is set;
read by ``bench/loop_latency.py``, which joins its rows with the board's record of what arrived.
"""

from __future__ import annotations

import json
import os
from array import array
from pathlib import Path
from typing import Any

COMMAND_LOG_CAPACITY = 1_000_000
"""Most rows a :class:`CommandLog` keeps (about 17 min at 1 kHz, 40 MB); later writes are counted
as dropped, so a forgotten log never grows without bound."""


class CommandLog:
    """Every voltage the device thread wrote, for measuring the loop (``bench/loop_latency.py``).

    One row per write: ``kind`` (:data:`KINDS` index), ``stamp_ns`` (device time of the sample
    the write answers, the ``voltage_command`` stamp; for the node's own 0 V, the newest sample's;
    -1 for a malformed command), ``number`` (the HAL's ``commands_sent`` after the write: the
    board's 8-bit command counter unwrapped from the device's first command, number 1),
    ``counter`` (that 8-bit counter), ``host_ns`` (``time.monotonic_ns()`` after the write).
    Appends cost a few array stores (no allocation but the arrays' occasional growth); the file
    is written by the executor thread while the device thread is stopped.
    """

    COLUMNS = ("kind", "stamp_ns", "number", "counter", "host_ns")
    KINDS = ("accepted", "rejected", "zero")
    """accepted: a policy command the gate accepted; rejected: a command the gate refused (0 V
    written); zero: the node's own 0 V (no fresh command, ``missing_commands_to_zero``)."""
    ACCEPTED, REJECTED, ZERO = 0, 1, 2

    def __init__(self, capacity: int = COMMAND_LOG_CAPACITY) -> None:
        self.capacity = capacity
        self._columns = tuple(array("q") for _ in self.COLUMNS)
        self.dropped = 0
        self.saved: tuple[int, int] | None = None
        """(rows, dropped) at the last :meth:`write`."""

    def __len__(self) -> int:
        return len(self._columns[0])

    def append(self, kind: int, stamp_ns: int, number: int, counter: int, host_ns: int) -> None:
        columns = self._columns
        if len(columns[0]) >= self.capacity:
            self.dropped += 1
            return
        columns[0].append(kind)
        columns[1].append(stamp_ns)
        columns[2].append(number)
        columns[3].append(counter)
        columns[4].append(host_ns)

    def rows(self) -> list[tuple[int, ...]]:
        return list(zip(*self._columns, strict=True))

    def write(self, path: Path, **extra: Any) -> None:
        """Replace ``path`` atomically with ``{"columns", "kinds", "rows", "dropped", **extra}``."""
        payload = {"columns": list(self.COLUMNS), "kinds": list(self.KINDS), "dropped": self.dropped, **extra}
        payload["rows"] = [list(row) for row in self.rows()]
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(payload, separators=(",", ":")))
        os.replace(tmp, path)
        self.saved = (len(self), self.dropped)

    @property
    def unsaved(self) -> bool:
        """Rows or drops since the last :meth:`write` (or never written)."""
        return self.saved != (len(self), self.dropped)
