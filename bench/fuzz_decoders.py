"""Fuzz the host's decode paths: slcan lines into the HAL, joint states and voltage commands
through the chains the nodes run. Seeded and reproducible; no ROS graph (messages are built from
the installed message classes, which needs no ``rclpy.init``).

    python bench/fuzz_decoders.py [--lines 100000] [--messages 100000] [--seed 0] [--json PATH]

Three parts; in each a crash is any exception that escapes the chain under test, and must be 0.

``slcan``: cases written to the master of a pseudo-terminal whose slave is the HAL's own slcan
port (``create_device`` with ``interface: slcan``, i.e. :class:`rl_hil.hal.slcan_host.ChunkedSlcanBus`
and :class:`rl_hil.hal.can_backend.CanDevice`), taken with ``device.poll()`` as the plant node
does. Cases: frames of a valid sample stream made with the project's encoders
(:func:`rl_hil.wire.protocol.encode`, :func:`rl_hil.wire.slcan.encode_frame`), mutations of them
(bit flips, hex digits, truncations, insertions, deletions, dlc, ids, extended/remote, lengths,
random payloads with a valid checksum, lower case, replays, terminators, huge lines), random
bytes, random printable lines, random slcan-like lines and runs longer than the HAL's line bound.
Every line the host takes off the port is attributed (the bus's line reader is wrapped to count
lines and bytes; the HAL's code is not changed) to what the HAL counted for it: a frame decoded,
a rejection (by ``counters.last_error``), or an adapter reply. Checked: every line is one of
those; the rejections add up to ``counters.rejected``; the decoded frames add up to
``counters.frames_received``, which splits into heartbeats, samples, stale pairs, unpaired
halves (and at most two halves waiting); every byte written was consumed; every returned sample
is finite.

``joint_states``: ``sensor_msgs/JointState`` messages (a valid 100 Hz stream interleaved with
wrong, swapped, missing, duplicated and huge name lists, arrays of random length holding NaN, inf,
1e308 and denormals, random stamps over the whole ``builtin_interfaces/Time`` range) through what
the policy node runs per message: ``stamp_nanoseconds``, ``decode_joint_state``, then
:func:`rl_hil.runtime.policy_step.policy_step` with a :class:`SafetyMonitor` and the shipped policy
(``models/ddpg_qube/policy.npz``) with exploration noise on. The host clock is simulated (one
control period per message), so the counts are reproducible. After a cutoff the supervisor's
``rearm`` is tried on every message, so the actor keeps seeing new states. Checked: every command
is finite and within ±saturation, and 0 V while latched.

``commands``: ``voltage_command`` messages (genuine ones signed with the run's key, with odd
voltages, old/future/negative stamps, duplicates, replays, forged or altered tags, near-valid tag
texts, wrong shapes, random everything) through what the plant node runs: ``decode_command``,
:meth:`CommandVerifier.verify`, then :meth:`CommandGate.on_command` (a supervisor that re-arms
whenever the gate disarmed); and the same messages through a plant without a key
(``parse_tag`` for the cutoff flag, then a second gate). Checked: every voltage a gate returns is
finite and within ±limit; a command the verifier calls authentic is one the signer made, taken
once (so no forged, altered or replayed tag is ever accepted).

Measured on the development host (2 cores, shared): see the JSON's ``wall_s``. The slcan part lives
in ``bench/_fuzz_slcan.py``, the two message parts in ``bench/_fuzz_messages.py``; this file runs them
and prints the report.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

from bench._fuzz_messages import fuzz_commands, fuzz_joint_states
from bench._fuzz_slcan import fuzz_slcan
from bench._harness import check_lines, machine_info, machine_line, write_json

DEFAULT_JSON = Path("out/bench/fuzz_decoders.json")


def _print_counts(title: str, counts: dict[str, Any]) -> None:
    print(f"  {title}")
    for name, value in counts.items():
        print(f"    {value:>9}  {name}")


def print_report(payload: dict[str, Any]) -> None:
    parts = payload["parts"]
    if "slcan" in parts:
        r = parts["slcan"]
        print(f"\nslcan lines into the HAL: {r['cases']} cases, {r['host_lines']} host lines, "
              f"{r['bytes_written']} bytes, {r['wall_s']:.1f} s")  # fmt: skip
        _print_counts("line outcomes", r["line_outcomes"])
        _print_counts("poll()", r["poll_outcomes"])
        counters = r["counters"]
        keys = ("frames_received", "samples", "rejected", "stale", "unpaired", "heartbeats", "late", "lost")
        _print_counts("HAL counters", {k: counters[k] for k in keys})
    if "joint_states" in parts:
        r = parts["joint_states"]
        print(f"\njoint_states through decode -> policy_step: {r['messages']} messages, {r['wall_s']:.1f} s")
        _print_counts("decode", r["decode"])
        _print_counts("decisions", r["decisions"])
        _print_counts("supervisor", r["supervisor"])
        print(f"    max |command| {r['max_abs_command_v']:.3f} V (saturation {r['saturation_v']} V)")
    if "commands" in parts:
        r = parts["commands"]
        print(f"\nvoltage_command through decode -> verify -> gate: {r['messages']} messages, {r['wall_s']:.1f} s")
        _print_counts("plant with the key", r["keyed_plant"])
        _print_counts("plant without a key", r["unsigned_plant"])
    print("\nchecks")
    for part, r in parts.items():
        print(f"  {part}: crashes {r['crashes']}")
        print(check_lines(r["checks"].items(), indent="    "))
        for example in r["crash_examples"]:
            print(f"    crash: {example}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lines", type=int, default=100_000, help="slcan cases into the HAL (0: skip)")
    parser.add_argument("--messages", type=int, default=100_000, help="joint states and commands, each (0: skip)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    args = parser.parse_args(argv)
    if args.lines < 0 or args.messages < 0 or args.seed < 0:
        parser.error("--lines, --messages and --seed must be >= 0")
    info = machine_info()
    print(machine_line("fuzz_decoders", info, f"seed {args.seed}"))
    t0 = time.perf_counter()
    parts: dict[str, Any] = {}
    if args.lines:
        parts["slcan"] = fuzz_slcan(args.lines, args.seed)
    if args.messages:
        parts["joint_states"] = fuzz_joint_states(args.messages, args.seed)
        parts["commands"] = fuzz_commands(args.messages, args.seed)
    payload = {
        "command": " ".join(["python", "bench/fuzz_decoders.py", *(sys.argv[1:] if argv is None else argv)]),
        "machine": info,
        "seed": args.seed,
        "wall_s": time.perf_counter() - t0,
        "parts": parts,
        "passed": all(all(r["checks"].values()) for r in parts.values()),
    }
    print_report(payload)
    print(f"\ntotal {payload['wall_s']:.1f} s; {'all checks passed' if payload['passed'] else 'CHECKS FAILED'}")
    write_json(args.json, payload)
    return 0 if payload["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
