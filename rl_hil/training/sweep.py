"""A sweep: one training config run over seeds and over values of its options (``rl-hil sweep``).

The runs are the cross product of the seeds and of every ``--set key=v1,v2`` given. A key is a dot
path into the config's mapping (``agent_options.MiniBatchSize``, ``env_config.plant``,
``training_options.MaxEpisodes``); each run's mapping is the file's with the run's values put at
their paths and its seed, loaded through :func:`rl_hil.training.config.train_config_from_mapping`
and its env built, so a key the schema does not know is refused before anything runs.

This module is the part without Ray: seeds and ``--set`` parsed, runs expanded and checked, one run
trained (:func:`train_one`, what each Ray task calls), the results table, the best run chosen, its
files gathered on its node (:func:`best_run_files`, also a Ray task) and kept. :mod:`rl_hil.training.sweep_ray` runs the runs on Ray.

A run's result is a plain dict (JSON-ready, the same on a cluster): see :data:`RESULT_COLUMNS`.
"""

from __future__ import annotations

import copy
import csv
import io
import itertools
import json
import math
import re
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from rl_hil.atomic_file import write_atomically
from rl_hil.config.checks import ConfigError
from rl_hil.training.config import TrainConfig, parse_yaml, train_config_from_mapping

SWEEP_OWN_KEYS = ("seed", "output_dir")
"""Keys the sweep sets itself (``--seeds``; ``--out DIR/runs/<run>``), so ``--set`` refuses them."""

RESULT_COLUMNS = (
    "name",
    "seed",
    "overrides",
    "status",
    "wall_time_s",
    "total_steps",
    "episodes",
    "success",
    "last_evaluation",
    "best_evaluation",
    "trials",
    "checkpoint",
    "node_id",
    "error",
)
"""A run's result: its name, seed and ``--set`` values; ``status`` (the trainer's ``stopped`` /
``max_episodes`` / ``interrupted``, or ``failed`` / ``cancelled``); wall time (s), env steps and
episodes trained; ``success``; the last and the best EvaluationStatistic of the episode records
(None without evaluations); ``trials``: the last SwingUpSuccesses evaluation's figures (successes,
mean upright fraction, worst upright time; None for other statistics); the checkpoint path on the node that trained it, that node's Ray id, and
the error of a failed run (whose row also carries its ``traceback``)."""


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its name (a folder name), its seed and its values by dot path."""

    name: str
    seed: int
    overrides: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class PlannedRun:
    """A run with its whole training mapping (``seed`` and ``output_dir`` set), its directory and
    its MaxEpisodes (what its progress line counts towards)."""

    run: Run
    mapping: dict[str, Any]
    output_dir: Path
    max_episodes: int


def parse_seeds(spec: str) -> tuple[int, ...]:
    """``"0-4"`` → 0..4, ``"0,2,5"``, ``"3"``, or a mix (``"0-2,7"``); seeds are integers ≥ 0, each once."""
    seeds: list[int] = []
    for part in str(spec).split(","):
        part = part.strip()
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if match is None:
            raise ConfigError(f"--seeds {spec!r}: {part!r} is not a seed N (>= 0) or a range N-M")
        first = int(match.group(1))
        last = int(match.group(2)) if match.group(2) is not None else first
        if last < first:
            raise ConfigError(f"--seeds {spec!r}: range {part} ends before it starts")
        seeds.extend(range(first, last + 1))
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise ConfigError(f"--seeds {spec!r}: seed(s) {repeated} given more than once")
    return tuple(seeds)


def parse_override(text: str) -> tuple[str, tuple[Any, ...]]:
    """``"agent_options.MiniBatchSize=64,128"`` → (``"agent_options.MiniBatchSize"``, ``(64, 128)``).

    Values are separated by commas and each is read as a YAML scalar with the config file's rules
    (``1e-4`` a float, ``true`` a bool, ``tutorial`` a string); lists and mappings are refused.
    """
    key, sep, values = str(text).partition("=")
    key = key.strip()
    if not sep or not key or not values.strip():
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE[,VALUE...], e.g. agent_options.MiniBatchSize=64,128")
    parts = key.split(".")
    if any(not p for p in parts):
        raise ConfigError(f"--set {text!r}: {key!r} is not a dot path (an empty part)")
    if parts[0] in SWEEP_OWN_KEYS:
        raise ConfigError(f"--set {text!r}: the sweep sets {parts[0]} itself (use --seeds / --out)")
    parsed = []
    for value_text in values.split(","):
        try:
            value = parse_yaml(value_text.strip())
        except yaml.YAMLError as error:
            raise ConfigError(f"--set {text!r}: {value_text!r} is not a YAML value ({error})") from None
        if isinstance(value, (list, dict)) or value is None and value_text.strip().lower() not in ("null", "~"):
            raise ConfigError(f"--set {text!r}: {value_text!r} is not a scalar value")
        parsed.append(value)
    return key, tuple(parsed)


def parse_overrides(texts: Sequence[str]) -> dict[str, tuple[Any, ...]]:
    """Every ``--set`` parsed (:func:`parse_override`), a key given once."""
    overrides: dict[str, tuple[Any, ...]] = {}
    for text in texts:
        key, values = parse_override(text)
        if key in overrides:
            raise ConfigError(f"--set {key} is given twice; give its values once, separated by commas")
        overrides[key] = values
    return overrides


def apply_overrides(raw: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``raw`` with each value put at its dot path (missing or null mappings on the way
    are created: a key the file leaves at its default can be swept). Whether the path names an option
    is the loader's question (:func:`check_mapping`); a path through a value that is not a mapping
    is refused here."""
    result = copy.deepcopy(dict(raw))
    for key, value in overrides.items():
        node = result
        parts = key.split(".")
        for depth, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                where = ".".join(parts[: depth + 1])
                raise ConfigError(f"--set {key}: {where} is {child!r} in the config, not a mapping of options")
            node = child
        node[parts[-1]] = value
    return result


def check_mapping(mapping: Mapping[str, Any], where: str) -> TrainConfig:
    """Load ``mapping`` as a TrainConfig and build its env: an unknown key, a value out of range or
    an env option the env refuses raises :class:`ConfigError` prefixed with ``where``."""
    from rl_hil.training.trainer import resolved_env_config

    try:
        config = train_config_from_mapping(mapping)
        resolved_env_config(config)
    except ConfigError as error:
        raise ConfigError(f"{where}: {error}") from None
    return config


def _value_text(value: Any) -> str:
    return str(value).lower() if isinstance(value, bool) or value is None else str(value)


def _run_name(seed: int, values: Mapping[str, Any], labels: Mapping[str, str]) -> str:
    parts = [f"{labels[key]}={_value_text(values[key])}" for key in labels] + [f"seed{seed}"]
    return re.sub(r"[^A-Za-z0-9.=+_-]", "-", "_".join(parts))


def expand_runs(seeds: Sequence[int], overrides: Mapping[str, Sequence[Any]]) -> list[Run]:
    """The cross product of ``overrides`` values and ``seeds`` (seeds vary fastest), each named
    ``<leaf>=<value>_..._seed<N>`` after the keys given more than one value (the full dot path
    where two such keys end alike); a key of one value is the same in every run."""
    swept = [key for key, values in overrides.items() if len(values) > 1]
    leaves = [key.rsplit(".", 1)[-1] for key in swept]
    labels = {key: key if leaves.count(leaf) > 1 else leaf for key, leaf in zip(swept, leaves)}
    runs: list[Run] = []
    names: set[str] = set()
    for combination in itertools.product(*overrides.values()):
        values = dict(zip(overrides, combination))
        for seed in seeds:
            name = _run_name(seed, values, labels)
            if name in names:  # two values that spell the same folder name (e.g. 1 and 1.0)
                name = f"{name}-{len(runs)}"
            names.add(name)
            runs.append(Run(name, int(seed), values))
    return runs


def plan_runs(raw: Mapping[str, Any], runs: Sequence[Run], out: Path) -> list[PlannedRun]:
    """Each run's whole mapping, checked (:func:`check_mapping`), its output in ``out/runs/<name>``."""
    planned = []
    for run in runs:
        mapping = apply_overrides(raw, run.overrides)
        output_dir = out / "runs" / run.name
        mapping.update(seed=run.seed, output_dir=str(output_dir))
        config = check_mapping(mapping, f"run {run.name}")
        planned.append(PlannedRun(run, mapping, output_dir, config.training_options.max_episodes))
    return planned


def failed_result(run: Run, status: str, error: str) -> dict[str, Any]:
    """The row of a run that did not finish: ``status`` failed or cancelled, and why."""
    row: dict[str, Any] = dict.fromkeys(RESULT_COLUMNS)
    row.update(name=run.name, seed=run.seed, overrides=dict(run.overrides), status=status, success=False, error=error)
    return row


def train_one(
    planned: PlannedRun, report: Callable[[dict[str, Any]], None] | None = None, node_id: str | None = None
) -> dict[str, Any]:
    """Train one run with :class:`rl_hil.training.trainer.Trainer` and return its result row
    (:data:`RESULT_COLUMNS`); ``report`` is called with each episode's record as a dict.

    ``success`` is ``status == "stopped"``: the config's StopTrainingCriteria was met (for a
    swing-up config, its evaluation threshold), not a check of its own on the trained policy.
    Any exception gives a ``failed`` row with the error, never a crashed sweep.
    """
    from rl_hil.training.trainer import Trainer

    start = time.monotonic()
    try:
        config = train_config_from_mapping(planned.mapping)
        trainer = Trainer(config, planned.mapping, output_dir=planned.output_dir, progress=False)
        on_episode = None if report is None else (lambda record: report(asdict(record)))
        result = trainer.run(on_episode=on_episode)
    except Exception as error:  # noqa: BLE001 - any failure of a run is that run's row
        row = failed_result(planned.run, "failed", f"{type(error).__name__}: {error}")
        row.update(wall_time_s=time.monotonic() - start, node_id=node_id, traceback=traceback.format_exc())
        return row
    evaluations = [r.EvaluationStatistic for r in result.records if r.EvaluationStatistic is not None]
    row = dict.fromkeys(RESULT_COLUMNS)
    row.update(
        name=planned.run.name,
        seed=planned.run.seed,
        overrides=dict(planned.run.overrides),
        status=result.status,
        wall_time_s=float(result.wall_time_s),
        total_steps=int(result.total_steps),
        episodes=int(result.episodes),
        success=result.status == "stopped",
        last_evaluation=float(evaluations[-1]) if evaluations else None,
        best_evaluation=float(max(evaluations)) if evaluations else None,
        trials=trainer.last_trials,
        checkpoint=str(result.checkpoint),
        node_id=node_id,
    )
    return row


def _rank(row: Mapping[str, Any]) -> tuple[bool, float, float]:
    best = row.get("best_evaluation")
    steps = row.get("total_steps")
    return (
        bool(row.get("success")),
        -math.inf if best is None else float(best),
        -float(steps) if steps is not None else -math.inf,
    )


def best_run(rows: Sequence[Mapping[str, Any]]) -> Mapping[str, Any] | None:
    """The run to keep: success first, then the best EvaluationStatistic (a run without any ranks
    last), then fewer env steps; only runs that left a checkpoint (not failed or cancelled). None
    when no run did."""
    candidates = [row for row in rows if row.get("checkpoint") and row.get("status") not in ("failed", "cancelled")]
    return max(candidates, key=_rank, default=None)


def _cell(value: Any, digits: int = 1) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    if isinstance(value, dict):
        return " ".join(f"{k.rsplit('.', 1)[-1]}={_value_text(v)}" for k, v in value.items()) or "-"
    return str(value)


TABLE_HEADERS = (
    "run",
    "seed",
    "overrides",
    "status",
    "wall s",
    "env steps",
    "episodes",
    "success",
    "last eval",
    "best eval",
)


def results_table(rows: Sequence[Mapping[str, Any]], best: str | None = None) -> str:
    """The sweep's table, one line per run (``*`` marks ``best``), a failed run's error under it."""
    keys = ("name", "seed", "overrides", "status", "wall_time_s", "total_steps", "episodes", "success")
    lines = [
        [_cell(row.get(k)) for k in keys] + [_cell(row.get("last_evaluation"), 2), _cell(row.get("best_evaluation"), 2)]
        for row in rows
    ]
    widths = [max(len(h), *(len(line[i]) for line in lines)) for i, h in enumerate(TABLE_HEADERS)]
    out = io.StringIO()
    out.write("  " + "  ".join(h.ljust(w) for h, w in zip(TABLE_HEADERS, widths)).rstrip() + "\n")
    for row, line in zip(rows, lines):
        mark = "* " if best is not None and row.get("name") == best else "  "
        out.write(mark + "  ".join(c.ljust(w) for c, w in zip(line, widths)).rstrip() + "\n")
        if row.get("error"):
            out.write(f"    error: {row['error']}\n")
    return out.getvalue()


def write_results(
    out: Path, config_path: Path, rows: Sequence[Mapping[str, Any]], best: str | None
) -> tuple[Path, Path]:
    """``out/sweep.json`` (the config, every row, the best run's name) and ``out/sweep.csv`` (one
    row per run, overrides as JSON)."""
    document = {"config": str(config_path), "best": best, "runs": [dict(row) for row in rows]}
    json_path = write_atomically(out / "sweep.json", lambda f: json.dump(document, f, indent=2, default=str), text=True)

    def write_csv(stream: Any) -> None:
        writer = csv.DictWriter(stream, fieldnames=RESULT_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({**row, "overrides": json.dumps(row.get("overrides") or {}, default=str)})

    return json_path, write_atomically(out / "sweep.csv", write_csv, text=True)


def write_best_config(path: Path, planned: PlannedRun, config_path: Path, retrain_dir: Path) -> Path:
    """The best run's whole mapping as YAML, its ``output_dir`` set to ``retrain_dir``, so
    ``rl-hil train path`` trains the same agent again (same seed, same options)."""
    mapping = {**planned.mapping, "output_dir": str(retrain_dir)}
    shown = " ".join(f"{k}={_value_text(v)}" for k, v in planned.run.overrides.items())
    header = (
        f"# Best run of rl-hil sweep {config_path}: {planned.run.name} (seed {planned.run.seed}"
        f"{', ' + shown if shown else ''}).\n# Regenerate it: rl-hil train {path}\n"
    )
    return write_atomically(path, lambda f: f.write(header + yaml.safe_dump(mapping, sort_keys=False)), text=True)


def keep_best(best_dir: Path, files: Mapping[str, bytes], planned: PlannedRun, config_path: Path) -> dict[str, Path]:
    """Fill ``best_dir`` with the best run's files (:func:`best_run_files`, read on the node that
    trained it) and its ``config.yaml``; returns the paths written by name."""
    kept = {name: write_atomically(best_dir / name, lambda f, b=data: f.write(b)) for name, data in files.items()}
    kept["config.yaml"] = write_best_config(best_dir / "config.yaml", planned, config_path, best_dir / "retrain")
    return kept


RUN_FILES = ("checkpoint.pt", "agent.pt", "policy.npz", "episodes.jsonl", "episodes.csv", "training.png")
"""The files of a run's directory the best run brings to ``DIR/best/`` (those that exist)."""


def best_run_files(output_dir: str | Path, best_dir: str | Path) -> dict[str, bytes]:
    """On the node that trained the run in ``output_dir``: write its ``agent.pt`` (the checkpoint
    without its replay memory) and ``policy.npz`` (what ``rl-hil export`` writes, recording
    ``best_dir/agent.pt`` as its source; none for an agent kind without an export) as ``rl-hil train``
    does, and return :data:`RUN_FILES` as bytes by name."""
    from rl_hil.training.deploy import export_checkpoint, save_agent

    directory = Path(output_dir)
    agent = save_agent(directory / "checkpoint.pt", directory / "agent.pt")
    try:
        export_checkpoint(agent, directory / "policy.npz", checkpoint_name=Path(best_dir) / "agent.pt")
    except ValueError:  # an agent kind without a numpy export (a stochastic actor): no policy.npz
        pass
    return {name: (directory / name).read_bytes() for name in RUN_FILES if (directory / name).is_file()}


class ProgressBoard:
    """The latest episode record of each run, reported by the runs (a Ray actor in a sweep: runs on
    other nodes report to it, no file is shared) and read by the driver."""

    def __init__(self) -> None:
        self.latest: dict[str, dict[str, Any]] = {}

    def report(self, name: str, record: dict[str, Any]) -> None:
        self.latest[name] = record

    def snapshot(self) -> dict[str, dict[str, Any]]:
        return dict(self.latest)


class ReportThrottle:
    """Which episode records a run sends to the board: the first, every one with an evaluation, and
    otherwise at most one per ``min_interval_s`` [s]. With 256 envs episodes end at hundreds per
    second, and a remote call each took CPU from the run it reports on; the driver shows a line
    a second."""

    def __init__(self, min_interval_s: float = 0.5) -> None:
        self.min_interval_s = min_interval_s
        self._sent_at: float | None = None

    def due(self, record: Mapping[str, Any], now_s: float) -> bool:
        if (
            self._sent_at is None
            or record.get("EvaluationStatistic") is not None
            or now_s - self._sent_at >= self.min_interval_s
        ):
            self._sent_at = now_s
            return True
        return False


def progress_text(record: Mapping[str, Any] | None, max_episodes: int) -> str:
    """What a run's progress line shows after an episode record (``waiting`` before its first)."""
    if record is None:
        return "waiting"
    text = (
        f"episode {record['episode']}/{max_episodes}, {record['TotalAgentSteps']} steps, "
        f"reward {record['EpisodeReward']:.1f}, avg {record['AverageReward']:.1f}"
    )
    if record.get("EvaluationStatistic") is not None:
        text += f", eval {record['EvaluationStatistic']:.2f}"
    return text


__all__ = [
    "PlannedRun",
    "ProgressBoard",
    "RESULT_COLUMNS",
    "ReportThrottle",
    "Run",
    "apply_overrides",
    "best_run",
    "check_mapping",
    "expand_runs",
    "keep_best",
    "parse_overrides",
    "parse_seeds",
    "plan_runs",
    "progress_text",
    "best_run_files",
    "results_table",
    "train_one",
    "write_results",
]
