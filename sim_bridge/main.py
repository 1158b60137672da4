"""``rl-hil-virtual-qube``: the virtual QUBE board as a process.

    rl-hil-virtual-qube --transport slcan --port-file /tmp/qube.port [--config device.yaml]
    rl-hil-virtual-qube --transport can --interface virtual --channel qube   (same-process tests)

With ``--transport slcan`` it emulates a USB–CAN adapter on a new pseudo-terminal and writes the
terminal's path to ``--port-file`` (and stdout) once it is ready; a host then opens it with
``can.Bus(interface="slcan", channel=PATH)``. ``--config`` is a YAML mapping of
:class:`rl_hil.board.virtual_qube.VirtualQubeConfig` fields (``real_style:``, ``faults:`` …);
``--real-style`` starts from the real-style profile. SIGTERM/SIGINT stop it cleanly; ``--stats-json``
then receives the run's counters, jitter, the board's own stalls (``board_stalls``: ticks served
more than a period late, their lateness, the longest, the watchdog checks they excused) and (with
``--log-commands``) every applied command and every change of the amplifier state.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can
import yaml

from rl_hil.board.virtual_qube import VirtualQube, VirtualQubeConfig, real_style
from rl_hil.config.checks import ConfigError, from_mapping
from rl_hil_sim_bridge.links import PythonCanLink, SlcanLink
from rl_hil_sim_bridge.runner import RealTimeRunner, RunStats, board_stalls, prepare_process, request_realtime


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rl-hil-virtual-qube", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--transport", choices=("slcan", "can"), default="slcan")
    parser.add_argument("--interface", default="virtual", help="python-can interface for --transport can")
    parser.add_argument("--channel", default="rl_hil", help="python-can channel for --transport can")
    parser.add_argument("--config", type=Path, help="YAML of VirtualQubeConfig fields")
    parser.add_argument("--real-style", action="store_true", help="start from the real-style profile")
    parser.add_argument("--duration", type=float, default=math.inf, help="stop after this many seconds")
    parser.add_argument("--port-file", type=Path, help="write the slcan pty path here when ready")
    parser.add_argument("--stats-json", type=Path, help="write counters and timing here at exit")
    parser.add_argument("--log-commands", action="store_true", help="record every applied command (for latency)")
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=10,
        help="SCHED_FIFO priority of the loop (0: normal scheduling); "
        "falls back to normal scheduling with a warning where the OS refuses",
    )
    return parser


def load_config(path: Path | None, start_real_style: bool) -> VirtualQubeConfig:
    base = real_style() if start_real_style else VirtualQubeConfig()
    if path is None:
        return base
    values = yaml.safe_load(path.read_text()) or {}
    if not isinstance(values, dict):
        raise ConfigError(f"{path}: expected a mapping of VirtualQubeConfig fields, got {type(values).__name__}")
    return from_mapping(VirtualQubeConfig, values, base)


def stats_payload(
    stats: RunStats, device: VirtualQube, realtime: bool, log_commands: bool, link_counters: dict[str, int]
) -> dict[str, Any]:
    """The board's record of a run (``--stats-json``, bringup's ``device.json``)."""
    return {
        "run": stats.summary(),
        "overrun_ticks": stats.overrun_ticks,  # (due device time s, lateness s), the first 10,000
        # Ticks the board served late, by how much, and the watchdog checks its stalls excused.
        "board_stalls": board_stalls(stats, device),
        "start_monotonic_s": stats.start_monotonic_s,
        "device": device.counters.as_dict(),
        "realtime_scheduling": realtime,
        "applied_voltage_v": device.applied_voltage_v,
        "amplifier_on": device.amplifier_on,
        "watchdog_tripped": device.watchdog_tripped,
        "commands": device.command_log if log_commands else [],
        # (device time s, amplifier on, cause): with "commands", the voltage applied at any time.
        "amplifier_events": device.amplifier_log if log_commands else [],
        # The adapter's side of the wire (slcan): lines it could not parse (answered with BELL),
        # frames refused while the channel was closed, frames it could not hand to the host.
        "link": link_counters,
    }


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        config = load_config(args.config, args.real_style)
    except (ConfigError, OSError, yaml.YAMLError) as error:
        print(f"rl-hil-virtual-qube: bad configuration: {error}", file=sys.stderr)
        return 2
    if not args.duration > 0:  # also refuses NaN
        print(f"rl-hil-virtual-qube: --duration must be > 0 s, got {args.duration}", file=sys.stderr)
        return 2
    device = VirtualQube(config)
    device.log_commands = args.log_commands
    try:
        link: Any = SlcanLink() if args.transport == "slcan" else PythonCanLink(args.interface, args.channel)
    except (ConfigError, OSError, ValueError, can.CanError) as error:
        print(f"rl-hil-virtual-qube: cannot open the {args.transport} transport: {error}", file=sys.stderr)
        return 2
    runner = RealTimeRunner(device, link)
    signal.signal(signal.SIGTERM, lambda *_: runner.stop.set())
    signal.signal(signal.SIGINT, lambda *_: runner.stop.set())
    try:
        prepare_process()
        realtime = request_realtime(args.realtime_priority)
        if args.realtime_priority > 0 and not realtime:
            print("rl-hil-virtual-qube: real-time priority refused; running with normal scheduling", file=sys.stderr)
        if args.transport == "slcan":
            if args.port_file:
                tmp = args.port_file.with_suffix(".tmp")
                tmp.write_text(link.port_path + "\n")
                os.replace(tmp, args.port_file)  # atomic: a reader never sees half a path
            print(link.port_path, flush=True)
        stats = runner.run(args.duration)
    finally:
        link.close()
    if args.stats_json:
        link_counters = link.counters() if isinstance(link, SlcanLink) else {}
        payload = stats_payload(stats, device, realtime, args.log_commands, link_counters)
        args.stats_json.parent.mkdir(parents=True, exist_ok=True)
        args.stats_json.write_text(json.dumps(payload))
    return 0


if __name__ == "__main__":
    sys.exit(main())
