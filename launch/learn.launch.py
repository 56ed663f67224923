"""
Learn an actor from bags.

The learner node (learner.bags at start, every finished bag of learner.bag_dir on ~/learn),
announcing each new actor on ~/policy.

ros2 launch poem_ros learn.launch.py params_file:=my_robot.yaml
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    """Return the learner with one parameter file."""
    params = LaunchConfiguration('params_file')
    return LaunchDescription([
        DeclareLaunchArgument(
            'params_file',
            description='the ROS parameter file every poem_ros node reads',
            default_value=PathJoinSubstitution(
                [FindPackageShare('poem_ros'), 'config', 'pendulum.yaml']
            ),
        ),
        DeclareLaunchArgument('namespace', default_value='', description='namespace of the node'),
        Node(
            package='poem_ros',
            executable='learner',
            name='learner',
            namespace=LaunchConfiguration('namespace'),
            parameters=[params],
            output='screen',
        ),
    ])
