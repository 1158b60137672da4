"""The injections of the fault campaign (``bench/fault_campaign.py``), one function per kind, and
:func:`plan`, which groups them into sessions. Each does the fault in a running :class:`Session`
and returns the :class:`Injection` that says what was done and what must follow."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

from bench._fault_participants import CAMPAIGN_SCRIPT, inject_pty, pty_garbage
from bench._fault_report import Injection
from bench._fault_session import GAP_S, Session, gate_rejections, latched, rearm

HOLD_S = 1.0
"""How long the applied voltage must stay 0 after a fault that must not resume without a rearm [s]."""
FREEZE_S = 1.0
"""SIGSTOP → SIGCONT [s]."""
PHYSICS_PERIOD_S = 1e-3
"""The board's tick: a dead host is cut off within its watchdog + one tick."""
GARBAGE_KINDS = ("empty", "wrong_names", "nan", "huge")


def _signal_injection(session: Session, case: int, child: str, repeat: int, sig: int,
                      bound_s: float | None) -> Injection:  # fmt: skip
    """SIGSTOP 1 s + SIGCONT (``sig`` SIGSTOP) or SIGKILL of ``child``; ``bound_s``: 0 V must
    follow within it and hold for ``HOLD_S`` after (None: the loop must not notice at all)."""
    pid = session.pid(child)
    t0 = time.monotonic()
    os.kill(pid, sig)
    inj = Injection(case, child, repeat, session.result.name, t0, bound_s)
    if sig == signal.SIGSTOP:
        session.spin(FREEZE_S)
        resumed = time.monotonic()
        os.kill(pid, signal.SIGCONT)
        if child == "virtual_qube":
            inj.zero_from_host_s = resumed
            inj.note = "0 V counted from SIGCONT: the board itself was frozen and kept its voltage"
    else:
        inj.killed = child
    session.spin(HOLD_S)
    if bound_s is not None:
        inj.hold_until_host_s = time.monotonic()
    inj.window_host_s = (t0, time.monotonic())
    inj.latched = latched(session)
    if bound_s is None:  # the recorder: the loop must not notice
        inj.forbid_trip = inj.forbid_cutoff = True
    return inj


def _spoof(s: Session, tag: str, repeat: int) -> Injection:
    """Case 1: +12 V answering 20 samples with their stamps, ``notag`` or a ``madeup`` tag."""
    before = s.value("plant_node", "commands_unauthenticated") or 0
    events = s.intruder.ask(f"spoof {tag} 20", s.spin)
    t0 = events[0][0] if events else time.monotonic()
    inj = Injection(1, f"spoof 12 V {tag}", repeat, s.result.name, t0, None,
                    window_host_s=(t0, (events[-1][0] if events else t0) + 0.1))  # fmt: skip
    s.spin(GAP_S + 0.2)  # a diagnostics period: the count after
    inj.counted = (s.value("plant_node", "commands_unauthenticated") or 0) - before
    inj.require_counted = True
    inj.note = f"{len(events)} sent"
    return inj


def _bad_command(s: Session, value: str, tag: str, repeat: int, bound_s: float) -> Injection:
    """Case 2: one NaN / inf / 1e9 V command, ``signed`` with the run's key or ``unsigned``."""
    unauthenticated = s.value("plant_node", "commands_unauthenticated") or 0
    rejected = gate_rejections(s)
    events = s.intruder.ask(f"command {tag} {value}", s.spin)
    inj = Injection(2, f"{value} V {tag}", repeat, s.result.name, events[0][0] if events else time.monotonic(),
                    bound_s if tag == "signed" else None)  # fmt: skip
    s.spin(GAP_S + 0.2)
    if tag == "unsigned":
        inj.counted = (s.value("plant_node", "commands_unauthenticated") or 0) - unauthenticated
    else:
        inj.counted = gate_rejections(s) - rejected
    inj.require_counted = True
    inj.latched = latched(s)
    return inj


def _garbage(s: Session, kind: str, repeat: int, bound_s: float) -> Injection:
    """Case 3: three garbage joint states; a latch must hold 0 V until the rearm that follows."""
    events = s.intruder.ask(f"jointstate {kind} 3", s.spin)
    inj = Injection(3, f"joint_states {kind}", repeat, s.result.name, events[0][0], bound_s,
                    stamps=[stamp for _, stamp in events])  # fmt: skip
    s.spin(0.3)
    inj.latched = latched(s)
    if inj.latched:
        s.spin(HOLD_S - 0.3)
        inj.hold_until_host_s = time.monotonic()
        rearm(s, inj)
    else:
        inj.zero_bound_s = None  # ignored: the loop goes on
        inj.note = "ignored (no latch)"
    return inj


def _join(s: Session, repeat: int) -> Injection:
    """Case 7: a new participant subscribes to the loop's topics, spins 0.5 s and leaves."""
    t0 = time.monotonic()
    cutoffs_before = list(s.bringup.cutoffs_seen)
    visitor = subprocess.Popen([sys.executable, str(CAMPAIGN_SCRIPT), "--join", "0.5"],
                               env=s.env(), stdout=subprocess.PIPE, text=True)  # fmt: skip
    while visitor.poll() is None:
        s.spin(0.05)
    s.spin(0.5)
    inj = Injection(7, "join 0.5 s", repeat, s.result.name, t0, None,
                    window_host_s=(t0, time.monotonic()), forbid_trip=True, forbid_cutoff=True)  # fmt: skip
    new = [c for c in s.bringup.cutoffs_seen if c not in cutoffs_before]
    inj.latched = latched(s) or (new[0] if new else None)
    inj.note = f"visitor exit {visitor.returncode}: {visitor.stdout.read().strip()}"
    if s.bringup.plant_fault:
        inj.note += f"; plant fault: {s.bringup.plant_fault}"
    return inj


def _pty(s: Session, kind: str, side: str, repeat: int, port: str, rng: random.Random) -> Injection:
    """Case 6: random bytes or corrupted slcan lines into the pty, read by the ``host`` or the ``board``."""
    before = s.value("plant_node", "link_rejected") or 0
    cutoffs_before = list(s.bringup.cutoffs_seen)
    t0 = time.monotonic()
    why = inject_pty(port, side, pty_garbage(kind, side, rng))
    s.spin(GAP_S + 0.2)
    inj = Injection(6, f"pty {kind} -> {side}", repeat, s.result.name, t0, None,
                    window_host_s=(t0, time.monotonic()), forbid_trip=True, require_counted=True)  # fmt: skip
    new = [c for c in s.bringup.cutoffs_seen if c not in cutoffs_before]
    inj.latched = latched(s) or (new[0] if new else None)
    if side == "host":
        inj.counted = (s.value("plant_node", "link_rejected") or 0) - before
    inj.note = why or ("counted: the board's rejections of the session" if side == "board" else "")
    if s.bringup.plant_fault:
        inj.note += f"; plant fault: {s.bringup.plant_fault}"
        inj.forbid_cutoff = True
    return inj


def _wait_for_intruder(s: Session) -> None:
    if not s.intruder.read(40.0, s.spin).get("ready"):
        raise RuntimeError("the foreign node saw no sample")


# -- the sessions: each runs its injections in a session of its own ------------------------------
def foreign_commands_session(s: Session, repeats: int, cases: Sequence[int], bound_s: float) -> None:
    """Cases 1 and 2: spoofed +12 V, then broken commands signed and unsigned."""
    _wait_for_intruder(s)
    for r in range(1, repeats + 1):
        if 1 in cases:
            for tag in ("notag", "madeup"):
                s.result.injections.append(_spoof(s, tag, r))
        if 2 in cases:
            for value in ("nan", "inf", "1e9"):
                for tag in ("signed", "unsigned"):
                    s.result.injections.append(_bad_command(s, value, tag, r, bound_s))


def garbage_session(s: Session, repeats: int, bound_s: float) -> None:
    """Case 3: every kind of garbage joint states."""
    _wait_for_intruder(s)
    for r in range(1, repeats + 1):
        for kind in GARBAGE_KINDS:
            s.result.injections.append(_garbage(s, kind, r, bound_s))
            s.spin(GAP_S)


def pty_session(s: Session, repeats: int) -> None:
    """Case 6: garbage into the pseudo-terminal, each kind to each side; a latch is re-armed."""
    port = (s.bringup.run_dir / "qube.port").read_text().strip()
    rng = random.Random(6)
    for r in range(1, repeats + 1):
        for side in ("host", "board"):
            for kind in ("random", "frames"):
                inj = _pty(s, kind, side, r, port, rng)
                s.result.injections.append(inj)
                if inj.latched:
                    rearm(s, inj)


def freeze_policy_recorder_session(s: Session, repeats: int, bound_s: float) -> None:
    """Case 4 for the policy (re-armed after) and the recorder (the loop must not notice)."""
    for r in range(1, repeats + 1):
        inj = _signal_injection(s, 4, "policy_node", r, signal.SIGSTOP, bound_s)
        s.result.injections.append(inj)
        rearm(s, inj)
        s.spin(GAP_S)
        s.result.injections.append(_signal_injection(s, 4, "recorder", r, signal.SIGSTOP, None))
        s.spin(GAP_S)


def signal_session(s: Session, case: int, child: str, repeat: int, sig: int, bound_s: float | None) -> None:
    """Cases 4 and 5 for a process whose fault ends the run: one injection, a session of its own."""
    s.result.injections.append(_signal_injection(s, case, child, repeat, sig, bound_s))


def join_session(s: Session, repeat: int) -> None:
    """Case 7: a session each (a join that trips the board's watchdog ends the run)."""
    s.result.injections.append(_join(s, repeat))


Planned = tuple[str, "str | None", Callable[[Session], None], bool]
"""A session of the plan: (name, child killed or None, inject(session), whether the foreign node
joins at the start)."""


def plan(repeats: int, cases: Sequence[int], period_s: float, watchdog_s: float) -> list[Planned]:
    """The sessions in run order (:data:`Planned`)."""
    two = 2 * period_s
    dead_plant = watchdog_s + PHYSICS_PERIOD_S
    sessions: list[Planned] = []
    if 1 in cases or 2 in cases:
        sessions.append(
            ("foreign", None, partial(foreign_commands_session, repeats=repeats, cases=cases, bound_s=two), True)
        )
    if 3 in cases:
        sessions.append(("garbage", None, partial(garbage_session, repeats=repeats, bound_s=two), True))
    if 7 in cases:
        sessions += [(f"join-{r}", None, partial(join_session, repeat=r), False) for r in range(1, repeats + 1)]
    if 6 in cases:
        sessions.append(("pty", None, partial(pty_session, repeats=repeats), False))
    if 4 in cases:
        sessions.append(("freeze-policy-recorder", None, partial(freeze_policy_recorder_session, repeats=repeats,
                                                                 bound_s=two), False))  # fmt: skip
        for child, bound in (("plant_node", dead_plant), ("virtual_qube", two)):
            sessions += [(f"freeze-{child}-{r}", None, partial(signal_session, case=4, child=child, repeat=r,
                                                                 sig=signal.SIGSTOP, bound_s=bound), False)
                         for r in range(1, repeats + 1)]  # fmt: skip
    if 5 in cases:
        for child, bound in (("policy_node", two), ("plant_node", dead_plant), ("recorder", None)):
            sessions += [(f"kill-{child}-{r}", child, partial(signal_session, case=5, child=child, repeat=r,
                                                               sig=signal.SIGKILL, bound_s=bound), False)
                         for r in range(1, repeats + 1)]  # fmt: skip
    return sessions
