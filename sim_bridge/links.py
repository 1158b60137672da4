"""Frame transports of the device side: one ``send``/``recv`` shape over python-can and slcan/pty."""

from __future__ import annotations

from typing import Protocol

import can

from rl_hil.board.slcan_pty import SlcanPtyAdapter
from rl_hil.hal.device import check_can_interface
from rl_hil.wire.slcan import Frame


class FrameLink(Protocol):
    def send(self, arbitration_id: int, data: bytes) -> bool: ...
    def send_all(self, frames: list[tuple[int, bytes]]) -> int:
        """Send the frames due at one instant, in order; returns how many went out."""
        ...
    def recv(self, timeout: float) -> tuple[int, bytes] | None: ...
    def close(self) -> None: ...


class PythonCanLink:
    """The device on a python-can bus (``virtual`` in one process, or a real interface)."""

    def __init__(self, interface: str = "virtual", channel: str = "rl_hil", **kwargs: object):
        check_can_interface(interface, "PythonCanLink interface")
        # receive_own_messages stays off: the device must not hear its own state frames.
        self.bus = can.Bus(interface=interface, channel=channel, **kwargs)
        self.dropped_tx = 0

    def send(self, arbitration_id: int, data: bytes) -> bool:
        try:
            self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False), timeout=0.0)
            return True
        except can.CanError:
            self.dropped_tx += 1
            return False

    def send_all(self, frames: list[tuple[int, bytes]]) -> int:
        return sum(self.send(arbitration_id, data) for arbitration_id, data in frames)

    def recv(self, timeout: float) -> tuple[int, bytes] | None:
        message = self.bus.recv(timeout=max(0.0, timeout))
        if message is None or message.is_error_frame or message.is_remote_frame:
            return None
        return message.arbitration_id, bytes(message.data)

    def close(self) -> None:
        self.bus.shutdown()


class SlcanLink:
    """The device as the firmware of a USB–CAN adapter speaking slcan on a pseudo-terminal."""

    def __init__(self) -> None:
        self.adapter = SlcanPtyAdapter()

    @property
    def port_path(self) -> str:
        return self.adapter.port_path

    def send(self, arbitration_id: int, data: bytes) -> bool:
        return self.adapter.send(arbitration_id, data)

    def send_all(self, frames: list[tuple[int, bytes]]) -> int:
        # One write for a sample's frames (and a heartbeat due with it): the host wakes once per
        # sample, not once per frame. A real adapter hands over what it has in one USB transfer.
        return self.adapter.send_frames([Frame(arbitration_id, bytes(data)) for arbitration_id, data in frames])

    def recv(self, timeout: float) -> tuple[int, bytes] | None:
        frame = self.adapter.recv(timeout=max(0.0, timeout))
        if frame is None or frame.remote or frame.extended:
            return None
        return frame.arbitration_id, bytes(frame.data)

    def counters(self) -> dict[str, int]:
        """What the adapter counted of the host's bytes and its own frames (for ``device.json``)."""
        a = self.adapter
        return {"malformed_lines": a.malformed, "frames_in": a.frames_in, "frames_out": a.frames_out,
                "frames_rejected": a.frames_rejected, "dropped_tx": a.dropped_tx, "dropped_closed": a.dropped_closed}  # fmt: skip

    def close(self) -> None:
        self.adapter.close()
