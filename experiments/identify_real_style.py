"""Plant identification on the virtual real-style board: does ``rl-hil identify`` find the board it logged?

    python experiments/identify_real_style.py [--delays-ms 20 15] [--episodes 6] [--episode-s 10]
                                        [--exploration-std-v 1.0] [--seed 3] [--json PATH]

Per transport delay: the shipped swing-up policy runs on the real-style board (courseware plant,
2 mN·m arm Coulomb friction, 0.3 V dead zone, 0.5-count encoder noise, the delay) in lockstep with
exploration noise on its voltage, recorded to a bag as the recorder would; the transitions are
rebuilt (:func:`rl_hil.data.dataset.build_dataset`) and :func:`rl_hil.sim2real.identification.identify_dataset`
runs with its defaults — what ``rl-hil identify BAG --policy EXPORT`` does. The table compares each
fitted value, and each lumped coefficient of the equations of motion per gravity torque (what the
dynamics determine), with the board's. Prints the table and the wall time; writes JSON.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

from bench._harness import REPO, machine_info, machine_line, write_json
from rl_hil.board.virtual_qube import RealStyleConfig, VirtualQubeConfig
from rl_hil.data.dataset import build_dataset
from rl_hil.loop.lockstep import LockstepConfig, run_episodes
from rl_hil.plants.qube import profile
from rl_hil.sim2real.identification import identify_dataset

POLICY = REPO / "models" / "ddpg_qube" / "policy.npz"


def per_gravity(params) -> dict[str, float]:
    k = params.constants()
    return {name: getattr(k, name) / k.gravity_torque for name in k._fields if name != "gravity_torque"}


def run_one(delay_s: float, args: argparse.Namespace, workdir: Path) -> dict:
    real_style = RealStyleConfig(enabled=True, transport_delay_s=delay_s)
    bag = workdir / f"real_style_{round(delay_s * 1e3)}ms"
    config = LockstepConfig(
        policy_file=str(POLICY),
        exploration_std_v=args.exploration_std_v,
        device=VirtualQubeConfig(real_style=real_style),
    )
    run_episodes(config, args.episodes, args.episode_s, args.seed, bag)
    dataset, _ = build_dataset([bag], POLICY)
    result = identify_dataset(dataset)
    board = profile(real_style.profile)
    truth = {
        "coulomb_friction_nm": real_style.coulomb_friction_nm,
        "dead_zone_v": real_style.dead_zone_v,
        "transport_delay_s": real_style.transport_delay_s,
    }
    fitted = {name: getattr(result, name) for name in truth}
    fitted_k, board_k = per_gravity(result.params), per_gravity(board)
    return {
        "delay_s": delay_s,
        "logged_s": len(dataset) * dataset.sample_time_s,
        "fitted": fitted,
        "board": truth,
        "constants_error_percent": {n: 100.0 * (fitted_k[n] / board_k[n] - 1.0) for n in board_k},
        "identification": result.as_dict(),
    }


def format_table(rows: list[dict]) -> str:
    lines = []
    for row in rows:
        ident = row["identification"]
        lines.append(
            f"\nboard delay {row['delay_s'] * 1e3:.0f} ms, {row['logged_s']:.0f} s logged: residual "
            f"{ident['rms_counts']:.2f} counts rms, {ident['wall_s']:.0f} s"
        )
        lines.append(f"  {'quantity':28s} {'fitted':>10s} {'board':>10s}")
        for name, value in row["fitted"].items():
            lines.append(f"  {name:28s} {value:10.4g} {row['board'][name]:10.4g}")
        for name, error in row["constants_error_percent"].items():
            lines.append(f"  {name + ' / gravity':28s} {error:+9.2f} %")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--delays-ms", type=float, nargs="+", default=[20.0, 15.0])
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--episode-s", type=float, default=10.0)
    parser.add_argument("--exploration-std-v", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--json", type=Path, default=Path("out/bench_identify_real_style.json"))
    args = parser.parse_args(argv)
    info = machine_info()
    print(machine_line("identify_real_style", info))
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="identify_") as tmp:
        rows = [run_one(delay / 1e3, args, Path(tmp)) for delay in args.delays_ms]
    print(format_table(rows))
    wall = time.perf_counter() - started
    print(f"\nwall time {wall:.0f} s")
    write_json(
        args.json, {"machine": info, "rows": rows, "wall_s": wall, "options": vars(args) | {"json": str(args.json)}}
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
