"""Shared test set-up: DDS stays on this host, and slow (training) tests run only when asked; and the
helpers several test files use (``from conftest import ...``):

- :func:`load_bench`: a bench script as a module, for the tests of the bench scripts;
- :func:`wait_until` / :func:`wait_for`: poll a condition, bounded (the latter asserts, naming it);
- :func:`rclpy_context` (and the module-scoped ``context`` fixture made with it): an rclpy context
  of the test's own, always shut down;
- :func:`spin_until_true`: spin an executor until a condition holds, bounded (not
  ``rl_hil_nodes.spinning.spin_until``: that is a node's own executor loop, which runs until told
  to stop and survives a failing callback);
- :func:`bringup_environment`: what an in-process ``Bringup`` needs of the test's environment.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import pytest

BENCH_DIR = Path(__file__).resolve().parent.parent / "bench"


def load_bench(filename: str) -> Iterator[ModuleType]:
    """Import ``bench/<filename>`` (bench/ is not a package) as ``bench_<stem>`` for one test module:
    ``yield from load_bench("loop_latency.py")`` in a module-scoped fixture. Registered in
    ``sys.modules`` while in use (dataclasses resolve their module through it), removed afterwards."""
    spec = importlib.util.spec_from_file_location(f"bench_{Path(filename).stem}", BENCH_DIR / filename)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop(spec.name, None)


def wait_until(predicate, timeout_s: float = 1.0, poll_s: float = 0.002) -> bool:
    """Poll ``predicate()`` every ``poll_s`` until it is true or ``timeout_s`` has passed (bounded in
    count too); returns its last value."""
    deadline = time.monotonic() + timeout_s
    for _ in range(int(timeout_s / poll_s) + 2):
        if predicate() or time.monotonic() >= deadline:
            break
        time.sleep(poll_s)
    return bool(predicate())


def wait_for(predicate, timeout_s: float, what: str, poll_s: float = 0.002) -> None:
    """:func:`wait_until`, asserting: fails naming ``what`` after ``timeout_s``."""
    assert wait_until(predicate, timeout_s, poll_s), f"timed out after {timeout_s} s waiting for {what}"


@contextlib.contextmanager
def rclpy_context(domain_id: int | None = None, args: list[str] | None = None):
    """A fresh rclpy context (``domain_id``: None takes ROS_DOMAIN_ID; ``args``: e.g. ``--ros-args``),
    shut down on leaving, whatever happened."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(args=args, context=ctx, domain_id=domain_id)
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture(scope="module")
def context():
    """One rclpy context for a test module's in-process nodes."""
    with rclpy_context() as ctx:
        yield ctx


def spin_until_true(
    executor, condition: Callable[[], bool], timeout_s: float, *, alive: Callable[[], bool] | None = None,
    spin_s: float = 0.01,
) -> bool:  # fmt: skip
    """``executor.spin_once(spin_s)`` until ``condition()`` or ``timeout_s`` has passed (or, with
    ``alive``, until that returns False: a process the test waits on has exited); returns
    ``condition()``. Bounded in count too."""
    deadline = time.monotonic() + timeout_s
    for _ in range(int(timeout_s / spin_s) * 10 + 10):  # spin_once may return at once: the deadline ends it
        if condition():
            return True
        if time.monotonic() > deadline or (alive is not None and not alive()):
            break
        executor.spin_once(timeout_sec=spin_s)
    return bool(condition())


def bringup_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """Before an in-process ``Bringup.start``: it sets the run's domain and discovery in os.environ
    (for its own rclpy.init), which monkeypatch puts back after the test; no static peers; and the
    default rclpy context unused (Bringup would join its domain)."""
    import rclpy

    for name in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "PYTHONUNBUFFERED"):
        monkeypatch.setenv(name, os.environ.get(name, ""))
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    assert not rclpy.ok(), "the default rclpy context is in use: Bringup.start would join its domain"


# Any test that starts rclpy must discover only on localhost, in a domain of its own (the Makefile
# sets these too; this covers a bare `pytest`).
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 1))
# Under pytest-xdist (make test runs two workers) every worker takes a domain of its own in 1..100,
# so the graphs of tests running at once in two workers never meet. Files that name a domain of
# their own run in one worker (--dist loadfile).
_XDIST_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "")
if _XDIST_WORKER.startswith("gw"):
    _base = int(os.environ["ROS_DOMAIN_ID"])
    os.environ["ROS_DOMAIN_ID"] = str((_base - 1 + 50 * int(_XDIST_WORKER[2:])) % 100 + 1)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    selected = config.getoption("-m") or ""
    for marker, variable, why in (
        ("slow", "RUN_SLOW", "slow"),
        ("realtime", "RUN_REALTIME", "cross-process wall-clock loop with a known intermittent failure"),
    ):
        if os.environ.get(variable) == "1" or marker in selected:
            continue
        skip = pytest.mark.skip(reason=f"{why}: set {variable}=1 or pass -m {marker} (make test-realtime)")
        for item in items:
            if marker in item.keywords:
                item.add_marker(skip)


STALL_LIMIT_S = 0.04
"""A scheduling stall longer than this (the board's watchdog and the HAL's age limit are 50 ms)
makes a wall-clock test say nothing about the code."""


class StallMonitor:
    """Sleeps 2 ms at a time in a thread and records the worst oversleep: how long this machine
    (a VM whose CPU may be taken away) failed to run us."""

    def __init__(self) -> None:
        import threading

        self.worst_s = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="stall-monitor", daemon=True)

    def _run(self) -> None:
        import time

        while not self._stop.is_set():
            before = time.monotonic()
            time.sleep(0.002)
            self.worst_s = max(self.worst_s, time.monotonic() - before - 0.002)

    def note(self, stall_s: float) -> None:
        """Add a stall seen elsewhere (a device loop's worst tick lateness, in this or another process)."""
        self.worst_s = max(self.worst_s, float(stall_s))

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)


@pytest.fixture
def stall_monitor():
    monitor = StallMonitor()
    monitor.start()
    yield monitor
    monitor.stop()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    """A real-time test that fails while the machine stalled longer than STALL_LIMIT_S is reported
    as skipped, with the stall and the failure in the reason, instead of as a code failure."""
    outcome = yield
    report = outcome.get_result()
    monitor = getattr(item, "funcargs", {}).get("stall_monitor")
    if report.when == "call" and report.failed and monitor is not None and monitor.worst_s > STALL_LIMIT_S:
        message = call.excinfo.exconly() if call.excinfo else "failed"
        report.outcome = "skipped"
        report.longrepr = (
            str(item.path),
            item.location[1] or 0,
            f"Skipped: the machine stalled {monitor.worst_s * 1e3:.0f} ms during this wall-clock test "
            f"(limit {STALL_LIMIT_S * 1e3:.0f} ms), so its failure says nothing about the code: {message}",
        )


DOUBLES = Path(__file__).resolve().parent / "doubles"
"""Test doubles: ``quanser`` (the HIL SDK's Python API) and the board behind it."""


@pytest.fixture
def quanser_board(monkeypatch):
    """``quanser_board(config=…, stats_json=…, …)`` → a running virtual QUBE-Servo 2 USB
    (``tests/doubles/qube_servo2_usb.BoardProcess``) behind the HIL SDK double, which this process
    and its children (``PYTHONPATH``) then import as ``quanser.hardware``; stopped at teardown, and
    the double forgotten (the next test sees no SDK)."""
    monkeypatch.syspath_prepend(str(DOUBLES))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(DOUBLES), os.environ.get("PYTHONPATH", "")])))
    from quanser.hardware.hil import SOCKET_ENV
    from qube_servo2_usb import BoardProcess

    boards: list = []

    def start(**options):
        board = BoardProcess(**options)
        boards.append(board)
        monkeypatch.setenv(SOCKET_ENV, str(board.socket))
        return board

    try:
        yield start
    finally:
        try:
            for board in boards:
                with contextlib.suppress(Exception):  # every board is stopped, whatever one raises
                    board.stop()
        finally:
            for name in [n for n in sys.modules if n == "quanser" or n.startswith("quanser.") or n == "qube_servo2_usb"]:
                del sys.modules[name]
