"""HAL latency against the virtual QUBE in real time, over the virtual bus and over slcan/pty.

    python bench/hal_latency.py [--seconds 30] [--rates 500 1000] [--transports virtual slcan] [--json PATH]

For each transport and rate the device sends samples at that rate (physics at 1 kHz) and the host
runs a read → write loop at it through the HAL (``create_device``), the amplifier on, a 1 V sine
on a hanging pendulum. Measured, all on CLOCK_MONOTONIC (system-wide, so the same clock in both
processes):

| figure            | definition                                                                  |
| ----------------- | --------------------------------------------------------------------------- |
| command latency   | HAL ``write_voltage`` called → the board latched the command and the plant  |
|                   | runs on it (physics steps are split at a command's arrival; device log)     |
| sample latency    | the board took the sample (its device time) → HAL ``read()`` returned it     |
| device jitter     | how late each 1 ms physics tick was served                                   |
| overruns          | ticks served more than one period late                                       |

``virtual``: python-can's virtual bus, the device loop in a thread of this process (one GIL for
both, a pessimistic setting). ``slcan``: the device as its own process (``rl-hil-virtual-qube``)
behind an emulated USB–CAN adapter on a pseudo-terminal, the host on python-can's slcan
interface with the HAL's chunked reader (``rl_hil.hal.slcan_host``). The device asks for
SCHED_FIFO (``--device-priority``; 0 = normal scheduling).

Targets at 1 kHz: p99 ≤ 0.5 ms each way on the virtual bus, ≤ 1 ms over slcan/pty, zero device
overruns. The table is printed and the JSON written before the exit code (1 if a target fails).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

import can
import yaml

from bench._harness import all_passed, check_lines, checks_json, machine_info, machine_line, percentiles, write_json
from rl_hil.board.slcan_pty import SlcanPtyAdapter
from rl_hil.board.virtual_qube import VirtualQube
from rl_hil.hal.device import create_device
from rl_hil.hal.slcan_host import SLCAN_BUS_KWARGS
from rl_hil_sim_bridge.links import PythonCanLink
from rl_hil_sim_bridge.runner import RealTimeRunner, prepare_process

DEFAULT_JSON = Path("out/bench/hal_latency.json")
TARGET_P99_MS = {"virtual": 0.5, "slcan": 1.0}
TARGET_RATE_HZ = 1000


def host_loop(device_config: dict[str, Any], rate_hz: float, seconds: float) -> dict[str, Any]:
    """Read → write at the device's sample rate for ``seconds``.

    Returns (command number, send time) per write — the number counts every command since open
    from 1, which is the board's rolling counter unwrapped — and (device time, return time) per read.
    """
    sends: list[tuple[int, float]] = []
    samples: list[tuple[float, float]] = []
    with create_device(device_config) as dev:
        dev.read(timeout=2.0)
        dev.enable()
        start = time.monotonic()
        max_steps = int(seconds * rate_hz * 1.2) + 10
        for _ in range(max_steps):
            # read() blocks until the next sample, which paces the loop at the device's rate.
            sample = dev.read(timeout=0.2)
            returned = time.monotonic()
            samples.append((sample.device_time_s, returned))
            volts = math.sin(2 * math.pi * (returned - start))
            sent_at = time.monotonic()
            dev.write_voltage(volts)
            sends.append((dev.counters.commands_sent, sent_at))
            if returned - start >= seconds:
                break
    return {"sends": sends, "samples": samples, "counters": dev.counters.as_dict()}


def command_latencies(sends: list[tuple[int, float]], log: list, start_monotonic: float) -> list[float]:
    """Latch time (device log, rolling counters unwrapped from the first command, number 1) minus send time."""
    latched: dict[int, float] = {}
    number, previous = 0, 0
    for counter, device_time, _volts in log:
        number += (counter - previous) % 256
        previous = counter
        latched[number] = start_monotonic + device_time
    return [latched[n] - sent_at for n, sent_at in sends if n in latched]


def run_virtual(rate_hz: float, seconds: float, priority: int) -> dict[str, Any]:
    channel = f"bench-{uuid.uuid4().hex}"
    model = VirtualQube({"state_rate_hz": rate_hz})
    model.log_commands = True
    runner = RealTimeRunner(model, PythonCanLink("virtual", channel), realtime_priority=priority)
    thread = runner.start_thread(seconds + 15.0)
    try:
        time.sleep(0.05)
        host = host_loop({"backend": "can", "can": {"interface": "virtual", "channel": channel}}, rate_hz, seconds)
    finally:
        runner.stop.set()
        thread.join(timeout=5.0)
        runner.link.close()
    start = runner.stats.start_monotonic_s
    return {
        "host": host,
        "command_log": model.command_log,
        "start_monotonic_s": start,
        "device": model.counters.as_dict(),
        "run": runner.stats.summary(),
        "realtime": runner.realtime,
    }


def run_slcan(rate_hz: float, seconds: float, priority: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        (tmp_path / "device.yaml").write_text(yaml.safe_dump({"state_rate_hz": float(rate_hz)}))
        port_file, stats = tmp_path / "port", tmp_path / "stats.json"
        cmd = [
            sys.executable, "-m", "rl_hil_sim_bridge.main", "--transport", "slcan",
            "--config", str(tmp_path / "device.yaml"), "--port-file", str(port_file), "--stats-json", str(stats),
            "--duration", str(seconds + 30.0), "--log-commands", "--realtime-priority", str(priority),
        ]  # fmt: skip
        process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 20.0
            while not port_file.exists():
                if process.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("virtual QUBE process did not start")
                time.sleep(0.05)
            port = port_file.read_text().strip()
            config = {"backend": "can", "can": {"interface": "slcan", "channel": port, "options": SLCAN_BUS_KWARGS}}
            host = host_loop(config, rate_hz, seconds)
            time.sleep(0.2)
        finally:
            process.terminate()
            process.wait(timeout=15.0)
        payload = json.loads(stats.read_text())
    return {
        "host": host,
        "command_log": payload["commands"],
        "start_monotonic_s": payload["start_monotonic_s"],
        "device": payload["device"],
        "run": payload["run"],
        "realtime": payload.get("realtime_scheduling", False),
    }


def measure(transport: str, rate_hz: float, seconds: float, priority: int) -> dict[str, Any]:
    raw = (run_virtual if transport == "virtual" else run_slcan)(rate_hz, seconds, priority)
    host = raw["host"]
    start = raw["start_monotonic_s"]
    cmd = command_latencies(host["sends"], raw["command_log"], start)
    smp = [returned - (start + device_time) for device_time, returned in host["samples"]]
    return {
        "transport": transport,
        "rate_hz": rate_hz,
        "seconds": seconds,
        "command_latency": percentiles(cmd),
        "sample_latency": percentiles(smp),
        "commands_sent": len(host["sends"]),
        "commands_matched": len(cmd),
        "device": raw["device"],
        "device_run": raw["run"],
        "device_realtime_scheduling": raw["realtime"],
        "host_counters": host["counters"],
    }


def format_table(rows: list[dict[str, Any]]) -> str:
    header = (
        f"{'transport':<9} {'rate':>5}  {'cmd p50':>8} {'cmd p99':>8} {'cmd max':>8}  {'smp p50':>8} {'smp p99':>8} "
        f"{'smp max':>8}  {'jit p99':>8} {'jit max':>8} {'overruns':>8} {'lost':>5} {'rej':>4}"
    )
    lines = [header, "-" * len(header)]
    for r in rows:
        c, s, d = r["command_latency"], r["sample_latency"], r["device_run"]
        lost = r["commands_sent"] - r["commands_matched"]
        rejected = r["device"]["commands_rejected"] + r["host_counters"]["rejected"]
        lines.append(
            f"{r['transport']:<9} {r['rate_hz']:>5.0f}  {c['p50_ms']:>8.3f} {c['p99_ms']:>8.3f} {c['max_ms']:>8.3f}  "
            f"{s['p50_ms']:>8.3f} {s['p99_ms']:>8.3f} {s['max_ms']:>8.3f}  {d['jitter_p99_us'] / 1e3:>8.3f} "
            f"{d['jitter_max_us'] / 1e3:>8.3f} {d['overruns']:>8d} {lost:>5d} {rejected:>4d}"
        )
    lines.append(
        "(ms; cmd = write_voltage → latched by the board, smp = sampled → read() returned, jit = device tick lateness)"
    )
    return "\n".join(lines)


def check_targets(rows: list[dict[str, Any]]) -> list[tuple[str, bool]]:
    results = []
    for r in rows:
        if r["rate_hz"] != TARGET_RATE_HZ:
            continue
        limit = TARGET_P99_MS[r["transport"]]
        for key in ("command_latency", "sample_latency"):
            p99 = r[key]["p99_ms"]
            results.append((f"{r['transport']} {key.replace('_', ' ')} p99 {p99:.3f} ms <= {limit} ms", p99 <= limit))
        overruns = r["device_run"]["overruns"]
        results.append((f"{r['transport']} device overruns {overruns} == 0", overruns == 0))
    return results


# -- the adapter alone, in this process ------------------------------------------------------------


def adapter_round_trip(duration_s: float = 2.0, rate_hz: float = 1000.0) -> dict[str, Any]:
    """Host → adapter → host latency through python-can's slcan Bus and the emulated adapter alone.

    The host sends at ``rate_hz`` for ``duration_s`` (at most 10 s) a frame carrying its send time; an
    echo thread on the adapter records the one-way time and sends the frame back stamped with its own
    send time. Returns :func:`percentiles` [ms] of the round trip and of each direction, and the frames
    sent and lost.
    Both ends run in this process (threads sharing one GIL), so this is a pessimistic figure.
    """
    duration_s = min(duration_s, 10.0)
    n_frames = max(1, int(duration_s * rate_hz))
    period = 1.0 / rate_hz
    host_to_device_ns: list[int] = []
    with SlcanPtyAdapter() as adapter:
        stop = threading.Event()

        def echo() -> None:
            while not stop.is_set():
                frame = adapter.recv(timeout=0.05)
                if frame is None:
                    continue
                now = time.perf_counter_ns()
                host_to_device_ns.append(now - int.from_bytes(frame.data, "little"))
                adapter.send(0x101, time.perf_counter_ns().to_bytes(8, "little"))

        echo_thread = threading.Thread(target=echo, name="slcan-echo", daemon=True)
        echo_thread.start()
        bus = can.Bus(interface="slcan", channel=adapter.port_path, **SLCAN_BUS_KWARGS)
        round_trip_ns: list[int] = []
        device_to_host_ns: list[int] = []
        lost = 0
        try:
            # Let the adapter answer the open sequence, and drain its acks, before timing anything.
            end_open = time.monotonic() + 1.0
            while not adapter.is_open and time.monotonic() < end_open:
                time.sleep(0.001)
            while bus.recv(timeout=0.01) is not None:
                pass
            next_tick = time.perf_counter()
            for _ in range(n_frames):
                t0 = time.perf_counter_ns()
                bus.send(can.Message(arbitration_id=0x100, data=t0.to_bytes(8, "little"), is_extended_id=False))
                reply = bus.recv(timeout=0.1)
                t1 = time.perf_counter_ns()
                if reply is None:
                    lost += 1
                else:
                    round_trip_ns.append(t1 - t0)
                    device_to_host_ns.append(t1 - int.from_bytes(reply.data, "little"))
                next_tick += period
                pause = next_tick - time.perf_counter()
                if pause > 0:
                    time.sleep(pause)
        finally:
            bus.shutdown()
            stop.set()
            echo_thread.join(timeout=1.0)

    return {
        "frames": n_frames,
        "lost": lost,
        "round_trip": percentiles([ns * 1e-9 for ns in round_trip_ns]),
        "host_to_device": percentiles([ns * 1e-9 for ns in host_to_device_ns]),
        "device_to_host": percentiles([ns * 1e-9 for ns in device_to_host_ns]),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--rates", type=float, nargs="+", default=[500.0, 1000.0])
    parser.add_argument("--transports", nargs="+", choices=("virtual", "slcan"), default=["virtual", "slcan"])
    parser.add_argument(
        "--device-priority", type=int, default=10, help="SCHED_FIFO priority of the device loop (0: off)"
    )
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    parser.add_argument(
        "--adapter-only", action="store_true", help="only the emulated slcan adapter, both ends in this process"
    )
    args = parser.parse_args(argv)
    if not 0 < args.seconds <= 600:
        parser.error("--seconds must be in (0, 600]")
    if args.adapter_only:
        result = adapter_round_trip(min(args.seconds, 10.0), max(args.rates))
        for name in ("round_trip", "host_to_device", "device_to_host"):
            figures = result[name]
            print(f"{name:>16}: p50 {figures['p50_ms']:.3f} ms  p99 {figures['p99_ms']:.3f} ms  max {figures['max_ms']:.3f} ms")
        print(f"frames {result['frames']}, lost {result['lost']}")
        return 0 if result["lost"] == 0 else 1
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # no DDS here, but keep the rule
    prepare_process()  # switch interval and a frozen heap, for the host loop and the in-process device
    rows = []
    for transport in args.transports:
        for rate in args.rates:
            print(f"measuring {transport} at {rate:.0f} Hz for {args.seconds:.0f} s ...", flush=True)
            rows.append(measure(transport, rate, args.seconds, args.device_priority))
    print()
    info = machine_info()
    print(machine_line("hal_latency", info))
    print(format_table(rows))
    targets = check_targets(rows)
    print()
    print(check_lines(targets))
    payload = {"machine": info, "rows": rows, "targets": checks_json(targets), "passed": all_passed(targets)}
    print()
    write_json(args.json, payload, default=float)
    return 0 if payload["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
