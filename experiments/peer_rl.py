"""Peer comparison on the QUBE swing-up env: our DDPG and TD3 against stable-baselines3's DDPG, TD3, SAC.

    python experiments/peer_rl.py [--budget N] [--seeds S ...] [--agents A ...] [--eval-every N]
                            [--sb3-denormals kept|flushed|both] [--throughput-only] [--config YAML] [--json PATH]

Every agent trains for ``--budget`` env steps (default 300,000) with one update per env step, from
the same seeds, one run at a time, each in a fresh subprocess (so one run's process-wide torch state
— threads, the flush-denormal flag — never leaks into the next), with ``torch.set_num_threads(1)``.

| agent       | what runs                                                                       |
| ----------- | ------------------------------------------------------------------------------- |
| ours-ddpg   | ``make_agent("ddpg", …)`` with ``config/train/ddpg_qube.yaml`` as it is          |
| ours-td3    | ``make_agent("td3", …)``: the same ``agent_options`` minus ``NoiseOptions``, so  |
|             | ExplorationModel, TargetPolicySmoothModel, PolicyUpdateFrequency and             |
|             | TargetUpdateFrequency keep TD3's defaults; both critics are the DDPG critic      |
| sb3-ddpg    | ``stable_baselines3.DDPG`` with OrnsteinUhlenbeckActionNoise(theta =             |
|             | MeanAttractionConstant, sigma = StandardDeviation, dt = SampleTime): its law is  |
|             | ours, x += θ(μ − x)·dt + σ·√dt·N(0, 1), without our σ decay                       |
| sb3-td3     | ``stable_baselines3.TD3`` with NormalActionNoise(σ of our TD3 ExplorationModel), |
|             | policy_delay = PolicyUpdateFrequency, target_policy_noise and target_noise_clip  |
|             | = TargetPolicySmoothModel's σ and limit                                          |
| sb3-sac     | ``stable_baselines3.SAC`` with its defaults apart from the shared settings       |

Every number is read from the config at run time (it is still being tuned). Shared settings, ours →
SB3: MiniBatchSize → batch_size, DiscountFactor → gamma, TargetSmoothFactor → tau,
ExperienceBufferLength → buffer_size, NumStepsToLookAhead → n_steps, train_freq = gradient_steps = 1,
learning_starts = max(MiniBatchSize, warmup_steps) (ours update once the buffer holds one batch),
the env's own seeds (episode k resets with seed + k in both, through :class:`EpisodeSeeds` for SB3),
model seed = our agent seed. SB3 has one ``learning_rate`` for actor and critic: it gets the
*critic's* LearnRate.

Networks. ``pi`` = the fc sizes of our actor (SB3 adds the output layer and tanh as we do). Our
critic is Q = common(obs_path(s) + action_path(a)) → fc(1); SB3's is one MLP on concat(s, a). We
map it to ``qf = [width] × depth`` with depth = fc layers on the longest input route (max(fc in
obs_path, fc in action_path) + fc in common_path) and width = the widest fc of the critic: for the
tutorial's critic (obs fc100-fc100, action fc100, common fc100) that is qf = [100, 100, 100]. SB3 uses
one activation for actor and critics: the actor's.

Measures per (agent, seed): env steps and training wall time until the greedy policy succeeds from
every one of the periodic evaluation starts (evaluated every ``--eval-every`` env steps), the final
success rate over all starts of validation's "randomized starts" scenario, and learning throughput =
env steps/s from the first update to the end (evaluation excluded). Evaluation runs
``rl_hil.evaluation.response.simulate`` with greedy actions on the "randomized starts" env config and seeds of
``rl_hil.evaluation.compare`` (the first three during training), scored by validation's success rule
(held upright to the end, |θ| < 150°, upright within 5 s). Evaluation time is excluded from every
wall time and throughput.

Denormals: our trainer sets ``torch.set_flush_denormal(True)`` while it trains (subnormals made training 7×
slower here). SB3 runs as it ships ("kept") and with the flag set ("flushed"), as two rows. SB3 is
credited with the better of its two rows in each target.

Targets (computed from the rows): (1) sample efficiency — the best of our agents reaches success in
no more env steps (median over seeds, "not reached" = ∞) than the best SB3 agent; (2) throughput —
that same agent of ours runs at ≥ 3× the learning throughput of that best SB3 agent. "Best" ranks
by median steps to success, then mean final success rate, then throughput, so with
``--throughput-only`` (no evaluation, default budget 3000 steps) it is the fastest, and target (1)
is not evaluated. Short runs never reach the late-training phase where denormals appear.

Compute floor (``gemm_floor``, printed after the targets): the matrix products of one learning step
of ours, replayed alone, plus the bare env step. No float32 one-thread implementation doing these
updates (SB3 runs the same products) can learn faster than its inverse, so it tells how far from
the limit each side is, and whether a throughput ratio is reachable at all.

Settings that cannot be equal are listed at run time (``notes`` in the printout and the JSON).
The JSON is written before the exit code: 1 if an evaluated target fails, 0 otherwise (also when
the agents chosen leave nothing to compare).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

import gymnasium as gym
import numpy as np

import rl_hil.envs  # noqa: F401  (registers rl_hil/QubeSwingUp-v0)
from bench._harness import REPO, machine_info, machine_line, positive_int, utc_now, write_json
from experiments._peer_runs import EVAL_SCENARIO, PERIODIC_STARTS, SB3_VARIANTS, RunSpec, gemm_floor, run_agent
from experiments._peer_settings import derive_settings

DEFAULT_CONFIG = REPO / "config/train/ddpg_qube.yaml"
DEFAULT_JSON = Path("out/bench_peer_rl.json")
AGENTS = ("ours-ddpg", "ours-td3", "sb3-ddpg", "sb3-td3", "sb3-sac")
DEFAULT_BUDGET = 300_000
THROUGHPUT_ONLY_BUDGET = 3_000
DEFAULT_EVAL_EVERY = 10_000
THROUGHPUT_RATIO_TARGET = 3.0


def run_in_subprocess(spec: RunSpec) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="peer_rl_") as tmp:
        out = Path(tmp) / "result.json"
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(dataclasses.asdict(spec))]
        subprocess.run([*cmd, "--worker-out", str(out)], check=True)
        return json.loads(out.read_text())


def run_specs(args: argparse.Namespace, budget: int, eval_every: int) -> list[RunSpec]:
    specs = []
    for seed in args.seeds:
        for agent in args.agents:
            kinds = ("kept", "flushed") if args.sb3_denormals == "both" else (args.sb3_denormals,)
            variants = ["as shipped"] if agent.startswith("ours-") else [SB3_VARIANTS[k] for k in kinds]
            specs += [RunSpec(agent, seed, v, budget, eval_every, str(args.config)) for v in variants]
    return specs


# --------------------------------------------------------------------------------------------
# Summary and targets


def _median(values: Sequence[float]) -> float:
    return float(statistics.median(values)) if values else math.nan


@dataclass
class AgentSummary:
    agent: str
    variant: str
    steps_to_success: float
    """Median over seeds; ∞ where a seed did not reach success (or was not evaluated)."""
    wall_to_success_s: float
    final_success_rate: float | None
    throughput_steps_s: float

    @property
    def rank_key(self) -> tuple[float, float, float]:
        return (self.steps_to_success, -(self.final_success_rate or 0.0), -self.throughput_steps_s)


def summarize(rows: Sequence[dict[str, Any]]) -> list[AgentSummary]:
    """One summary per (agent, variant), medians over seeds."""
    out = []
    keys = dict.fromkeys((r["agent"], r["variant"]) for r in rows)
    for agent, variant in keys:
        mine = [r for r in rows if r["agent"] == agent and r["variant"] == variant]
        steps = [math.inf if r["steps_to_success"] is None else float(r["steps_to_success"]) for r in mine]
        walls = [math.inf if r["wall_to_success_s"] is None else float(r["wall_to_success_s"]) for r in mine]
        rates = [r["final_success_rate"] for r in mine if r["final_success_rate"] is not None]
        speeds = [float(r["throughput_steps_s"]) for r in mine if r["throughput_steps_s"] is not None]
        out.append(
            AgentSummary(
                agent, variant, _median(steps), _median(walls), sum(rates) / len(rates) if rates else None,
                _median(speeds) if speeds else 0.0,
            )
        )  # fmt: skip
    return out


def _best_per_agent(summaries: Sequence[AgentSummary], side: str) -> dict[str, AgentSummary]:
    """Each agent of ``side`` credited with its better variant in each measure."""
    best: dict[str, AgentSummary] = {}
    for s in summaries:
        if not s.agent.startswith(side):
            continue
        if s.agent not in best:
            best[s.agent] = dataclasses.replace(s)
            continue
        b = best[s.agent]
        if (s.steps_to_success, s.wall_to_success_s) < (b.steps_to_success, b.wall_to_success_s):
            b.steps_to_success, b.wall_to_success_s = s.steps_to_success, s.wall_to_success_s
        if s.final_success_rate is not None and s.final_success_rate > (b.final_success_rate or 0.0):
            b.final_success_rate = s.final_success_rate
        if s.throughput_steps_s > b.throughput_steps_s:
            b.throughput_steps_s, b.variant = s.throughput_steps_s, s.variant
    return best


def check_targets(summaries: Sequence[AgentSummary], evaluated: bool) -> dict[str, Any]:
    ours = _best_per_agent(summaries, "ours-")
    theirs = _best_per_agent(summaries, "sb3-")
    report: dict[str, Any] = {"targets": [], "like_for_like": []}
    if not ours or not theirs:
        report["targets"].append({"name": "comparison", "passed": None, "text": "needs one of ours and one SB3 agent"})
        return report
    us = min(ours.values(), key=lambda s: s.rank_key)
    them = min(theirs.values(), key=lambda s: s.rank_key)
    report["best_ours"], report["best_sb3"] = us.agent, them.agent
    if evaluated:
        passed = math.isfinite(us.steps_to_success) and us.steps_to_success <= them.steps_to_success
        text = (
            f"sample efficiency: env steps to success, {us.agent} {_fmt_steps(us.steps_to_success)} <= "
            f"best SB3 {them.agent} {_fmt_steps(them.steps_to_success)}"
        )
        report["targets"].append({"name": "sample_efficiency", "passed": passed, "text": text,
                                  "ours": us.steps_to_success, "sb3": them.steps_to_success})  # fmt: skip
    else:
        text = "sample efficiency: not evaluated (--throughput-only)"
        report["targets"].append({"name": "sample_efficiency", "passed": None, "text": text})
    ratio = us.throughput_steps_s / them.throughput_steps_s if them.throughput_steps_s > 0 else math.inf
    text = (
        f"throughput: {us.agent} {us.throughput_steps_s:,.0f} / {them.agent} ({them.variant}) "
        f"{them.throughput_steps_s:,.0f} steps/s = {ratio:.2f}x >= {THROUGHPUT_RATIO_TARGET:g}x"
    )
    report["targets"].append({
        "name": "throughput", "passed": ratio >= THROUGHPUT_RATIO_TARGET, "text": text,
        "ratio": ratio, "ours": us.throughput_steps_s, "sb3": them.throughput_steps_s,
    })  # fmt: skip
    for algorithm in ("ddpg", "td3"):
        mine = [s for s in summaries if s.agent == f"ours-{algorithm}"]
        for peer in (s for s in summaries if s.agent == f"sb3-{algorithm}"):
            if mine and peer.throughput_steps_s > 0:
                report["like_for_like"].append({
                    "ours": mine[0].agent, "sb3": peer.agent, "sb3_variant": peer.variant,
                    "ratio": mine[0].throughput_steps_s / peer.throughput_steps_s,
                })  # fmt: skip
    return report


# --------------------------------------------------------------------------------------------
# Report


def _fmt_steps(value: float | None) -> str:
    if value is None or not math.isfinite(value):
        return "not reached"
    return f"{value:,.0f}"


def _fmt_s(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:,.1f}"


def format_table(rows: Sequence[dict[str, Any]], evaluated: bool) -> str:
    header = ["agent", "variant", "seed", "steps to success", "wall to success s", "final success",
              "throughput steps/s", "denormals", "train wall s", "load 1m"]  # fmt: skip
    body = []
    for r in rows:
        final = "-" if r["final_success_rate"] is None else f"{r['final_successes']}/{r['final_starts']}"
        body.append([
            r["agent"], r["variant"], str(r["seed"]),
            _fmt_steps(r["steps_to_success"]) if evaluated else "-",
            _fmt_s(r["wall_to_success_s"]) if evaluated else "-",
            final,
            "-" if r["throughput_steps_s"] is None else f"{r['throughput_steps_s']:,.0f}",
            "flushed" if r["denormals_flushed"] else "kept",
            _fmt_s(r["train_wall_s"]),
            "/".join(f"{x:.1f}" for x in r["loadavg_1min"]),
        ])  # fmt: skip
    widths = [max(len(line[c]) for line in [header, *body]) for c in range(len(header))]

    def line(cells: list[str]) -> str:
        return "  ".join(cell.ljust(w) if c < 2 else cell.rjust(w) for c, (cell, w) in enumerate(zip(cells, widths)))

    return "\n".join([line(header), "  ".join("-" * w for w in widths), *(line(b) for b in body)])


def format_targets(report: dict[str, Any]) -> str:
    out = []
    for t in report["targets"]:
        verdict = {True: "PASS", False: "FAIL", None: "n/a "}[t["passed"]]
        out.append(f"{verdict}  {t['text']}")
    for item in report["like_for_like"]:
        pair = f"{item['ours']} / {item['sb3']} ({item['sb3_variant']})"
        out.append(f"      like for like: {pair} = {item['ratio']:.2f}x")
    return "\n".join(out)


def plain_json(value: Any) -> Any:
    """Strict JSON: numpy scalars as numbers, ±inf/nan as the strings "inf", "-inf", "nan"."""
    if isinstance(value, dict):
        return {str(k): plain_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_json(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def peer_machine_info() -> dict[str, Any]:
    """The harness's machine info with the versions of both sides' libraries (SB3: None if absent)."""
    import torch

    try:
        import stable_baselines3

        sb3_version = stable_baselines3.__version__
    except ImportError:
        sb3_version = None
    return machine_info(torch=torch.__version__, numpy=np.__version__, gymnasium=gym.__version__,
                        stable_baselines3=sb3_version)  # fmt: skip


# --------------------------------------------------------------------------------------------
# Command


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Our DDPG/TD3 against stable-baselines3 on the QUBE swing-up.")
    p.add_argument(
        "--budget",
        type=positive_int,
        default=None,
        help=f"env steps per agent (default {DEFAULT_BUDGET:,}; {THROUGHPUT_ONLY_BUDGET:,} with --throughput-only)",
    )
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds (default 0)")
    p.add_argument("--agents", nargs="+", choices=AGENTS, default=list(AGENTS), help="agents (default all five)")
    p.add_argument(
        "--eval-every",
        type=positive_int,
        default=DEFAULT_EVAL_EVERY,
        help=f"env steps between evaluations (default {DEFAULT_EVAL_EVERY:,})",
    )
    p.add_argument(
        "--sb3-denormals",
        choices=("kept", "flushed", "both"),
        default="both",
        help="SB3 as shipped (kept), with torch.set_flush_denormal(True) (flushed), or both rows (default)",
    )
    p.add_argument("--throughput-only", action="store_true", help="no evaluation: learning throughput only")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="DDPG training config (default ddpg_qube.yaml)")
    p.add_argument("--json", type=Path, default=DEFAULT_JSON, help=f"JSON output (default {DEFAULT_JSON})")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--worker-out", type=Path, help=argparse.SUPPRESS)
    return p.parse_args(argv)  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.worker:
        result = run_agent(RunSpec(**json.loads(args.worker)))
        args.worker_out.write_text(json.dumps(plain_json(result)))
        return 0
    if any(a.startswith("sb3-") for a in args.agents):
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            print("stable_baselines3 is not installed: run `make bench-peer`, or "
                  'pip install -c requirements/constraints.txt -e ".[bench]"', file=sys.stderr)  # fmt: skip
            return 2
    budget = args.budget or (THROUGHPUT_ONLY_BUDGET if args.throughput_only else DEFAULT_BUDGET)
    eval_every = 0 if args.throughput_only else args.eval_every
    settings = derive_settings(args.config)
    if budget <= settings.learning_starts:
        print(f"note: budget {budget} <= learning_starts {settings.learning_starts}: no updates, no throughput")
    info = peer_machine_info()
    print(machine_line("peer_rl", info, f"nice {info['nice']}", versions=("torch", "stable_baselines3")))
    shared = settings.sb3_shared()
    print(
        f"config {args.config}: budget {budget:,} env steps per agent, seeds {args.seeds}, "
        f"evaluation {f'every {eval_every:,} steps' if eval_every else 'off'}; "
        "one subprocess per run, one at a time, 1 torch thread"
    )
    print(f"shared: pi={shared['net_arch']['pi']} qf={shared['net_arch']['qf']} batch={shared['batch_size']} "
          f"gamma={shared['gamma']:g} tau={shared['tau']:g} lr={shared['learning_rate']:g} "
          f"buffer={shared['buffer_size']:,} learning_starts={shared['learning_starts']}\n")  # fmt: skip
    rows = []
    for spec in run_specs(args, budget, eval_every):
        print(f"running {spec.agent} ({spec.variant}) seed {spec.seed} ...", flush=True)
        rows.append(run_in_subprocess(spec))
    evaluated = eval_every > 0
    report = check_targets(summarize(rows), evaluated)
    print()
    print(format_table(rows, evaluated))
    print("\nnot equal at equal settings:")
    print("\n".join(f"  - {n}" for n in settings.notes))
    print()
    print(format_targets(report))
    floors = [gemm_floor(a.split("-", 1)[1], str(args.config)) for a in args.agents if a.startswith("ours-")]
    best_sb3 = max((r["throughput_steps_s"] or 0.0 for r in rows if r["agent"].startswith("sb3-")), default=0.0)
    if floors:
        print("\ncompute floor (matrix products of one learning step replayed alone, plus the env step; gemm_floor):")
    for f in floors:
        f["ceiling_over_best_sb3"] = f["ceiling_steps_s"] / best_sb3 if best_sb3 > 0 else None
        versus = "" if not best_sb3 else f" = {f['ceiling_over_best_sb3']:.2f}x the best SB3 row"
        print(
            f"  {f['agent']}: {f['products_per_step']:.0f} products {f['gemm_s_per_step'] * 1e3:.2f} ms + env step "
            f"{f['env_step_s'] * 1e3:.2f} ms per step: no 1-thread float32 implementation exceeds "
            f"{f['ceiling_steps_s']:,.0f} steps/s{versus}"
        )
    decided = [t["passed"] for t in report["targets"] if t["passed"] is not None]
    passed = all(decided) if decided else None
    payload = {
        "benchmark": "rl_hil peer_rl",
        "time_utc": utc_now(),
        "machine": info,
        "settings": {**settings.summary(), "budget": budget, "seeds": args.seeds, "eval_every": eval_every,
                     "throughput_only": args.throughput_only, "periodic_starts": PERIODIC_STARTS,
                     "eval_scenario": EVAL_SCENARIO},
        "rows": rows,
        "summary": [dataclasses.asdict(s) for s in summarize(rows)],
        **report,
        "compute_floor": floors,
        "passed": passed,
    }  # fmt: skip
    print()
    write_json(args.json, plain_json(payload), allow_nan=False)
    return 1 if passed is False else 0


if __name__ == "__main__":
    sys.exit(main())
