"""Process settings a 1 kHz loop in CPython needs (the virtual board, the plant and policy nodes).

No ROS and no transport here: only the interpreter (switch interval, garbage collector) and the
OS scheduler (SCHED_FIFO where permitted).
"""

from __future__ import annotations

import gc
import os
import sys


def prepare_process() -> None:
    """Process-wide settings a 1 kHz loop in CPython needs; call once, from ``main`` or a bench.

    - ``sys.setswitchinterval(0.5 ms)``: one busy Python thread otherwise holds the GIL for 5 ms
      and drops a 1 kHz timer to a few hundred Hz (measured on this machine).
    - :func:`freeze_heap`: no 23 ms full garbage collection in the middle of the run.
    """
    sys.setswitchinterval(min(sys.getswitchinterval(), 0.0005))
    freeze_heap()


def request_realtime(priority: int) -> bool:
    """Ask for SCHED_FIFO at ``priority`` for the calling thread; False where not permitted.

    Measured here with the host in another process: default scheduling gave 15–490 overruns per
    30 s at 1 kHz (the host's slcan reader takes the core at the wrong moment), SCHED_FIFO none.
    Between ticks the loop blocks on the transport, so it leaves the core to others; only while it
    is catching up after an overrun does it run without blocking.
    """
    if priority <= 0 or not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (PermissionError, OSError):
        return False


def freeze_heap() -> None:
    """Collect once, then move every object alive now out of the collector's reach (gc.freeze).

    A full collection walks all tracked objects: with numpy, cantools and python-can imported that
    is ~80,000 objects and took 23 ms here — 23 missed 1 kHz ticks whenever it ran. Objects made by
    the loop itself are few and still collected by the young generations.
    """
    gc.collect()
    gc.freeze()
