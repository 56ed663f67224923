"""
Serve a learned actor in closed loop: the policy server.

policy_server.actor, or the learner's announcements.

ros2 launch poem_ros serve.launch.py params_file:=my_robot.yaml actor:=runs/run_0003
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    """Return the policy server with one parameter file and the run it serves."""
    params = LaunchConfiguration('params_file')
    return LaunchDescription([
        DeclareLaunchArgument(
            'params_file',
            description='the ROS parameter file every poem_ros node reads',
            default_value=PathJoinSubstitution(
                [FindPackageShare('poem_ros'), 'config', 'pendulum.yaml']
            ),
        ),
        DeclareLaunchArgument(
            'actor',
            default_value='',
            description='a run directory to serve (empty: wait for the learner to announce one)',
        ),
        DeclareLaunchArgument('namespace', default_value='', description='namespace of the node'),
        Node(
            package='poem_ros',
            executable='policy_server',
            name='policy_server',
            namespace=LaunchConfiguration('namespace'),
            parameters=[params, {'policy_server.actor': LaunchConfiguration('actor')}],
            output='screen',
        ),
    ])
