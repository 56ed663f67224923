"""
Record a robot's (or the sim's) layout topics into rosbag2 bags: the recorder node.

ros2 launch poem_ros record.launch.py params_file:=my_robot.yaml namespace:=robot1
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    """Return the recorder with one parameter file (recorder.out, topics.*)."""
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
            executable='recorder',
            name='recorder',
            namespace=LaunchConfiguration('namespace'),
            parameters=[params],
            output='screen',
        ),
    ])
