"""``quanser.hardware.HIL`` of the double: the SDK's calls, answered by a virtual QUBE-Servo 2 in
another process (``tests/doubles/qube_servo2_usb.py``) over a Unix socket.

What the double holds the caller to, as the SDK does (its calls hand the buffers to C through
cffi's ``from_buffer``, which reinterprets their bytes):

- every channel list and data buffer supports the buffer protocol (a Python list does not: the
  SDK raises ``TypeError``) and has the SDK's element size: channels ``t_uint32`` (4 bytes), analog
  and other values ``t_double`` (8), encoder counts ``t_int32`` (4), digital values ``t_boolean``
  (1), watchdog digital states ``t_digital_state`` (a C enum, 4). The SDK would silently read
  garbage from a wrong size; the double refuses it with ``TypeError``, so a backend bug shows here;
- buffers hold at least the count the call is given;
- reads fill the caller's buffers in place and return ``None``; task reads return the number of
  samples read (0 once the task is stopped);
- every failure is ``HILError(error_code)`` with a negative code (the double's own numbers, below:
  the SDK's codes are not published in the examples).

Calls from several threads each use a connection of their own (the SDK's calls may run in parallel:
a reader task's blocking read in one thread, writes in another).
"""

from __future__ import annotations

import os
import threading
from multiprocessing.connection import Client
from typing import Any

from quanser.common import GenericError

SOCKET_ENV = "QUANSER_DOUBLE_SOCKET"
"""The environment variable naming the virtual board's socket (``qube_servo2_usb.py --socket``)."""
AUTHKEY = b"rl_hil quanser double"

# The double's error codes (negative, as the SDK's).
BOARD_NOT_FOUND = -1001
BOARD_IN_USE = -1073
CARD_NOT_OPEN = -1002
INVALID_CHANNEL = -1003
WATCHDOG_EXPIRED = -1004
INVALID_TASK = -1005
BUFFER_OVERFLOW = -1006
INVALID_ARGUMENT = -1007
NOT_SUPPORTED = -1008
CONNECTION_LOST = -1009


class HILError(GenericError):
    MESSAGES = {
        BOARD_NOT_FOUND: "The board could not be found (is it connected, and the type right?)",
        BOARD_IN_USE: "The board is already open in another process",
        CARD_NOT_OPEN: "The HIL card is not open",
        INVALID_CHANNEL: "A channel number is not one of this board's",
        WATCHDOG_EXPIRED: "The watchdog has expired: outputs are protected until watchdog_clear",
        INVALID_TASK: "The task handle is not valid",
        BUFFER_OVERFLOW: "The task buffer overflowed: samples were not read fast enough",
        INVALID_ARGUMENT: "An argument is out of range",
        NOT_SUPPORTED: "This board does not support the operation",
        CONNECTION_LOST: "The connection to the board was lost",
    }


_SIZES = {"uint32": 4, "int32": 4, "double": 8, "boolean": 1, "digital_state": 4}
_FLOATS = {"double"}


def _values(buffer: Any, count: int, kind: str, name: str) -> list[Any]:
    """The first ``count`` elements of ``buffer`` as Python numbers, checked as the SDK's C side
    would need them (see the module docstring)."""
    if buffer is None:
        if count:
            raise TypeError(f"{name}: None with a count of {count}")
        return []
    view = _view(buffer, count, kind, name)
    return [float(v) if kind in _FLOATS else int(v) for v in view[:count]]


def _view(buffer: Any, count: int, kind: str, name: str) -> memoryview:
    if isinstance(count, bool) or not isinstance(count, int) or count < 0:
        raise TypeError(f"{name}: the count must be a non-negative int, got {count!r}")
    try:
        view = memoryview(buffer)
    except TypeError:
        raise TypeError(
            f"{name}: expected a buffer (numpy array or array.array), got {type(buffer).__name__}"
        ) from None
    if view.itemsize != _SIZES[kind]:
        raise TypeError(f"{name}: {kind} elements are {_SIZES[kind]} bytes, the buffer's are {view.itemsize}")
    is_float = view.format.lstrip("<=@") in ("d", "f")
    if is_float != (kind in _FLOATS):
        raise TypeError(f"{name}: {kind} elements needed, the buffer holds {view.format!r}")
    view = view.cast("B").cast(view.format.lstrip("<=@")) if view.ndim != 1 else view
    if len(view) < count:
        raise TypeError(f"{name}: the buffer holds {len(view)} elements, the call says {count}")
    return view


def _fill(buffer: Any, values: list[Any], kind: str, name: str) -> None:
    if buffer is None:
        return
    view = _view(buffer, len(values), kind, name)
    if view.readonly:
        raise TypeError(f"{name}: the buffer is read-only")
    as_bool = view.format.lstrip("<=@") == "?"
    for i, value in enumerate(values):
        view[i] = bool(value) if as_bool else value


class HIL:
    """One board. ``HIL()`` then :meth:`open`, or ``HIL(card_type, card_identifier)`` at once."""

    INFINITE = -1
    """``num_samples`` of a task that runs until stopped (the double's value; code passes the name)."""

    def __init__(self, card_type: str | None = None, card_identifier: str | None = None):
        self._session: int | None = None
        self._address: str | None = None
        self._local = threading.local()
        self._connections: list[tuple[threading.Thread, Any]] = []
        self._lock = threading.Lock()
        if card_type is not None:
            self.open(card_type, card_identifier or "0")

    # -- the connection ---------------------------------------------------------------------
    def _connection(self) -> Any:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            try:
                conn = Client(self._address, family="AF_UNIX", authkey=AUTHKEY)
            except OSError:
                raise HILError(CONNECTION_LOST) from None
            if self._session is not None:
                conn.send(("attach", (self._session,)))
                self._reply(conn)
            self._local.conn = conn
            with self._lock:
                # A connection per thread; those of threads that ended are closed here.
                alive = [(t, c) for t, c in self._connections if t.is_alive() or c.close()]
                self._connections = [*alive, (threading.current_thread(), conn)]
        return conn

    @staticmethod
    def _reply(conn: Any) -> Any:
        try:
            status, value = conn.recv()
        except (EOFError, OSError):
            raise HILError(CONNECTION_LOST) from None
        if status == "error":
            raise HILError(value)
        return value

    def _call(self, method: str, *args: Any) -> Any:
        if self._session is None:
            raise HILError(CARD_NOT_OPEN)
        conn = self._connection()
        try:
            conn.send((method, args))
        except OSError:
            raise HILError(CONNECTION_LOST) from None
        return self._reply(conn)

    # -- open and close --------------------------------------------------------------------
    def open(self, card_type: str, card_identifier: str) -> None:
        self.close()
        if not isinstance(card_type, str) or not isinstance(card_identifier, str):
            raise TypeError("card_type and card_identifier must be str")
        address = os.environ.get(SOCKET_ENV, "")
        if not address or not os.path.exists(address):
            raise HILError(BOARD_NOT_FOUND)
        self._address = address
        conn = self._connection()
        conn.send(("open", (card_type, card_identifier)))
        self._session = self._reply(conn)

    def is_valid(self) -> bool:
        return self._session is not None

    def close(self) -> None:
        if self._session is not None:
            try:
                self._call("close")
            finally:
                self._session = None
        with self._lock:
            for _, conn in self._connections:
                try:
                    conn.close()
                except OSError:
                    pass
            self._connections.clear()
        self._local = threading.local()

    # -- immediate I/O ----------------------------------------------------------------------
    def read_encoder(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = _values(channels, num_channels, "uint32", "channels")
        _view(buffer, num_channels, "int32", "buffer")
        _fill(buffer, self._call("read_encoder", ch), "int32", "buffer")

    def read_analog(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = _values(channels, num_channels, "uint32", "channels")
        _view(buffer, num_channels, "double", "buffer")
        _fill(buffer, self._call("read_analog", ch), "double", "buffer")

    def read_digital(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = _values(channels, num_channels, "uint32", "channels")
        _view(buffer, num_channels, "boolean", "buffer")
        _fill(buffer, self._call("read_digital", ch), "boolean", "buffer")

    def read_other(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = _values(channels, num_channels, "uint32", "channels")
        _view(buffer, num_channels, "double", "buffer")
        _fill(buffer, self._call("read_other", ch), "double", "buffer")

    def write_analog(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = _values(channels, num_channels, "uint32", "channels")
        self._call("write_analog", ch, _values(buffer, num_channels, "double", "buffer"))

    def write_digital(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = _values(channels, num_channels, "uint32", "channels")
        self._call("write_digital", ch, _values(buffer, num_channels, "boolean", "buffer"))

    def write_other(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = _values(channels, num_channels, "uint32", "channels")
        self._call("write_other", ch, _values(buffer, num_channels, "double", "buffer"))

    def write(
        self,
        analog_channels: Any,
        num_analog_channels: int,
        pwm_channels: Any,
        num_pwm_channels: int,
        digital_channels: Any,
        num_digital_channels: int,
        other_channels: Any,
        num_other_channels: int,
        analog_buffer: Any,
        pwm_buffer: Any,
        digital_buffer: Any,
        other_buffer: Any,
    ) -> None:
        """Every output group in one call (the SDK's order: all channel lists, then all buffers)."""
        groups = (
            (_values(analog_channels, num_analog_channels, "uint32", "analog_channels"),
             _values(analog_buffer, num_analog_channels, "double", "analog_buffer")),
            (_values(pwm_channels, num_pwm_channels, "uint32", "pwm_channels"),
             _values(pwm_buffer, num_pwm_channels, "double", "pwm_buffer")),
            (_values(digital_channels, num_digital_channels, "uint32", "digital_channels"),
             _values(digital_buffer, num_digital_channels, "boolean", "digital_buffer")),
            (_values(other_channels, num_other_channels, "uint32", "other_channels"),
             _values(other_buffer, num_other_channels, "double", "other_buffer")),
        )  # fmt: skip
        self._call("write", groups)

    def set_encoder_counts(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = _values(channels, num_channels, "uint32", "channels")
        self._call("set_encoder_counts", ch, _values(buffer, num_channels, "int32", "buffer"))

    def set_digital_directions(
        self, input_channels: Any, num_input_channels: int, output_channels: Any, num_output_channels: int
    ) -> None:
        inputs = _values(input_channels, num_input_channels, "uint32", "input_channels")
        outputs = _values(output_channels, num_output_channels, "uint32", "output_channels")
        self._call("set_digital_directions", inputs, outputs)

    def get_string_property(self, property_code: int, max_length: int) -> str:
        return str(self._call("get_string_property", int(property_code)))[: int(max_length)]

    # -- tasks ------------------------------------------------------------------------------
    def task_create_reader(
        self,
        samples_in_buffer: int,
        analog_channels: Any,
        num_analog_channels: int,
        encoder_channels: Any,
        num_encoder_channels: int,
        digital_channels: Any,
        num_digital_channels: int,
        other_channels: Any,
        num_other_channels: int,
    ) -> Any:
        channels = (
            _values(analog_channels, num_analog_channels, "uint32", "analog_channels"),
            _values(encoder_channels, num_encoder_channels, "uint32", "encoder_channels"),
            _values(digital_channels, num_digital_channels, "uint32", "digital_channels"),
            _values(other_channels, num_other_channels, "uint32", "other_channels"),
        )
        self._task_channels = getattr(self, "_task_channels", {})
        task = self._call("task_create_reader", int(samples_in_buffer), channels)
        self._task_channels[task] = [len(c) for c in channels]
        return task

    def task_set_buffer_overflow_mode(self, task: Any, mode: int) -> None:
        self._call("task_set_buffer_overflow_mode", task, int(mode))

    def task_start(self, task: Any, clock: int, frequency: float, num_samples: int) -> None:
        self._call("task_start", task, int(clock), float(frequency), int(num_samples))

    def task_read(
        self,
        task: Any,
        num_samples: int,
        analog_buffer: Any,
        encoder_buffer: Any,
        digital_buffer: Any,
        other_buffer: Any,
    ) -> int:
        sizes = getattr(self, "_task_channels", {}).get(task)
        if sizes is None:
            raise HILError(INVALID_TASK)
        buffers = (analog_buffer, encoder_buffer, digital_buffer, other_buffer)
        kinds = ("double", "int32", "boolean", "double")
        names = ("analog_buffer", "encoder_buffer", "digital_buffer", "other_buffer")
        for buffer, size, kind, name in zip(buffers, sizes, kinds, names):
            if size:
                _view(buffer, size * int(num_samples), kind, name)  # interleaved: [ch0, ch1, ch0, ch1, …]
        read, groups = self._call("task_read", task, int(num_samples))
        for buffer, values, kind, name in zip(buffers, groups, kinds, names):
            if values:
                _fill(buffer, values, kind, name)
        return int(read)

    def task_stop(self, task: Any) -> None:
        self._call("task_stop", task)

    def task_delete(self, task: Any) -> None:
        self._call("task_delete", task)
        getattr(self, "_task_channels", {}).pop(task, None)

    # -- watchdog ---------------------------------------------------------------------------
    def watchdog_set_analog_expiration_state(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = _values(channels, num_channels, "uint32", "channels")
        self._call("watchdog_set_analog_expiration_state", ch, _values(buffer, num_channels, "double", "buffer"))

    def watchdog_set_digital_expiration_state(self, channels: Any, num_channels: int, buffer: Any) -> None:
        ch = _values(channels, num_channels, "uint32", "channels")
        states = _values(buffer, num_channels, "digital_state", "buffer")
        self._call("watchdog_set_digital_expiration_state", ch, states)

    def watchdog_start(self, timeout: float) -> None:
        self._call("watchdog_start", float(timeout))

    def watchdog_reload(self) -> bool:
        return bool(self._call("watchdog_reload"))

    def watchdog_is_expired(self) -> bool:
        return bool(self._call("watchdog_is_expired"))

    def watchdog_clear(self) -> None:
        self._call("watchdog_clear")

    def watchdog_stop(self) -> None:
        self._call("watchdog_stop")
