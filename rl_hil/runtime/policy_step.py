"""One control period of the policy, the one implementation the policy node
(``rl_hil_nodes.policy_node``), the in-process lockstep loop (:mod:`rl_hil.loop.lockstep`) and offline
replay (:mod:`rl_hil.sim2real.replay`) all call: order checks, state checks, actor, exploration noise, the
safety decision. Pure (no ROS, no I/O).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from rl_hil.runtime.exploration import ExplorationNoise
from rl_hil.runtime.policy_runtime import PolicyRuntime
from rl_hil.safety.cutoffs import Decision, SafetyMonitor


@dataclass(frozen=True, slots=True)
class StepOutcome:
    """What the policy did with one sample."""

    raw_action: float
    """The actor's own output a (NaN when none was computed: a non-finite state, or the actor failed)."""
    requested_v: float
    """Actor volts + exploration noise, before the clamp [V] (NaN when no action was computed): the
    ``requested_v`` of ``policy/detail``."""
    exploration_v: float
    """The exploration noise of this sample [V] (0.0 when off or when no action was computed)."""
    decision: Decision
    """The safety decision: ``command_v`` is what to send."""
    action_failed: bool
    """The actor raised (the decision is then a ``non_finite_action`` cutoff)."""


def policy_step(
    monitor: SafetyMonitor,
    runtime: PolicyRuntime,
    exploration: ExplorationNoise,
    stamp_ns: int,
    arrival_s: float,
    state: tuple[float, float, float, float] | None,
    clock: Callable[[], float],
) -> StepOutcome:
    """One sample through the policy: order checks, state checks, actor, exploration noise, then
    the safety decision: the voltage band judges the actor's own volts (noise on a saturated actor
    is not a faulty actor), the clamp bounds actor + noise to ±min(saturation, band), a latched cutoff zeroes both.

    ``stamp_ns``: the sample's device time [ns]; ``arrival_s``: its arrival on the host clock [s];
    ``state``: (θ, α, θ̇, α̇) [rad, rad/s], or None for a message that could not be decoded (counted
    as a non-finite observation); ``clock()``: the host clock read just before the command goes out
    [s] (the deadline check). Noise is drawn only for samples whose action was computed, so its
    sequence depends on the seed and the samples alone.
    """
    monitor.begin_sample(stamp_ns, arrival_s)
    raw = actor_v = math.nan
    noise = 0.0
    failed = False
    if state is None:
        monitor.check_state(math.nan, math.nan, math.nan, math.nan)
    elif monitor.check_state(*state):
        try:
            raw, actor_v = runtime.act(*state)
        except Exception:  # noqa: BLE001 - whatever the actor does, the loop answers (with 0 V)
            raw, actor_v, failed = math.nan, math.nan, True  # finish_sample cuts off on non_finite_action
        else:
            noise = exploration.sample()
    decision = monitor.finish_sample(raw, actor_v, clock(), exploration_v=noise)
    return StepOutcome(raw, actor_v + noise, noise, decision, failed)


__all__ = ["StepOutcome", "policy_step"]
