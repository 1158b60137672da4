"""``ros2 launch rl_hil loop.launch.py``: the closed loop of ``rl-hil bringup`` under ros2 launch, for a
full ROS 2 install (installed as ``share/rl_hil/launch/loop.launch.py``).

    export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=42    # the network rule: yours to set
    ros2 launch rl_hil loop.launch.py [config:=config/bringup.yaml] [policy:=EXPORT.npz] [out:=DIR]

It starts the processes ``rl-hil bringup`` starts, with the same arguments and parameter files: both
take them from :func:`rl_hil_nodes.run_description.prepare_run`, which also writes the run's files
(command key, the board's device.yaml, each node's wiring parameters) into a new run directory under
``out`` (default: the config's ``output_dir``). The processes: the virtual QUBE board, the recorder,
the plant node and the policy node (both managed, unconfigured at start). rl_hil must be importable
by the Python that runs ``ros2 launch`` (this file imports it).

What bringup's supervision does and this file does not — do it by hand once the nodes are up:

    ros2 lifecycle set /plant_node configure       # waits for the board's terminal (qube.port)
    ros2 lifecycle set /policy_node configure
    ros2 lifecycle set /plant_node activate        # samples flow; the plant's gate holds 0 V
    ros2 lifecycle set /policy_node activate
    ros2 service call /plant_node/arm std_srvs/srv/Trigger     # only now may the policy move the motor

After a policy cutoff: ``ros2 service call /policy_node/rearm std_srvs/srv/Trigger``, then arm the
plant again. To stop: ``ros2 lifecycle set /policy_node deactivate``, then the plant node (0 V,
amplifier off), then Ctrl-C (the recorder closes the bag). Also left to you: a ROS domain of the run's
own, and what bringup does after the run (the bag read back against the nodes' counts, bringup.json,
the figure). A process that dies does not end the launch: the plant node's gate and then the board's
watchdog take the motor to 0 V, as they do under bringup.
"""

from __future__ import annotations

from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch_ros.actions import LifecycleNode, Node

from rl_hil.loop.run_summary import make_run_dir
from rl_hil_nodes.run_description import REPO, load_config, prepare_run

ARGUMENTS = {
    "config": (str(REPO / "config/bringup.yaml"), "YAML of BringupConfig fields, as rl-hil bringup --config"),
    "policy": ("", "exported actor (default: the config's policy_file, the shipped swing-up actor)"),
    "out": ("", "the run directory is made under this folder (default: the config's output_dir)"),
}
"""name → (default, description) of each launch argument."""


def loop_actions(context, *args, **kwargs) -> list:
    """The run's processes as launch actions (``OpaqueFunction``: the arguments' values are known here)."""
    values = context.launch_configurations
    config_path = Path(values.get("config") or ARGUMENTS["config"][0])
    overrides = {"policy_file": values.get("policy") or None, "output_dir": values.get("out") or None}
    config = load_config(config_path if config_path.is_file() else None, overrides)
    run_dir = make_run_dir(Path(config.output_dir))
    actions = []
    for process in prepare_run(config, run_dir):
        if process.executable is None:  # the board: not a ROS node
            actions.append(ExecuteProcess(cmd=process.argv(), name=process.name, output="screen"))
            continue
        kind = LifecycleNode if process.managed else Node
        actions.append(
            kind(
                package="rl_hil",
                executable=process.executable,
                name=process.name,
                namespace="",
                parameters=[str(path) for path in process.params_files],
                output="screen",
            )
        )
    return actions


def generate_launch_description() -> LaunchDescription:
    declared = [
        DeclareLaunchArgument(name, default_value=default, description=description)
        for name, (default, description) in ARGUMENTS.items()
    ]
    return LaunchDescription([*declared, OpaqueFunction(function=loop_actions)])
