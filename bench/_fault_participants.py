"""The fault campaign's foreign participants (``bench/fault_campaign.py``): the intruder node that
spoofs commands and garbage joint states, the visitor that joins and leaves, each its own process
(``fault_campaign.py --foreign`` / ``--join``, in the run's ROS domain, discovery on this host); and
the bytes put into the slcan pseudo-terminal."""

from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import queue
import random
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

from rl_hil.wire.protocol import VOLTAGE_LIMIT_V

CAMPAIGN_SCRIPT = Path(__file__).resolve().with_name("fault_campaign.py")
"""The script the participants run as (``--foreign``, ``--join``)."""
FOREIGN_VOLTS = VOLTAGE_LIMIT_V
"""What the spoofing node asks for [V]: the most the wire carries."""
HUGE_ELEMENTS = 100_000
ANSWER_DELAY_S = 0.003
"""The foreign node answers a sample this long after it came [s]: after the policy's answer has
reached the plant, whose command subscription keeps one message (two arriving together: the
older is dropped by DDS, and the plant never sees it)."""


# -- foreign participants (their own processes) -------------------------------------------------
def _require_localhost_env() -> None:
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST" or not os.environ.get("ROS_DOMAIN_ID"):
        raise SystemExit("foreign node: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and ROS_DOMAIN_ID must be set")


def garbage_joint_state(kind: str, stamp_ns: int) -> Any:
    """A malformed or oversized ``joint_states`` message stamped ``stamp_ns``."""
    from sensor_msgs.msg import JointState

    from rl_hil_nodes.messages import JOINT_NAMES, stamp_from_seconds

    msg = JointState()
    msg.header.stamp = stamp_from_seconds(stamp_ns * 1e-9)
    msg.header.frame_id = "0"
    if kind == "wrong_names":
        msg.name, msg.position, msg.velocity = ["elbow", "wrist"], [0.1, 0.2], [0.0, 0.0]
    elif kind == "nan":
        msg.name, msg.position, msg.velocity = list(JOINT_NAMES), [math.nan, math.nan], [math.inf, -math.inf]
    elif kind == "huge":  # the loop's joints first, then 10^5 - 2 others: the decode must stay bounded
        msg.name = list(JOINT_NAMES) + [f"j{i}" for i in range(HUGE_ELEMENTS - 2)]
        msg.position = [0.0] * HUGE_ELEMENTS
        msg.velocity = [0.0] * HUGE_ELEMENTS
        msg.effort = [0.0] * HUGE_ELEMENTS
    elif kind != "empty":
        raise ValueError(f"unknown garbage kind {kind!r}")
    return msg


class Intruder:
    """The foreign node's ROS side: answers samples with commands of its own (signed with the run's
    key, unsigned or with a made-up tag) and publishes garbage joint states. Each action returns its
    events: (``time.monotonic()`` of the publish, the stamp it carried [ns])."""

    def __init__(self, key_path: str | None) -> None:
        import rclpy
        from sensor_msgs.msg import JointState

        from rl_hil.safety.command_auth import CommandSigner, read_key_file
        from rl_hil_nodes.messages import JOINT_STATES_TOPIC, LOOP_QOS, VOLTAGE_COMMAND_TOPIC

        rclpy.init()
        self.rclpy = rclpy
        self.node = rclpy.create_node("intruder")
        self.signer = CommandSigner(read_key_file(Path(key_path))) if key_path else None
        self.rng = random.Random(18)
        self.commands = self.node.create_publisher(JointState, VOLTAGE_COMMAND_TOPIC, LOOP_QOS)
        self.states = self.node.create_publisher(JointState, JOINT_STATES_TOPIC, LOOP_QOS)
        self.pending: list[tuple[float, str, int]] = []  # (volts, tag kind, samples left to answer)
        self.due: list[tuple[float, Any]] = []  # samples to answer: (host time to answer at, stamp)
        self.events: list[tuple[float, int]] = []
        self.newest_stamp_ns: int | None = None
        self.node.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_sample, LOOP_QOS)

    def _on_sample(self, msg: Any) -> None:
        from rl_hil_nodes.messages import JOINT_NAMES, stamp_nanoseconds

        if list(msg.name) != list(JOINT_NAMES) or not all(math.isfinite(x) for x in msg.position):
            return  # our own garbage (or someone else's)
        self.newest_stamp_ns = stamp_nanoseconds(msg.header.stamp)
        if self.pending:
            self.due.append((time.monotonic() + ANSWER_DELAY_S, msg.header.stamp))

    def _answer(self, stamp: Any) -> None:
        from rl_hil_nodes.messages import stamp_nanoseconds, voltage_command

        if not self.pending:
            return
        stamp_ns = stamp_nanoseconds(stamp)
        volts, tag_kind, remaining = self.pending[0]
        if tag_kind == "signed":
            tag = self.signer.sign(stamp_ns, volts)
        elif tag_kind == "madeup":
            tag = f"rlhil1:{time.monotonic_ns()}:0:{self.rng.getrandbits(128):032x}"
        else:
            tag = ""
        self.events.append((time.monotonic(), stamp_ns))  # before the publish: the plant may act within it
        self.commands.publish(voltage_command(stamp, volts, tag=tag))
        self.pending[0] = (volts, tag_kind, remaining - 1)
        if remaining <= 1:
            self.pending.pop(0)

    def wait_for_sample(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while self.newest_stamp_ns is None and time.monotonic() < deadline:
            self.rclpy.spin_once(self.node, timeout_sec=0.05)
        return self.newest_stamp_ns is not None

    def answer_samples(self, volts: float, tag_kind: str, samples: int) -> None:
        """Answer the next ``samples`` samples with ``volts`` (at most 5 s of trying)."""
        self.pending.append((volts, tag_kind, samples))
        end = time.monotonic() + 5.0
        while self.pending and time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.0005)
            while self.due and self.due[0][0] <= time.monotonic():
                self._answer(self.due.pop(0)[1])
        self.pending.clear()
        self.due.clear()

    def publish_garbage(self, kind: str, count: int) -> None:
        """``count`` garbage joint states 2 ms apart, stamped 1 µs after the newest real sample."""
        for _ in range(5):  # a fresh newest stamp
            self.rclpy.spin_once(self.node, timeout_sec=0.005)
        for _ in range(count):
            stamp = (self.newest_stamp_ns or 0) + 1000
            self.states.publish(garbage_joint_state(kind, stamp))
            # After the publish: serializing 10^5 names takes this process tens of ms.
            self.events.append((time.monotonic(), stamp))
            time.sleep(0.002)

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def foreign_main(key_path: str | None) -> int:
    """The foreign node: reads commands on stdin, answers one JSON line each on stdout.

    ``spoof <notag|madeup> N``: answer the next N samples with +12 V and the sample's stamp.
    ``command <signed|unsigned> <value>``: answer the next sample with ``value`` V.
    ``jointstate <kind> N``: publish N garbage joint states (:func:`garbage_joint_state`), 2 ms apart,
    stamped 1 µs after the newest real sample. ``quit``."""
    _require_localhost_env()
    intruder = Intruder(key_path)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in sys.stdin], daemon=True).start()

    def reply(**payload: Any) -> None:
        print(json.dumps(payload), flush=True)

    reply(ready=intruder.wait_for_sample(30.0))
    try:
        while True:
            try:
                line = lines.get(timeout=0.01)
            except queue.Empty:
                intruder.rclpy.spin_once(intruder.node, timeout_sec=0.0)
                continue
            words = line.split()
            if not words or words[0] == "quit":
                break
            intruder.events.clear()
            if words[0] == "spoof":
                intruder.answer_samples(FOREIGN_VOLTS, words[1], int(words[2]))
            elif words[0] == "command":
                intruder.answer_samples(float(words[2]), words[1], 1)
            elif words[0] == "jointstate":
                intruder.publish_garbage(words[1], int(words[2]))
            reply(events=intruder.events)
    finally:
        intruder.close()
    return 0


def join_main(spin_s: float) -> int:
    """A participant joining mid-run: subscribes to the loop's topics, spins ``spin_s``, leaves."""
    _require_localhost_env()
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from rl_hil_nodes.messages import (
        DIAGNOSTICS_TOPIC,
        JOINT_STATES_TOPIC,
        LOOP_QOS,
        POLICY_DETAIL_TOPIC,
        RECORD_QOS,  # fmt: skip
        VOLTAGE_COMMAND_TOPIC,
    )

    started = time.monotonic()
    rclpy.init()
    node = rclpy.create_node("visitor")
    received = {"n": 0}

    def count(_: Any) -> None:
        received["n"] += 1

    for msgtype, topic, qos in ((JointState, JOINT_STATES_TOPIC, LOOP_QOS), (JointState, VOLTAGE_COMMAND_TOPIC, LOOP_QOS),
                                (Float64MultiArray, POLICY_DETAIL_TOPIC, RECORD_QOS),
                                (DiagnosticArray, DIAGNOSTICS_TOPIC, RECORD_QOS)):  # fmt: skip
        node.create_subscription(msgtype, topic, count, qos)
    end = time.monotonic() + spin_s
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.01)
    node.destroy_node()
    rclpy.try_shutdown()
    print(json.dumps({"started": started, "left": time.monotonic(), "received": received["n"]}), flush=True)
    return 0


class Foreign:
    """The foreign node's process; :meth:`ask` sends one command and returns its events."""

    def __init__(self, env: dict[str, str], log: Path, key_path: Path | None = None) -> None:
        argv = [sys.executable, str(CAMPAIGN_SCRIPT), "--foreign"]
        if key_path is not None:
            argv += ["--key", str(key_path)]
        self._log = log.open("wb")
        self.process = subprocess.Popen(argv, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        stderr=self._log, text=True)  # fmt: skip
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=lambda: [self._lines.put(line) for line in self.process.stdout], daemon=True).start()

    def read(self, timeout_s: float, spin: Any) -> dict[str, Any]:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                return json.loads(self._lines.get_nowait())
            except queue.Empty:
                spin(0.02)
        raise TimeoutError("the foreign node did not answer")

    def ask(self, command: str, spin: Any) -> list[tuple[float, int]]:
        self.process.stdin.write(command + "\n")
        self.process.stdin.flush()
        return [tuple(e) for e in self.read(15.0, spin)["events"]]

    def close(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            self.process.stdin.write("quit\n")
            self.process.stdin.close()
        try:
            self.process.wait(10.0)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(5.0)
        self._log.close()


# -- the pseudo-terminal ------------------------------------------------------------------------
def pty_garbage(kind: str, side: str, rng: random.Random) -> bytes:
    """Bytes to inject: ``random`` (256 random bytes) or ``frames`` (slcan lines that are malformed,
    or well-formed with one flipped bit in a CAN payload, of the frames the ``side`` that reads them
    expects: samples for the host, commands for the board)."""
    from rl_hil.wire import protocol
    from rl_hil.wire.slcan import encode_frame

    if kind == "random":
        return bytes(rng.getrandbits(8) for _ in range(256))
    if side == "host":
        message = protocol.EncoderState(arm_counts=1234, pendulum_counts=-77, sequence=rng.getrandbits(8))
    else:
        message = protocol.Command(voltage_v=FOREIGN_VOLTS, amplifier_enable=True, counter=rng.getrandbits(8))
    arbitration_id, data = protocol.encode(message)
    lines = []
    for _ in range(4):
        flipped = bytearray(data)
        bit = rng.randrange(len(flipped) * 8)
        flipped[bit // 8] ^= 1 << (bit % 8)
        lines.append(encode_frame(arbitration_id, bytes(flipped)))
    line = encode_frame(arbitration_id, data)
    lines += [line[:6] + b"\r", line[:-1] + b"F\r", b"t" + b"Z" * 19 + b"\r", b"t1008" + b"0" * 80 + b"\r",
              b"T" + line[1:], bytes([0xC3, 0xA9, 0xFF]) + b"\r"]  # fmt: skip
    return b"".join(lines)


def inject_pty(port: str, side: str, data: bytes) -> str:
    """Put ``data`` where ``side`` reads it: ``host`` — into the input queue of the terminal the
    plant node reads (TIOCSTI, byte by byte); ``board`` — written to the terminal, which the board's
    adapter reads. Returns "" or why it could not."""
    fd = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        if side == "board":
            os.write(fd, data)
            return ""
        for byte in data:
            try:
                fcntl.ioctl(fd, termios.TIOCSTI, bytes([byte]))
            except OSError as error:
                return f"TIOCSTI refused: {error}"
        return ""
    finally:
        os.close(fd)
