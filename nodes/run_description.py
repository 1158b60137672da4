"""One closed-loop run, described once: what it runs (:class:`BringupConfig`) and the processes that
make it (:func:`prepare_run`). ``rl-hil bringup`` (:mod:`rl_hil_nodes.bringup`) starts these processes
and supervises them; ``resource/launch/loop.launch.py`` hands the very same ones to ``ros2 launch``.

The processes, in the order bringup starts them (each ROS node reads the shipped parameter file,
then the run's own wiring file, ``<run>/<node>.params.yaml``, so the wiring wins):

============  ===================================================  ==========================  =====================
name          what                                                 ``ros2 run rl_hil …``       parameter files
============  ===================================================  ==========================  =====================
virtual_qube  the emulated board behind a slcan pseudo-terminal     (not a ROS node)            ``<run>/device.yaml``
              (writes the terminal's path to ``<run>/qube.port``);
              not started for a real board (``plant_node:
              {backend: quanser}``: the plant node opens it)
recorder      the bag of the run (``<run>/bag``; only if ``record``)  ``recorder``                config/recorder.yaml
plant_node    lifecycle; slcan on that terminal, verifies commands  ``plant_node``              config/plant_node.yaml
policy_node   lifecycle; the actor, signs its commands              ``policy_node``             config/policy_node.yaml
============  ===================================================  ==========================  =====================

The run's command key (``<run>/command.key``, mode 0600) is written here too: only the policy node
(which signs) and the plant node (which verifies) read it.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from rl_hil.config.checks import ConfigError, from_mapping, require_positive
from rl_hil.safety.command_auth import write_key_file

REPO = Path(__file__).resolve().parents[1]
DEFAULT_POLICY = REPO / "models/ppo_qube/policy.npz"
DEFAULT_PARAMS = {name: REPO / f"config/{name}.yaml" for name in ("plant_node", "policy_node", "recorder")}
"""The shipped parameter file of each ROS node (read first, when it exists)."""

BOARD_PRIORITY = 40
"""SCHED_FIFO priority of the virtual board, above every thread of the nodes (plant 20, policy 15):
it stands in for hardware, which host software cannot starve. At 10 (below them) a busy node took
its core for longer than its own 50 ms watchdog, which then tripped on commands already queued."""


REAL_BOARD_BACKENDS = ("quanser",)
"""Plant node backends that drive a real board: bringup starts no virtual board for them."""


@dataclass(frozen=True)
class BringupConfig:
    """What ``rl-hil bringup`` runs (YAML: these fields; anything left out keeps its default)."""

    duration_s: float = 20.0
    """Length of the controlled run, from the policy node's first command [s]."""
    control_rate_hz: float = 100.0
    """The board's sample rate and the policy's: must match the policy file's sample time."""
    policy_file: str = str(DEFAULT_POLICY)
    device: dict[str, Any] = field(default_factory=dict)
    """VirtualQubeConfig fields of the virtual board (``state_rate_hz`` is set from ``control_rate_hz``)."""
    plant_node: dict[str, Any] = field(default_factory=dict)
    """Extra ROS parameters of the plant node (over config/plant_node.yaml). ``backend: quanser`` (and
    its ``board_*`` parameters) runs the loop on a real QUBE instead of the virtual board."""
    policy_node: dict[str, Any] = field(default_factory=dict)
    recorder: dict[str, Any] = field(default_factory=dict)
    record: bool = True
    """Start the recorder (the bag, its read-back and figure); False only for measurements of the
    loop alone (bench/loop_latency.py --no-recorder)."""
    output_dir: str = "out/bringup"
    startup_timeout_s: float = 30.0
    """Longest wait for a child to come up (its lifecycle services, the board's terminal) [s]."""
    domain_id: int | None = None
    """ROS_DOMAIN_ID of the run (0..232, the range whose DDS ports fit under 65535; 102..214 overlap
    Linux's ephemeral ports, so a port there can be taken); None draws a fresh one in 1..100."""

    @property
    def real_board(self) -> bool:
        """The plant node drives a real board on its own backend (``plant_node: {backend: quanser}``):
        no virtual board is started and ``device`` must be empty."""
        return self.plant_node.get("backend") in REAL_BOARD_BACKENDS

    def __post_init__(self) -> None:
        require_positive(self, "duration_s", "control_rate_hz", "startup_timeout_s")
        for name in ("duration_s", "control_rate_hz", "startup_timeout_s"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"BringupConfig.{name} must be finite, got {getattr(self, name)!r}")
        for name in ("device", "plant_node", "policy_node", "recorder"):
            if not isinstance(getattr(self, name), dict):
                raise ConfigError(f"BringupConfig.{name} must be a mapping, got {getattr(self, name)!r}")
        backend = self.plant_node.get("backend")
        if backend is not None and backend not in REAL_BOARD_BACKENDS:
            raise ConfigError(
                f"BringupConfig.plant_node.backend {backend!r}: leave it out for the virtual board, or "
                f"{' / '.join(REAL_BOARD_BACKENDS)} for a real one"
            )
        if self.real_board and self.device:
            raise ConfigError(
                "BringupConfig.device configures the virtual board; with plant_node.backend "
                f"{backend} the board is real: leave device out"
            )
        if self.domain_id is not None and (
            isinstance(self.domain_id, bool) or not isinstance(self.domain_id, int) or not 0 <= self.domain_id <= 232
        ):
            raise ConfigError(f"BringupConfig.domain_id must be an integer in 0..232, got {self.domain_id!r}")
        if not Path(self.policy_file).is_file():
            raise ConfigError(f"BringupConfig.policy_file {self.policy_file!r} does not exist")


def load_config(path: Path | None, overrides: dict[str, Any]) -> BringupConfig:
    values: dict[str, Any] = {}
    if path is not None:
        loaded = yaml.safe_load(path.read_text()) or {}
        if not isinstance(loaded, dict):
            raise ConfigError(f"{path}: expected a mapping of BringupConfig fields")
        values.update(loaded)
    values.update({k: v for k, v in overrides.items() if v is not None})
    policy = values.get("policy_file")
    if isinstance(policy, str) and not Path(policy).is_absolute() and not Path(policy).exists():
        values["policy_file"] = str(REPO / policy)  # config paths are relative to the project
    return from_mapping(BringupConfig, values)


@dataclass(frozen=True)
class RunPaths:
    """Where a run's files are, under its directory ``run_dir``."""

    run_dir: Path

    @property
    def port_file(self) -> Path:
        """The board's slcan terminal path, written by the board once it is ready."""
        return self.run_dir / "qube.port"

    @property
    def key_file(self) -> Path:
        """The run's command key (mode 0600), written before any node starts, deleted at the report."""
        return self.run_dir / "command.key"

    @property
    def device_yaml(self) -> Path:
        """The board's configuration (``VirtualQubeConfig`` fields) the board process is started with."""
        return self.run_dir / "device.yaml"

    @property
    def device_json(self) -> Path:
        """The board's record of the run (counters, timing, every applied command), written at its exit."""
        return self.run_dir / "device.json"

    @property
    def bag(self) -> Path:
        """The recorder's rosbag2 bag of the run."""
        return self.run_dir / "bag"


@dataclass(frozen=True)
class LoopProcess:
    """One process of the run: ``python -m <module> <arguments>`` and, for a ROS node
    (``executable`` set: its name under ``lib/rl_hil``), ``--ros-args --params-file …``."""

    name: str
    module: str
    arguments: tuple[str, ...] = ()
    executable: str | None = None
    params_files: tuple[Path, ...] = ()
    managed: bool = False
    """A lifecycle node (configure, activate: the supervisor's calls)."""

    def argv(self) -> list[str]:
        argv = [sys.executable, "-m", self.module, *self.arguments]
        if self.executable is not None:
            argv.append("--ros-args")
            for path in self.params_files:
                argv += ["--params-file", str(path)]
        return argv


def _ros_node(name: str, run_dir: Path, parameters: dict[str, Any], managed: bool) -> LoopProcess:
    """The node ``name`` (module rl_hil_nodes.<name>), its run parameters written to
    ``<run>/<name>.params.yaml`` after the shipped file."""
    wiring = run_dir / f"{name}.params.yaml"
    wiring.write_text(yaml.safe_dump({name: {"ros__parameters": parameters}}, sort_keys=True))
    shipped = (DEFAULT_PARAMS[name],) if DEFAULT_PARAMS[name].is_file() else ()
    return LoopProcess(name, f"rl_hil_nodes.{name}", (), name, (*shipped, wiring), managed)


def prepare_run(config: BringupConfig, run_dir: Path) -> list[LoopProcess]:
    """Write the run's files into ``run_dir`` (command key, the board's device.yaml, the nodes'
    wiring parameter files) and return its processes in start order (the table above)."""
    paths = RunPaths(run_dir)
    write_key_file(paths.key_file)
    key = str(paths.key_file)
    common = {"control_rate_hz": config.control_rate_hz, "recorded": config.record, "command_key_file": key}
    processes = []
    if config.real_board:
        plant = {**config.plant_node, **common}  # the board is on the plant node's own backend
    else:
        device = {**config.device, "state_rate_hz": config.control_rate_hz}
        paths.device_yaml.write_text(yaml.safe_dump(device))
        processes.append(LoopProcess(
            "virtual_qube", "rl_hil_sim_bridge.main",
            ("--transport", "slcan", "--port-file", str(paths.port_file), "--config", str(paths.device_yaml),
             "--stats-json", str(paths.device_json), "--log-commands", "--realtime-priority", str(BOARD_PRIORITY)),
        ))  # fmt: skip
        plant = {**config.plant_node, "backend": "slcan", "slcan_port_file": str(paths.port_file), **common}
    policy = {**config.policy_node, "policy_file": str(Path(config.policy_file).resolve()), **common}
    if config.record:
        processes.append(_ros_node("recorder", run_dir, {**config.recorder, "bag_path": str(paths.bag)}, False))
    processes.append(_ros_node("plant_node", run_dir, plant, True))
    processes.append(_ros_node("policy_node", run_dir, policy, True))
    return processes
