"""The `recorder` node: the layout topics into rosbag2 bags, losing nothing, closing cleanly.

Subscribes ``<ns>/joint_states``, commands, reward and episode with reliable QoS, a deep queue and
``raw=True``, and writes the CDR bytes as they arrive with rosbags into ``recorder.out/bag_NNNN`` (mcap, or sqlite3; zstd with ``recorder.compression``).
Each message is logged at the time its publisher sent it (``recorder.log_time: source``, from the
middleware, so the order topics were published in survives a busy recorder) or at the time the
middleware received it (``received``, as rosbag2 does). A bag appears under its name only once
closed; SIGINT or SIGTERM closes it. With
``recorder.split_size_mb`` or ``recorder.split_duration_s`` it starts the next bag at the first
episode start after the limit, so no episode is cut. Each bag stores the resolved config as
custom data ``poem_ros.config``, so ``poem fit BAG`` needs no config file.

    recorder --ros-args --params-file config/pendulum.yaml -p recorder.out:=bags/pendulum
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, Int64MultiArray

from poem_ros.bags.layout import COMMAND_TYPE, EPISODE_TYPE, JOINT_STATE_TYPE, REWARD_TYPE, topic_names
from poem_ros.bags.writer import CONFIG_KEY, LAYOUT_KEY, LAYOUT_VERSION, BagWriter
from poem_ros.config import dump_config
from poem_ros.nodes.runtime import NODE_OPTIONS, config_from_node, reliable, run_node

__all__ = ['RecorderNode', 'next_bag_path', 'main']

_CLASSES = {JOINT_STATE_TYPE: JointState, COMMAND_TYPE: Float64MultiArray, REWARD_TYPE: Float64,
            EPISODE_TYPE: Int64MultiArray}
_ORDER = (REWARD_TYPE, JOINT_STATE_TYPE, EPISODE_TYPE, COMMAND_TYPE)


def next_bag_path(out: Path) -> Path:
    """``out/bag_NNNN`` with the first index not taken by a bag or an unfinished one."""
    taken = {p.name.removesuffix('.partial') for p in out.glob('bag_*')} if out.is_dir() else set()
    i = 0
    while f'bag_{i:04d}' in taken:
        i += 1
    return out / f'bag_{i:04d}'


class RecorderNode(Node):
    """Raw subscriptions of the four layout topics into a :class:`BagWriter`."""

    def __init__(self, **kwargs: Any) -> None:
        """Read the config, open the first bag and subscribe."""
        super().__init__(kwargs.pop('node_name', 'recorder'), **NODE_OPTIONS, **kwargs)
        self.cfg = config_from_node(self)
        self.opts = self.cfg['recorder']
        self.topics = topic_names(self.cfg)
        self.out = Path(self.opts['out']).expanduser()
        self.out.mkdir(parents=True, exist_ok=True)
        self.bags: list[Path] = []
        self.totals = dict.fromkeys(self.topics.types(), 0)
        self.writer: BagWriter | None = None
        self._split_pending = False
        self._seen_episode_topic = False
        self._stamp_key = f"{self.opts['log_time']}_timestamp"
        self._open_bag()
        types = self.topics.types()
        for msgtype in _ORDER:
            topic = next(t for t, m in types.items() if m == msgtype)
            self.create_subscription(_CLASSES[msgtype], topic, self._callback(topic), reliable(self.opts['queue_depth']),
                                     raw=True)
        self.create_timer(max(0.1, float(self.opts['report_every_s'])), self._report)
        self.get_logger().info(f'recording {", ".join(types)} into {self.out}')

    def _open_bag(self) -> None:
        """Start the next bag in ``recorder.out``."""
        meta = {CONFIG_KEY: dump_config(self.cfg), LAYOUT_KEY: LAYOUT_VERSION,
                'poem_ros.recorder': json.dumps(self.opts)}
        compression = None if self.opts['compression'] == 'none' else self.opts['compression']
        self.writer = BagWriter(next_bag_path(self.out), self.topics, storage=self.opts['storage'],
                                compression=compression, custom_data=meta)
        self.writer.open()
        self._bytes = 0
        self._opened = time.monotonic()

    def _close_bag(self) -> None:
        """Finish the current bag and log what it holds."""
        if self.writer is None:
            return
        writer, self.writer = self.writer, None
        path = writer.close()
        self.bags.append(path)
        counts = ', '.join(f'{t} {n}' for t, n in writer.counts.items())
        self.get_logger().info(f'closed bag {path}: {counts}')

    def _limit_reached(self) -> bool:
        """Whether the current bag is past its size or duration limit."""
        size, duration = self.opts['split_size_mb'], self.opts['split_duration_s']
        return bool((size > 0 and self._bytes >= size * 1e6)
                    or (duration > 0 and time.monotonic() - self._opened >= duration))

    def _split_here(self, topic: str, raw: bytes) -> bool:
        """With a split pending: true at an episode's first state (a state with empty effort), or
        at once when the stream has no episode topic to respect."""
        if topic != self.topics.joint_states:
            return False
        if not self._seen_episode_topic:
            return True
        return len(deserialize_message(raw, JointState).effort) == 0

    def _callback(self, topic: str):
        """The raw-bytes callback of one topic."""
        def write(raw: bytes, info: dict[str, Any]) -> None:
            if self.writer is None:
                return
            if topic == self.topics.episode:
                self._seen_episode_topic = True
            if self._split_pending and self._split_here(topic, raw):
                self._close_bag()
                self._open_bag()
                self._split_pending = False
            self.writer.write(topic, info.get(self._stamp_key) or time.time_ns(), raw)
            self.totals[topic] += 1
            self._bytes += len(raw)
            if not self._split_pending and self._limit_reached():
                self._split_pending = True
        return write

    def _report(self) -> None:
        """Periodic counts, so a long recording shows it is alive."""
        counts = ', '.join(f'{t.rsplit("/", 1)[-1]} {n}' for t, n in self.totals.items())
        self.get_logger().info(f'recorded {counts} ({len(self.bags)} bag(s) closed)')

    def close(self) -> None:
        """Close the open bag (called on shutdown, SIGINT or SIGTERM)."""
        self._close_bag()
        total = sum(self.totals.values())
        self.get_logger().info(f'recorder stopped: {total} message(s) in {len(self.bags)} bag(s) under {self.out}')


def main(args: list[str] | None = None) -> int:
    """Console script ``recorder``."""
    return run_node(RecorderNode, args, __doc__)


if __name__ == '__main__':
    raise SystemExit(main())
