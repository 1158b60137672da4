"""rl_hil: reinforcement-learning control from simulation to a motor rig through ROS 2.

The library holds plants, environments, rewards, baselines and validation; it never imports rclpy
(ROS nodes live in ``rl_hil_nodes`` and import this package, not the other way round).
"""

__version__ = "0.1.0"
