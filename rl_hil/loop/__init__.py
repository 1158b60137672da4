"""The closed loop without ROS: the plant's device loop (plant_loop) and what the plant node wires
around it (device_session: open and enable; command_intake: which commands reach the gate;
command_log; startup_timing; plant_health: the diagnostics' content), the whole loop in lockstep,
real-time process settings, the machine's timing floor, and the record of a run (report: metrics
and figure; run_summary: bringup.json and its verdict)."""
