"""The ROS 2 nodes of rl_hil (installed as ``rl_hil_nodes``): thin rclpy wrappers that convert
messages and call the pure classes in :mod:`rl_hil` (safety, policy runtime, bags, HAL).

``docs/ros2.md`` lists the topics, message conventions, parameters and lifecycle behaviour.
"""
