"""``rl-hil``: train, validate, deploy, log and fine-tune a controller of the QUBE, one verb each.

    rl-hil bringup [--policy EXPORT] [--duration S] [--out DIR] [--expect-upright]
                                                the ROS 2 loop on the virtual QUBE: bags, bringup.json, figure
    rl-hil check-board CONFIG [--out DIR]     a real board's first run: signs and zero by hand, then ±1 V
                                                pulses with every cutoff armed: check_board.json
    rl-hil train CONFIG.yaml [--out DIR] [--resume CHECKPOINT]
                                                train an agent: checkpoints, episode log, figure, export
    rl-hil sweep CONFIG.yaml --seeds 0-4 [--set KEY=V1,V2 ...] [--out DIR] [--address ADDR] [--workers N]
                                                the runs of a config over seeds and option values on Ray:
                                                sweep.json/.csv, the best agent with its config in DIR/best
    rl-hil validate TARGET [--out DIR]          a checkpoint/export next to its classical baseline, or a
                                                baseline alone: motor-lqt, qube-lqr, qube-swingup
    rl-hil export CHECKPOINT [--out DIR]        DIR/policy.npz, the numpy policy the policy node runs
    rl-hil dataset BAG... --policy EXPORT [--out DIR]
                                                transitions rebuilt from loop bags: dataset.json, transitions.npz
    rl-hil identify BAG... --policy EXPORT [--out DIR]
                                                the plant, friction, dead zone and delay fitted to logged runs
    rl-hil replay BAG... --policy EXPORT [--checkpoint C] [--out DIR] [--live]
                                                a candidate policy replayed on logged runs: replay.json, .png
    rl-hil finetune CHECKPOINT BAG... [--out DIR] [--method identified-sim|td3bc]
                                                identify the rig from logged runs, retrain in its simulation: checkpoint, export, report
    rl-hil recover BAG...                       make a bag whose recorder died readable again, in place

The same names mean the same things in every command: --out DIR (everything a command writes goes
under it), --policy EXPORT.npz, --checkpoint CHECKPOINT.pt, --seed N, --profile tutorial|courseware.
``rl-hil VERB --help`` says what each writes, with an example.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from rl_hil.cli import bringup, check_board, finetune, logs, sweep, training, validate


@dataclass(frozen=True)
class Command:
    """One verb: its line in ``rl-hil --help``, the example its ``--help`` ends with, the function
    that adds its arguments to its parser (None: the rest of the command line goes to ``run``
    unparsed, for a command that parses its own), and the function that runs it (exit status)."""

    summary: str
    example: str
    add_arguments: Callable[[argparse.ArgumentParser], None] | None
    run: Callable[[Any], int]


COMMANDS: dict[str, Command] = {
    "bringup": Command(
        "main job: virtual QUBE, plant node, policy node and recorder as processes (ROS 2), bag and figure",
        "rl-hil bringup --duration 20 --out out/bringup --expect-upright",
        None,
        bringup.run,
    ),
    "check-board": Command(
        "the first run of a real board: encoders by hand, then ±1 V pulses with every cutoff armed; check_board.json",
        "rl-hil check-board config/bringup_quanser.yaml --out out/check_board",
        check_board.add_arguments,
        check_board.run,
    ),
    "train": Command(
        "train an agent from a YAML config (the toolbox's train)",
        "rl-hil train config/train/ddpg_qube.yaml --out out/ddpg_qube",
        training.add_train_arguments,
        training.run_train,
    ),
    "sweep": Command(
        "train a config over seeds and option values on Ray (local, or a cluster); one table, the best agent kept",
        "rl-hil sweep config/train/ddpg_qube.yaml --seeds 0-2 --set agent_options.MiniBatchSize=64,128 --out out/sweep",
        sweep.add_arguments,
        sweep.run,
    ),
    "validate": Command(
        "validate a checkpoint/export next to the classical baseline, or run a baseline alone",
        "rl-hil validate models/ddpg_qube/policy.npz --out out/validate\n  rl-hil validate qube-swingup --profile tutorial",
        validate.add_arguments,
        validate.run,
    ),
    "export": Command(
        "write the self-contained numpy policy of a checkpoint (DIR/policy.npz)",
        "rl-hil export out/ddpg_qube/agent.pt --out out/deploy",
        training.add_export_arguments,
        training.run_export,
    ),
    "dataset": Command(
        "transitions rebuilt from loop bags with the policy's training code",
        "rl-hil dataset out/bringup/run-*/bag --policy models/ddpg_qube/policy.npz --out out/dataset",
        logs.add_dataset_arguments,
        logs.run_dataset,
    ),
    "identify": Command(
        "fit the plant, friction, dead zone and delay to logged loop bags",
        "rl-hil identify out/bringup/run-*/bag --policy models/ddpg_qube/policy.npz --out out/identify",
        logs.add_identify_arguments,
        logs.run_identify,
    ),
    "replay": Command(
        "replay a candidate policy on logged runs (offline, or --live into ROS)",
        "rl-hil replay out/bringup/run-*/bag --policy out/finetune/policy.npz --out out/replay",
        logs.add_replay_arguments,
        logs.run_replay,
    ),
    "finetune": Command(
        "fine-tune a checkpoint from logged loop bags: identify the rig from them and retrain in its simulation "
        "(default), or offline TD3+BC",
        "rl-hil finetune models/ppo_qube/agent.pt out/bringup/run-*/bag --out out/finetune",
        finetune.add_arguments,
        finetune.run,
    ),
    "recover": Command(
        "rebuild an indexed, listed split from the open split a killed recorder left (like ros2 bag reindex); "
        "refuses a bag still being recorded",
        "rl-hil recover out/bringup/run-*/bag",
        logs.add_recover_arguments,
        logs.run_recover,
    ),
}


WORKFLOW = (
    "rl-hil train config/train/ddpg_qube.yaml --out out/ddpg_qube\n"
    "  rl-hil validate out/ddpg_qube/agent.pt --out out/ddpg_qube/validate\n"
    "  rl-hil bringup --policy out/ddpg_qube/policy.npz --out out/bringup"
)
"""The example of ``rl-hil --help``: train, validate, deploy in the ROS 2 loop."""


def _example(text: str) -> str:
    return f"example:\n  {text}"


def build_parser() -> argparse.ArgumentParser:
    """The parser of every verb in :data:`COMMANDS` (a verb that parses its own arguments is listed
    with its summary only)."""
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(
        prog="rl-hil", description=__doc__, epilog=_example(WORKFLOW), formatter_class=formatter
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="VERB")
    for verb, command in COMMANDS.items():
        if command.add_arguments is None:
            own = sub.add_parser(verb, help=command.summary, add_help=False)
            own.add_argument("arguments", nargs=argparse.REMAINDER, help=f"see rl-hil {verb} --help")
            continue
        verb_parser = sub.add_parser(
            verb,
            help=command.summary,
            description=command.summary,
            epilog=_example(command.example),
            formatter_class=formatter,
        )
        command.add_arguments(verb_parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = COMMANDS.get(argv[0]) if argv else None
    if command is not None and command.add_arguments is None:
        return command.run(argv[1:])
    args = build_parser().parse_args(argv)
    return COMMANDS[args.command].run(args)
