"""Agents 4-6 of a `swarm up --ros2` run as rclpy nodes (NOT RUN HERE: no ROS 2 on these
machines; see docs/ros2.md).

    ros2 launch examples/ros2_agent/launch/formation_agents.launch.py \
        connect:=tcp/127.0.0.1:PORT run_ns:=/paper_fig1_3fa2c1 config:=/path/run.config.json

with the bridge started first (`swarm bridge configs/paper-fig1.yaml --ros2 --lockstep`
prints its endpoint and run id) and the other agents as `swarm agent ... --ros2`.
"""

from pathlib import Path

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.substitutions import LaunchConfiguration

NODE = str(Path(__file__).resolve().parents[1] / "formation_agent.py")


def agents(context):
    connect = LaunchConfiguration("connect").perform(context)
    run_ns = LaunchConfiguration("run_ns").perform(context)
    config = LaunchConfiguration("config").perform(context)
    lockstep = LaunchConfiguration("lockstep").perform(context)
    ids = [int(a) for a in LaunchConfiguration("ids").perform(context).split(",")]
    return [
        ExecuteProcess(
            cmd=[
                "python3", NODE, "--connect", connect, "--ros-args",
                "-r", f"__ns:={run_ns}/agent_{agent}",
                "-p", "use_sim_time:=true", "-p", f"id:={agent}",
                "-p", f"config:={config}", "-p", f"lockstep:={lockstep}",
            ],
            output="screen",
        )
        for agent in ids
    ]


def generate_launch_description():
    return LaunchDescription(
        [
            DeclareLaunchArgument("connect", description="the bridge's endpoint, tcp/HOST:PORT"),
            DeclareLaunchArgument("run_ns", description="the run's ROS namespace, /<ns>"),
            DeclareLaunchArgument("config", description="the run's config as JSON"),
            DeclareLaunchArgument("ids", default_value="4,5,6"),
            DeclareLaunchArgument("lockstep", default_value="true"),
            OpaqueFunction(function=agents),
        ]
    )
