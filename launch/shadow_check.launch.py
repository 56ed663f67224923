"""
The deploy check live: a policy server in shadow on the robot's states, and the check beside it.

The server's commands go to ``shadow_topic``, which no controller listens to, one per state
(rate_hz 0) and never cut off for leaving the data (the check reports that itself); shadow_check
pairs them with the robot's joint_states, compares each with the offline actor and checks the
contract, then prints its report and ends (status 1 when a check failed).

ros2 launch poem_ros shadow_check.launch.py params_file:=my_robot.yaml actor:=runs/run_0003
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    """Return the shadow policy server and the shadow check on one parameter file and run."""
    params = LaunchConfiguration('params_file')
    actor = LaunchConfiguration('actor')
    shadow = LaunchConfiguration('shadow_topic')
    namespace = LaunchConfiguration('namespace')
    return LaunchDescription([
        DeclareLaunchArgument(
            'params_file',
            description="the robot's ROS parameter file (its system, topics and policy_server)",
            default_value=PathJoinSubstitution(
                [FindPackageShare('poem_ros'), 'config', 'pendulum.yaml']
            ),
        ),
        DeclareLaunchArgument('actor', default_value='', description='the run directory checked'),
        DeclareLaunchArgument(
            'shadow_topic',
            default_value='shadow/commands',
            description='where the shadow server commands: a topic no controller listens to',
        ),
        DeclareLaunchArgument('states', default_value='500',
                              description='answered states compared before the report'),
        DeclareLaunchArgument('namespace', default_value='', description='namespace of the nodes'),
        Node(
            package='poem_ros',
            executable='policy_server',
            name='policy_server',
            namespace=namespace,
            parameters=[params, {'policy_server.actor': actor, 'topics.commands': shadow,
                                 'policy_server.rate_hz': 0.0,
                                 'policy_server.max_unsupported_s': 0.0}],
            output='screen',
        ),
        Node(
            package='poem_ros',
            executable='shadow_check',
            name='shadow_check',
            namespace=namespace,
            parameters=[params, {'shadow_check.run': actor, 'topics.commands': shadow,
                                 'shadow_check.states': LaunchConfiguration('states')}],
            output='screen',
        ),
    ])
