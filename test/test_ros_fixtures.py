"""The shared rclpy fixtures: a fresh Context per test, an executor on it, spin_until."""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys

from ros_helpers import spin_until

TEST_DIR = Path(__file__).resolve().parent


def test_conftest_sets_discovery_env_and_does_not_import_rclpy():
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']
    assert 0 <= int(os.environ['ROS_DOMAIN_ID']) <= 101
    env = {k: v for k, v in os.environ.items()
           if k not in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')}
    code = ('import os, sys; sys.path.insert(0, sys.argv[1]); import conftest; '
            "assert 'rclpy' not in sys.modules; "
            "print(os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'], os.environ['ROS_DOMAIN_ID'])")
    out = subprocess.run([sys.executable, '-c', code, str(TEST_DIR)], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    rng, dom = out.stdout.split()
    assert rng == 'LOCALHOST' and 30 <= int(dom) < 90


def test_pub_sub_round_trip(ros_context, executor):
    from rclpy.node import Node
    from std_msgs.msg import Float64

    pub_node = Node('fixture_pub', context=ros_context)
    sub_node = Node('fixture_sub', context=ros_context)
    got: list[float] = []
    sub_node.create_subscription(Float64, 'fixture_topic', lambda m: got.append(m.data), 10)
    pub = pub_node.create_publisher(Float64, 'fixture_topic', 10)
    executor.add_node(pub_node)
    executor.add_node(sub_node)
    assert spin_until(executor, lambda: pub.get_subscription_count() > 0, timeout=10.0)
    pub.publish(Float64(data=1.5))
    assert spin_until(executor, lambda: got == [1.5], timeout=10.0), got
    pub_node.destroy_node()
    sub_node.destroy_node()


def test_each_test_gets_a_fresh_context(ros_context):
    assert ros_context.ok()


def test_spin_until_times_out(executor):
    assert spin_until(executor, lambda: False, timeout=0.2) is False
