"""One session of the fault campaign (``bench/fault_campaign.py``): a bringup that swings up, takes
the session's injections, stops, and keeps what the rows are made from (exit codes, the nodes' last
diagnostics, what they published)."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

from bench._fault_participants import Foreign
from bench._fault_report import Injection
from bench._harness import REPO

SETTLE_S = 3.0
"""Swing-up time before the first injection of a session [s] (the loop must be driving)."""
GAP_S = 1.0
"""Pause between injections of one session, and after the last [s]."""


# -- sessions -----------------------------------------------------------------------------------
@dataclass
class SessionResult:
    name: str
    injections: list[Injection] = field(default_factory=list)
    run_dir: Path | None = None
    failure: str | None = None
    crashed: list[str] = field(default_factory=list)
    published: dict[str, int] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    wall_minus_monotonic_s: float = field(default_factory=lambda: time.time() - time.monotonic())
    """System clock − monotonic clock [s] (the bag's receive times are system clock)."""


class Session:
    """One bringup: start, let it swing up, run ``inject(self)``, stop, keep what the rows need."""

    def __init__(self, name: str, out: Path, killed: str | None = None, with_intruder: bool = False) -> None:
        from rl_hil_nodes.bringup import Bringup, load_config

        cfg_path = REPO / "config/bringup.yaml"
        config = load_config(cfg_path if cfg_path.is_file() else None, {"output_dir": str(out / name)})
        self.command_log = out / name / "plant_commands.json"
        config = replace(config, plant_node={**config.plant_node, "command_log_file": str(self.command_log)})
        session = self

        class CampaignBringup(Bringup):
            """Bringup that keeps every node's latest diagnostics for the campaign (on the
            subscription bringup makes anyway: one more endpoint is one more discovery round)."""

            def _on_diagnostics(self, msg: Any) -> None:
                super()._on_diagnostics(msg)
                session._on_diagnostics(msg)

            def _start_children(self) -> None:
                super()._start_children()
                session._children_started()

        self.bringup = CampaignBringup(config)
        self.result = SessionResult(name, run_dir=self.bringup.run_dir)
        self.killed = killed
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.with_intruder = with_intruder
        self.intruder: Foreign | None = None

    def _children_started(self) -> None:
        """The foreign node joins while the loop is still being configured: a participant joining
        a running loop is case 7's fault, not to be mixed into the others."""
        if self.with_intruder:
            key = self.bringup.run_dir / "command.key"
            self.intruder = Foreign(self.env(), self.bringup.run_dir / "logs/intruder.log", key)

    # helpers for the injections
    def spin(self, seconds: float) -> None:
        import rclpy

        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            rclpy.spin_once(self.bringup.node, timeout_sec=min(left, 0.02))

    def env(self) -> dict[str, str]:
        from rl_hil_nodes.bringup import ros_environment

        return ros_environment(self.bringup.domain_id)

    def pid(self, child: str) -> int:
        return self.bringup.children[child].process.pid

    def value(self, node: str, key: str) -> int | None:
        try:
            return int(self.diagnostics[node][key])
        except (KeyError, ValueError):
            return None

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            self.diagnostics[status.name.rsplit("/", 1)[-1]] = {kv.key: kv.value for kv in status.values}

    def run(self, inject: Any) -> SessionResult:
        b = self.bringup
        print(f"session {self.result.name}: {b.run_dir}", flush=True)
        try:
            b.start()
            self.spin(SETTLE_S)
            if b.policy_latched:  # a cutoff before any injection is the loop's start, not a fault of ours
                self.result.extra["startup_cutoff"] = b.policy_latched
                b.rearm_policy()
                self.spin(SETTLE_S)
            inject(self)
            self.spin(GAP_S)
        except Exception as error:  # noqa: BLE001 - the session is reported, the loop is stopped safely
            self.result.failure = f"{type(error).__name__}: {error}"
            print(f"session {self.result.name}: {self.result.failure}", file=sys.stderr, flush=True)
        finally:
            if self.intruder is not None:
                self.intruder.close()
            for child in b.children.values():  # nothing stays frozen into the shutdown
                with contextlib.suppress(ProcessLookupError):
                    os.kill(child.process.pid, signal.SIGCONT)
            early = [n for n, c in b.children.items() if c.exited() is not None and n != self.killed]
            if b.node is not None:
                self.spin(0.5)  # the nodes' last diagnostics
            b.stop()
        summary = b.report(self.result.failure)
        codes = summary.get("exit_codes", {})
        late = [n for n, code in codes.items() if n != self.killed and code not in (0, None) and n not in early]
        self.result.crashed = early + late
        self.result.extra["exit_codes"] = codes
        self.result.extra["plant_fault"] = b.plant_fault
        from rl_hil.loop.report import COUNTERS_IN_DIAGNOSTICS

        for topic, (node, key) in COUNTERS_IN_DIAGNOSTICS.items():
            if (n := self.value(node, key)) is not None:
                self.result.published[topic] = n
        self.result.extra["diagnostics"] = self.diagnostics
        return self.result


def gate_rejections(session: Session) -> int:
    """The plant gate's rejections of non-finite and over-limit commands so far."""
    return sum(session.value("plant_node", f"gate_rejected_{reason}") or 0 for reason in ("non_finite", "over_limit"))


def latched(session: Session) -> str | None:
    return session.bringup.policy_latched


def rearm(session: Session, inj: Injection) -> None:
    from rl_hil_nodes.bringup import RunFailed

    try:
        session.bringup.rearm_policy()
    except RunFailed as error:
        inj.note = (inj.note + "; " if inj.note else "") + f"rearm failed: {str(error).splitlines()[0]}"
        raise
