"""The ROS 2 nodes of rl_hil (installed as ``rl_hil_nodes``): thin rclpy wrappers that convert
messages and call the pure classes in :mod:`rl_hil` (safety, policy runtime, bags, HAL).

:mod:`rl_hil_nodes.run_description` describes the processes of one loop run, for ``rl-hil bringup``
(:mod:`rl_hil_nodes.bringup`) and the launch file ``resource/launch/loop.launch.py`` alike.
``docs/ros2.md`` lists the topics, message conventions, parameters and lifecycle behaviour.
"""
