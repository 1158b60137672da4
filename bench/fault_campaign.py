"""Fault campaign on the bringup loop (issue 18): inject each fault, measure what the board applied.

    python bench/fault_campaign.py [--repeats 3] [--cases 1,2,3,4,5,6,7] [--out DIR] [--json PATH]

Each session is one short ``rl-hil bringup`` (:class:`rl_hil_nodes.bringup.Bringup`, in this
process: the virtual QUBE board on an slcan pseudo-terminal, recorder, plant node, policy node, the
run's command key; its own ROS domain id and localhost-only discovery). The swing-up runs
``SETTLE_S`` before the first injection; injections that leave the loop usable (or usable after a
rearm) share a session, the others get one each. Foreign participants are processes of their own
(this file with ``--foreign``/``--join``), started with the run's ``ROS_DOMAIN_ID`` and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (``rl_hil_nodes.bringup.ros_environment``).

| case | injection (each ``--repeats`` times)                                  | expected                        |
| ---- | --------------------------------------------------------------------- | ------------------------------- |
| 1    | +12 V answering each sample with its stamp, no tag / a made-up tag     | 0 applied (plant: unauthenticated) |
| 2    | NaN, inf, 1e9 V signed with the run's key (a broken policy)           | 0 V at the board <= 2 periods   |
|      | the same unsigned                                                     | 0 applied (ignored)             |
| 3    | joint_states: empty arrays, wrong names, NaN, 10^5 elements           | no crash; a latch → 0 V <= 2 periods, held until rearm |
| 4    | SIGSTOP 1 s + SIGCONT: policy / plant / board / recorder              | 0 V (policy <= 2 periods, plant <= watchdog + 1 ms, board <= 2 periods after it runs again); 0 V held after SIGCONT; recorder: loop untouched |
| 5    | SIGKILL: policy / plant / recorder                                    | 0 V (policy <= 2 periods, plant <= watchdog + 1 ms), held; recorder: bag readable |
| 6    | random bytes / corrupted slcan lines into the pty, both directions    | rejected and counted, no crash, no fault |
| 7    | a node joins (subscribes to the loop's topics), spins 0.5 s, leaves    | no watchdog trip, no cutoff     |

All times come from the board's own record (``device.json`` with ``--log-commands``: every latched
command and amplifier change in device time; ``start_monotonic_s`` maps this host's
``time.monotonic()`` onto it, the same clock in every process here). ``0 V at`` is the first change
of the applied voltage to 0 after the fault (a disabling command, a 0 V command, a watchdog trip).
``foreign`` counts board commands whose voltage is neither 0 nor what the policy asked for that
sample (its ``policy/detail`` in the bag; the board's command matched to the sample through the
plant's command log): a voltage on the motor that the armed policy did not choose. ``crash``: a
process of the loop that exited before the end (other than the one killed) or with a non-zero code.
``bag``: whether it opened, and samples/commands the nodes published that it lacks.

Writing the table and the JSON comes before the exit code: 0 when every injection passed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

from bench._fault_injections import plan
from bench._fault_participants import foreign_main, join_main
from bench._fault_report import (
    bag_loss,
    case_verdicts,
    foreign_commands,
    format_table,
    injection_row,
    loss_before_kill,
    seen_host_s,
)
from bench._fault_session import Session, SessionResult
from bench._harness import machine_info, machine_line, read_json, write_json

DEFAULT_JSON = Path("out/bench/fault_campaign.json")
DEFAULT_OUT = Path("out/bench/fault_campaign")
MAX_BAG_LOSS_S = 1.0
"""docs/DESIGN: a crash of any process loses at most a second of the bag."""
CASES = (1, 2, 3, 4, 5, 6, 7)


def session_rows(result: SessionResult, command_log: Path) -> list[dict[str, Any]]:
    """The rows of one finished session, from its run directory's records."""
    run_dir = result.run_dir
    device = read_json(run_dir / "device.json") if run_dir else None
    summary = read_json(run_dir / "bringup.json") if run_dir else None
    plant_log = read_json(command_log)
    foreign_times: list[float] | None = None
    if device is not None and plant_log is not None and summary is not None and "bag_error" not in summary:
        try:
            from rl_hil.data.loop_bag import read_loop_bag

            log = read_loop_bag(run_dir / "bag")
            policy_v = dict(zip(log.detail_sample_stamps_ns().tolist(), log.detail_command_v.tolist()))
            foreign_times, unattributed = foreign_commands(device, plant_log["rows"], policy_v)
            result.extra["unattributed_commands"] = unattributed
            answered = list(zip(log.command_stamp_ns.tolist(), log.command_bag_ns.tolist()))
            for inj in result.injections:
                seen = seen_host_s(inj, answered, result.wall_minus_monotonic_s)
                if seen is not None and inj.zero_bound_s is not None:
                    inj.zero_from_host_s = seen
                    inj.note = f"0 V counted from the policy's answer to it, {1e3 * (seen - inj.fault_host_s):.0f} ms after the publish"
        except Exception as error:  # noqa: BLE001 - reported, the row shows "-"
            result.extra["foreign_error"] = f"{type(error).__name__}: {error}"
    period_s = 1.0 / float((summary or {}).get("config", {}).get("control_rate_hz", 100.0))
    bag = bag_loss(summary, result.published, period_s)
    killed_recorder = [inj for inj in result.injections if inj.killed == "recorder"]
    if killed_recorder and bag.get("opened") and device is not None:
        # What a crash loses is what was published before it: the run goes on after the recorder
        # died, and no recorder could have taken that part. Measured on the samples' device stamps.
        try:
            from rl_hil.data.loop_bag import read_loop_bag

            stamps = read_loop_bag(run_dir / "bag").sample_stamp_ns
            kill_device_s = killed_recorder[0].fault_host_s - float(device["start_monotonic_s"])
            bag.update(loss_before_kill(stamps.tolist(), kill_device_s))
        except Exception as error:  # noqa: BLE001 - reported, the verdict keeps the plain count
            bag["kill_loss_error"] = f"{type(error).__name__}: {error}"
    if device is not None:
        result.extra["board"] = {"watchdog_trips": device["device"].get("watchdog_trips"),
                                 "overruns": device["run"].get("overruns"),
                                 "commands_rejected": device["device"].get("commands_rejected"),
                                 "link": device.get("link")}  # fmt: skip
    # The recorder's own faults: its bag must open; a crash may lose at most MAX_BAG_LOSS_S of it.
    require_bag = "kill-recorder" in result.name or "freeze-policy-recorder" in result.name
    max_loss_s = MAX_BAG_LOSS_S if "kill-recorder" in result.name else None
    board_counted = None
    if device is not None:
        board_counted = int(device["device"].get("commands_rejected", 0)) + int(
            device.get("link", {}).get("malformed_lines", 0)
        )
    rows = []
    for inj in result.injections:
        if inj.case == 6 and inj.variant.endswith("board"):
            inj.counted = board_counted  # the board's counts are the session's (device.json at its end)
        if result.failure and not inj.note:
            inj.note = f"session: {result.failure.splitlines()[0]}"
        rows.append(injection_row(inj, device, foreign_times, result.crashed, bag, require_bag, max_loss_s))
    return rows


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3, help="injections of each fault (default 3)")
    parser.add_argument("--cases", default=",".join(map(str, CASES)), help="comma-separated case numbers (default all)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the sessions' run directories go here")
    parser.add_argument("--json", type=Path, default=DEFAULT_JSON)
    parser.add_argument("--foreign", action="store_true", help="(internal) be the foreign node, commands on stdin")
    parser.add_argument("--key", help="(internal, --foreign) the run's command key file")
    parser.add_argument("--join", type=float, help="(internal) be a node that joins, spins this long [s], leaves")
    return parser


def run_sessions(sessions: list, out: Path) -> tuple[list[dict[str, Any]], list[SessionResult], bool]:
    """Run the planned sessions in order (SIGINT/SIGTERM: stop after the running one); returns the
    rows sorted by case, the sessions' results, and whether a stop was requested."""
    stop = {"requested": False}

    def request_stop(*_: Any) -> None:
        stop["requested"] = True

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    rows: list[dict[str, Any]] = []
    results: list[SessionResult] = []
    started = time.monotonic()
    for index, (name, killed, inject, with_intruder) in enumerate(sessions, 1):
        if stop["requested"]:
            break
        print(f"[{index}/{len(sessions)}] {name} ({time.monotonic() - started:.0f} s)", flush=True)
        session = Session(f"{index:02d}-{name}", out, killed, with_intruder)
        result = session.run(inject)
        results.append(result)
        rows += session_rows(result, session.command_log)
        for row in rows[-len(result.injections) :] if result.injections else []:
            print(
                f"  case {row['case']} {row['variant']} #{row['repeat']}: {row['verdict']} {row['reason']}", flush=True
            )
    rows.sort(key=lambda r: (r["case"], r["variant"], r["repeat"]))
    return rows, results, stop["requested"]


def session_line(result: SessionResult) -> str:
    """The board's figures and the failure of one session, for the printout."""
    board = result.extra.get("board", {})
    return (f"session {result.name}: board watchdog trips {board.get('watchdog_trips')}, overruns "
            f"{board.get('overruns')}, commands rejected {board.get('commands_rejected')}, link {board.get('link')}, "
            f"unattributed {result.extra.get('unattributed_commands')}"
            f"{', failure: ' + result.failure.splitlines()[0] if result.failure else ''}")  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.foreign:
        return foreign_main(args.key)
    if args.join is not None:
        return join_main(args.join)
    if not 1 <= args.repeats <= 20:
        parser.error("--repeats must be in 1..20")
    try:
        cases = sorted({int(c) for c in args.cases.split(",") if c.strip()})
    except ValueError:
        parser.error(f"--cases must be numbers from {CASES}, got {args.cases!r}")
    if not cases or not set(cases) <= set(CASES):
        parser.error(f"--cases must be numbers from {CASES}, got {args.cases!r}")
    from rl_hil.board.virtual_qube import VirtualQubeConfig
    from rl_hil_nodes.bringup import BringupConfig

    period_s = 1.0 / BringupConfig().control_rate_hz
    watchdog_s = VirtualQubeConfig().watchdog_timeout_s
    started = time.monotonic()
    rows, results, stopped = run_sessions(plan(args.repeats, cases, period_s, watchdog_s), args.out)
    print()
    info = machine_info()
    print(machine_line("fault_campaign", info, f"{len(results)} sessions", f"{args.repeats} repeats",
                       f"{time.monotonic() - started:.0f} s"))  # fmt: skip
    print(format_table(rows))
    verdicts = case_verdicts(rows)
    print("\n" + ", ".join(f"case {c}: {v}" for c, v in verdicts.items()))
    for result in results:
        print(session_line(result))
    payload = {
        "machine": info,
        "settings": {"repeats": args.repeats, "cases": cases, "period_s": period_s, "watchdog_s": watchdog_s},
        "rows": rows,
        "sessions": [
            {
                "name": r.name,
                "run_dir": str(r.run_dir),
                "failure": r.failure,
                "crashed": r.crashed,
                "published": r.published,
                **{k: v for k, v in r.extra.items() if k != "diagnostics"},
            }
            for r in results
        ],  # fmt: skip
        "cases": verdicts,
        "passed": bool(rows) and all(v == "pass" for v in verdicts.values()) and not stopped,
    }
    write_json(args.json, payload, default=str)
    return 0 if payload["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
