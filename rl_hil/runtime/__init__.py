"""The deployed policy, without ROS: the exported actor as the loop runs it, one control period, bounded exploration."""
