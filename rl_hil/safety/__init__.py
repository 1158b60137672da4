"""Safety decisions of the loop as pure classes (no ROS): the policy-side isDone cutoffs and the plant-side command gate. See docs/ros2.md."""

from rl_hil.safety.cutoffs import CUTOFF_REASONS, Decision, SafetyLimits, SafetyMonitor, cutoff_code

__all__ = ["CUTOFF_REASONS", "Decision", "SafetyLimits", "SafetyMonitor", "cutoff_code"]
