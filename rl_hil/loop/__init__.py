"""The closed loop without ROS: the plant's device loop, the whole loop in lockstep, real-time process settings, the machine's timing floor, and the report of a run."""
