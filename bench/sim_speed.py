"""Simulation speed of the QUBE swing-up env on this machine.

    python bench/sim_speed.py [--seconds S] [--repeats R] [--batch N] [--json PATH]

Rows (each repeated ``--repeats`` times for ``--seconds`` wall seconds, after a short warm-up):

| row                 | what is timed                                                             |
| ------------------- | ------------------------------------------------------------------------- |
| env (class)         | ``QubeSwingUpEnv.step`` with a pre-generated seeded action pattern, reset at truncation |
| env (gym.make)      | the same through ``gymnasium.make("rl_hil/QubeSwingUp-v0")`` and its default wrappers |
| integrate() scalar  | bare ``rl_hil.plants.qube.integrate`` per control period (10 RK4 substeps), reference |
| vector N=...        | ``QubeSwingUpVectorEnv(N).step`` (same-step autoreset), env-steps = N × steps |

Every loop is bounded both in wall time (``--seconds``) and in step count (``--max-steps``).

Real-time factor (RTF) = steps/s × Ts (Ts from the env config, 0.01 s): "total" uses env-steps/s
(simulated seconds per wall second summed over the batch), "per env" uses batch steps/s (how
many times faster than real time each env of the batch runs). For one env both are the same.

Targets (checked on the median of the repeats): env (class) ≥ 10,000 control steps/s and
vector N=1024 ≥ 200,000 env-steps/s. Everything is printed and the JSON written first; the exit
code is 1 if a target fails, 0 otherwise.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

import gymnasium as gym
import numpy as np

import rl_hil.envs  # noqa: F401  (registers rl_hil/QubeSwingUp-v0)
from bench._harness import (
    Run,
    machine_info,
    machine_line,
    positive_float,
    positive_int,
    timed_loop,
    utc_now,
    verdict_word,
    write_json,
)
from rl_hil.envs.qube import QubeEnvConfig, QubeSwingUpEnv, QubeSwingUpVectorEnv
from rl_hil.plants.qube import integrate

ENV_ID = "rl_hil/QubeSwingUp-v0"
DEFAULT_JSON = Path("out/bench/sim_speed.json")
SINGLE_TARGET_STEPS_S = 10_000.0
BATCH_TARGET_N = 1024
BATCH_TARGET_ENV_STEPS_S = 200_000.0
PATTERN_LEN = 4096
"""Length of the pre-generated single-env action pattern (cycled)."""
VECTOR_PATTERN_LEN = 64
"""Batched action rows pre-generated for the vector env (cycled)."""
WARMUP_S = 0.2


# --------------------------------------------------------------------------------------------
# Timing core


@dataclass
class Row:
    name: str
    num_envs: int
    sample_time_s: float
    runs: list[Run] = field(default_factory=list)
    note: str = ""

    @property
    def step_rates(self) -> list[float]:
        """Batch (control) steps per second of each repeat."""
        return [r.rate for r in self.runs]

    @property
    def median(self) -> float:
        return statistics.median(self.step_rates)

    @property
    def best(self) -> float:
        return max(self.step_rates)

    @property
    def env_median(self) -> float:
        return self.median * self.num_envs

    @property
    def env_best(self) -> float:
        return self.best * self.num_envs

    @property
    def rtf_total(self) -> float:
        return self.env_median * self.sample_time_s

    @property
    def rtf_per_env(self) -> float:
        return self.median * self.sample_time_s

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "num_envs": self.num_envs,
            "sample_time_s": self.sample_time_s,
            "note": self.note,
            "repeats": [
                {
                    "steps": r.steps,
                    "seconds": r.seconds,
                    "steps_per_s": r.rate,
                    "env_steps_per_s": r.rate * self.num_envs,
                }
                for r in self.runs
            ],
            "steps_per_s_median": self.median,
            "steps_per_s_best": self.best,
            "env_steps_per_s_median": self.env_median,
            "env_steps_per_s_best": self.env_best,
            "real_time_factor_total_median": self.rtf_total,
            "real_time_factor_total_best": self.env_best * self.sample_time_s,
            "real_time_factor_per_env_median": self.rtf_per_env,
            "real_time_factor_per_env_best": self.best * self.sample_time_s,
        }


def measure(
    name: str,
    num_envs: int,
    sample_time_s: float,
    step: Callable[[int], None],
    *,
    seconds: float,
    repeats: int,
    max_steps: int,
    check_every: int,
    note: str = "",
) -> Row:
    """Warm up, then time ``repeats`` bounded loops of ``step``."""
    timed_loop(step, min(WARMUP_S, seconds), max_steps, check_every)
    row = Row(name=name, num_envs=num_envs, sample_time_s=sample_time_s, note=note)
    for _ in range(repeats):
        row.runs.append(timed_loop(step, seconds, max_steps, check_every))
    return row


# --------------------------------------------------------------------------------------------
# What is timed


def action_pattern(seed: int, shape: tuple[int, ...]) -> np.ndarray:
    """Seeded uniform actions in [−1, 1], float32 (the env's action dtype)."""
    return np.random.default_rng(seed).uniform(-1.0, 1.0, size=shape).astype(np.float32)


def single_env_stepper(env: gym.Env, seed: int) -> Callable[[int], None]:
    """step(i): one env.step with pattern action i, resetting when the episode ends."""
    actions = list(action_pattern(seed, (PATTERN_LEN, 1)))  # pre-split rows, shape (1,) each
    env.reset(seed=seed)
    n = len(actions)

    def step(i: int) -> None:
        _, _, terminated, truncated, _ = env.step(actions[i % n])
        if terminated or truncated:
            env.reset()

    return step


def integrate_stepper(config: QubeEnvConfig, seed: int) -> Callable[[int], None]:
    """step(i): one bare integrate() over Ts, state restarted hanging every episode_steps."""
    params = config.parameters
    k = params.constants()
    volts = [float(v) for v in action_pattern(seed, (PATTERN_LEN,)) * params.voltage_limit_v]
    n = len(volts)
    ts, substeps, episode = config.sample_time_s, config.substeps, config.episode_steps
    start = (0.0, config.initial_alpha_rad, 0.0, 0.0)
    box = [start]

    def step(i: int) -> None:
        box[0] = integrate(box[0], volts[i % n], ts, substeps, k)
        if (i + 1) % episode == 0:
            box[0] = start

    return step


def vector_env_stepper(env: QubeSwingUpVectorEnv, seed: int) -> Callable[[int], None]:
    """step(i): one batched step with pattern row i (autoreset is the env's own)."""
    actions = action_pattern(seed, (VECTOR_PATTERN_LEN, env.num_envs, 1))
    env.reset(seed=seed)

    def step(i: int) -> None:
        env.step(actions[i % VECTOR_PATTERN_LEN])

    return step


def wrapper_chain(env: gym.Env) -> str:
    names = []
    while isinstance(env, gym.Wrapper):
        names.append(type(env).__name__)
        env = env.env
    names.append(type(env).__name__)
    return " > ".join(names)


def run_all(seconds: float, repeats: int, batches: Sequence[int], max_steps: int, seed: int) -> list[Row]:
    config = QubeEnvConfig()
    ts = config.sample_time_s
    common = dict(seconds=seconds, repeats=repeats, max_steps=max_steps)
    rows = []

    env = QubeSwingUpEnv(config)
    rows.append(measure("env (class)", 1, ts, single_env_stepper(env, seed), check_every=16, **common))
    env.close()

    made = gym.make(ENV_ID)
    rows.append(
        measure(
            "env (gym.make)", 1, ts, single_env_stepper(made, seed), check_every=16, note=wrapper_chain(made), **common
        )
    )
    made.close()

    rows.append(
        measure(
            "integrate() scalar",
            1,
            ts,
            integrate_stepper(config, seed),
            check_every=16,
            note=f"{config.substeps} RK4 substeps, no env overhead",
            **common,
        )
    )

    for n in batches:
        venv = QubeSwingUpVectorEnv(n, config)
        rows.append(measure(f"vector N={n}", n, ts, vector_env_stepper(venv, seed), check_every=1, **common))
        venv.close()
    return rows


# --------------------------------------------------------------------------------------------
# Targets, report


@dataclass
class Target:
    name: str
    row: str
    metric: str
    threshold: float
    value: float | None

    @property
    def passed(self) -> bool:
        return self.value is not None and self.value >= self.threshold


def check_targets(rows: Sequence[Row]) -> list[Target]:
    by_name = {r.name: r for r in rows}
    single = by_name.get("env (class)")
    batch = by_name.get(f"vector N={BATCH_TARGET_N}")
    return [
        Target(
            "single env control steps/s",
            "env (class)",
            "steps_per_s_median",
            SINGLE_TARGET_STEPS_S,
            single.median if single else None,
        ),
        Target(
            f"batch {BATCH_TARGET_N} env-steps/s",
            f"vector N={BATCH_TARGET_N}",
            "env_steps_per_s_median",
            BATCH_TARGET_ENV_STEPS_S,
            batch.env_median if batch else None,
        ),
    ]


def sim_machine_info() -> dict[str, Any]:
    """The harness's machine info with the versions of the simulation's libraries."""
    return machine_info(numpy=np.__version__, gymnasium=gym.__version__)


def _fmt(x: float, digits: int = 0) -> str:
    return f"{x:,.{digits}f}"


def format_table(rows: Sequence[Row]) -> str:
    header = [
        "row",
        "N",
        "runs",
        "steps/s med",
        "steps/s best",
        "env-steps/s med",
        "env-steps/s best",
        "RTF total",
        "RTF per env",
    ]
    body = [
        [
            r.name,
            str(r.num_envs),
            str(len(r.runs)),
            _fmt(r.median),
            _fmt(r.best),
            _fmt(r.env_median),
            _fmt(r.env_best),
            _fmt(r.rtf_total, 1),
            _fmt(r.rtf_per_env, 1),
        ]
        for r in rows
    ]
    widths = [max(len(line[c]) for line in [header, *body]) for c in range(len(header))]

    def line(cells: list[str]) -> str:
        first = cells[0].ljust(widths[0])
        rest = [cell.rjust(w) for cell, w in zip(cells[1:], widths[1:], strict=True)]
        return "  ".join([first, *rest])

    out = [line(header), "  ".join("-" * w for w in widths)]
    out += [line(b) for b in body]
    notes = [f"  {r.name}: {r.note}" for r in rows if r.note]
    if notes:
        out += ["", "notes:", *notes]
    return "\n".join(out)


def format_targets(targets: Sequence[Target]) -> str:
    out = []
    for t in targets:
        value = "missing" if t.value is None else _fmt(t.value)
        out.append(f"{verdict_word(t.passed)}  {t.name}: {value} (median) >= {_fmt(t.threshold)}")
    return "\n".join(out)


def build_report(rows: Sequence[Row], targets: Sequence[Target], settings: dict[str, Any]) -> dict[str, Any]:
    return {
        "benchmark": "rl_hil sim_speed",
        "time_utc": utc_now(),
        "machine": sim_machine_info(),
        "settings": settings,
        "rows": [r.to_json() for r in rows],
        "targets": [{**asdict(t), "passed": t.passed} for t in targets],
        "passed": all(t.passed for t in targets),
    }


# --------------------------------------------------------------------------------------------
# Command


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="QUBE swing-up simulation speed (single env, plant, vector env).")
    p.add_argument("--seconds", type=positive_float, default=1.0, help="wall seconds per repeat (default 1)")
    p.add_argument("--repeats", type=positive_int, default=3, help="repeats per row (default 3)")
    p.add_argument("--batch", type=positive_int, default=1024, help="extra vector batch size (default 1024)")
    p.add_argument("--max-steps", type=positive_int, default=10_000_000, help="step cap per repeat (default 1e7)")
    p.add_argument("--seed", type=int, default=0, help="seed of the action pattern and resets (default 0)")
    p.add_argument("--json", type=Path, default=DEFAULT_JSON, help=f"JSON output (default {DEFAULT_JSON})")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    batches = sorted({1, 64, BATCH_TARGET_N, args.batch})
    settings = {
        "seconds_per_repeat": args.seconds,
        "repeats": args.repeats,
        "batches": batches,
        "max_steps_per_repeat": args.max_steps,
        "seed": args.seed,
        "warmup_s": min(WARMUP_S, args.seconds),
    }
    print(machine_line("sim_speed", sim_machine_info(), versions=("numpy", "gymnasium")))
    print(f"{args.repeats} repeats x {args.seconds:g} s per row, batches {batches}, Ts from QubeEnvConfig\n")

    rows = run_all(args.seconds, args.repeats, batches, args.max_steps, args.seed)
    targets = check_targets(rows)
    print(format_table(rows))
    print()
    print(format_targets(targets))

    report = build_report(rows, targets, settings)
    print()
    write_json(args.json, report)
    return 0 if report["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
