"""
The closed loop on the built-in sim.

The policy server drives the sim with a learned actor while the recorder logs it (the bags `poem
fit` learns from again), all under one namespace and one parameter file.

ros2 launch poem_ros closed_loop.launch.py actor:=runs/run_0003 namespace:=robot1
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    """sim, policy_server and recorder, reading one parameter file."""
    params, namespace = LaunchConfiguration('params_file'), LaunchConfiguration('namespace')
    actor = {'policy_server.actor': LaunchConfiguration('actor')}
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
            description='the run directory to serve (empty: wait for the learner to announce one)',
        ),
        DeclareLaunchArgument(
            'namespace', default_value='', description='namespace of every node'
        ),
        Node(
            package='poem_ros',
            executable='sim',
            name='sim',
            namespace=namespace,
            parameters=[params, {'sim.wait_for_commander': True}],  # served from the first step
            output='screen',
        ),
        Node(
            package='poem_ros',
            executable='policy_server',
            name='policy_server',
            namespace=namespace,
            parameters=[params, actor],
            output='screen',
        ),
        Node(
            package='poem_ros',
            executable='recorder',
            name='recorder',
            namespace=namespace,
            parameters=[params],
            output='screen',
        ),
    ])
