"""``ros2 launch iltd3_nav navigator.launch.py [params_file:=my_robot.yaml] [use_sim_time:=true] [executor:=single]
[namespace:=robot1]``.

Starts the navigator with a parameters file (default: the package's config/navigator.yaml). Topic names,
stamped commands, limits and the model path are parameters in that file; copy it for your robot. A namespace moves
the node and its (relative) topics under it: /robot1/scan, /robot1/cmd_vel, /robot1/navigator/status ...
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    default_params = PathJoinSubstitution([FindPackageShare("iltd3_nav"), "config", "navigator.yaml"])
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="navigator parameters (YAML); see config/navigator.yaml"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="follow /clock (simulators, bag replay)"),
        DeclareLaunchArgument("executor", default_value="events",
                              description="executor spinning the node: events | single (the --executor flag)"),
        DeclareLaunchArgument("namespace", default_value="",
                              description="namespace of the node and its relative topics (a multi-robot setup)"),
        Node(
            package="iltd3_nav",
            executable="navigator",
            name="navigator",
            namespace=LaunchConfiguration("namespace"),
            output="screen",
            emulate_tty=True,
            arguments=["--executor", LaunchConfiguration("executor")],
            parameters=[
                LaunchConfiguration("params_file"),
                {"use_sim_time": ParameterValue(LaunchConfiguration("use_sim_time"), value_type=bool)},
            ],
        ),
    ])
