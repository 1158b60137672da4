"""The commands that read loop bags: ``rl-hil dataset``, ``identify``, ``replay`` and ``recover``."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from rl_hil.cli.arguments import add_bags, add_checkpoint, add_out, add_policy, fail

RAN_POLICY = "the exported policy that ran"


def add_dataset_arguments(parser: argparse.ArgumentParser) -> None:
    add_bags(parser)
    add_policy(parser, RAN_POLICY, required=True)
    add_out(parser, "dataset.json (the summary) and transitions.npz (without --out: the table only)")


def run_dataset(args: argparse.Namespace) -> int:
    """``rl-hil dataset``: summary table of the transitions in the bags; the JSON and .npz under --out."""
    from rl_hil.data.dataset import build_dataset
    from rl_hil.data.summary import format_summary, summarize, write_json
    from rl_hil.data.transitions import DatasetError

    try:
        dataset, report = build_dataset(args.bags, args.policy)
    except DatasetError as error:
        return fail("dataset", error)
    summary = summarize(dataset, report)
    print(format_summary(summary))
    if args.out:
        print(f"dataset: {dataset.save(args.out / 'transitions.npz')}")
        print(f"summary: {write_json(args.out / 'dataset.json', summary)}")
    return 0


def add_identify_arguments(parser: argparse.ArgumentParser) -> None:
    add_bags(parser)
    add_policy(parser, RAN_POLICY, required=True)
    add_out(parser, "identification.json: the fitted values and every candidate fit (without --out: the table only)")
    parser.add_argument("--horizon-steps", type=int, default=20, help="samples predicted from each window's start")
    parser.add_argument("--max-windows", type=int, default=600, help="windows of the final fit")
    parser.add_argument(
        "--delay-steps", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="whole-period delays to screen"
    )


def run_identify(args: argparse.Namespace) -> int:
    """``rl-hil identify``: fit the QUBE's parameters, friction, dead zone and delay to the bags' samples."""
    from rl_hil.config.checks import ConfigError
    from rl_hil.data.dataset import build_dataset
    from rl_hil.data.summary import write_json
    from rl_hil.data.transitions import DatasetError
    from rl_hil.sim2real.identification import (
        IdentificationError,
        IdentificationOptions,
        format_identification,
        identify_dataset,
    )

    try:
        options = IdentificationOptions(
            horizon_steps=args.horizon_steps,
            max_windows=args.max_windows,
            screening_windows=min(IdentificationOptions.screening_windows, args.max_windows),
            search_windows=min(IdentificationOptions.search_windows, args.max_windows),
            delay_steps=tuple(args.delay_steps),
        )
        dataset, report = build_dataset(args.bags, args.policy)
        result = identify_dataset(dataset, options)
    except (ConfigError, DatasetError, IdentificationError) as error:
        return fail("identify", error)
    print(format_identification(result))
    if args.out:
        payload = {**result.as_dict(), "bags": [str(b) for b in args.bags], "dropped": report.as_dict()}
        path = write_json(args.out / "identification.json", payload)
        print(f"identification: {path} (its 'env_config' simulates the identified rig: train or validate on it)")
    return 0


def add_replay_arguments(parser: argparse.ArgumentParser) -> None:
    add_bags(parser)
    add_policy(parser, "the candidate export; required offline")
    add_checkpoint(parser, "a training checkpoint whose critic scores both actions")
    add_out(parser, "replay.json and replay.png", default=Path("out/replay"))
    parser.add_argument("--live", action="store_true", help="play the bags into ROS (rl_hil_nodes.replay_live)")
    parser.add_argument("--speed", type=float, help="--live playback speed (default 1; 2 = twice as fast, 0 = at once)")


def run_replay(args: argparse.Namespace) -> int:
    """``rl-hil replay``: offline (table, replay.json, replay.png under --out) or ``--live``."""
    if args.live:
        return run_replay_live(args.bags, args.speed)
    if args.speed is not None:
        return fail("replay", "--speed applies to --live only")
    if args.policy is None:
        return fail("replay", "--policy EXPORT is required (the candidate to replay), unless --live")
    from rl_hil.data.transitions import DatasetError
    from rl_hil.sim2real.replay import ReplayError, format_replay_summary, replay

    try:
        report = replay(args.bags, args.policy, checkpoint=args.checkpoint)
    except (DatasetError, ReplayError) as error:
        return fail("replay", error)
    print(format_replay_summary(report.summary()))
    json_path, png_path = report.write(args.out)
    print(f"report: {json_path}  plot: {png_path}")
    return 0


def run_replay_live(bags: Sequence[Path], speed: float | None) -> int:
    """Play the bags into a ROS graph (``rl_hil_nodes.replay_live``, which imports rclpy; this
    package never does) in a process whose discovery stays on this host, in the caller's domain."""
    import subprocess

    speed = 1.0 if speed is None else speed
    if not (math.isfinite(speed) and speed >= 0):
        return fail("replay", f"--speed must be finite and >= 0 (0 = as fast as possible), got {speed}")
    missing = [str(bag) for bag in bags if not (Path(bag) / "metadata.yaml").is_file()]
    if missing:
        return fail("replay", f"not rosbag2 bags (no metadata.yaml): {', '.join(missing)}")
    env = dict(os.environ)
    if not env.get("ROS_DOMAIN_ID"):
        return fail(
            "replay --live",
            "set ROS_DOMAIN_ID to a domain of your own (the replayed topics must not reach a running loop)",
        )
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    argv = [sys.executable, "-m", "rl_hil_nodes.replay_live", *(str(bag) for bag in bags), "--speed", repr(speed)]
    return subprocess.run(argv, env=env, check=False).returncode


def add_recover_arguments(parser: argparse.ArgumentParser) -> None:
    add_bags(parser, "rosbag2 bag directories whose recorder died")


def run_recover(args: argparse.Namespace) -> int:
    """``rl-hil recover BAG...``: the open split a dead recorder left becomes an indexed, listed split."""
    from rl_hil.bag import BagError, recover

    status = 0
    for bag in args.bags:
        try:
            print(recover(bag).format())
        except BagError as error:
            status = fail("recover", error)
    return status
