r"""
The `learner` node: fits POEM to bags in a worker thread and announces each new actor.

Bags come from ``learner.bags`` (fitted at start when ``learner.learn_on_start``) and, on a call
of the ``~/learn`` service (std_srvs/Trigger), from every finished bag under ``learner.bag_dir``
too (the recorder's ``recorder.out``). The fit is :func:`poem_ros.learn.run.fit_bags`, exactly as
``poem fit`` runs it, into ``learner.out_dir/run_NNNN`` (built as ``.partial``, renamed when
complete). Progress (iteration, Ĵ, ‖∇‖, or the reason a fit failed) goes to ``~/progress``
(diagnostic_msgs/DiagnosticArray, transient-local: a late listener hears the last status);
the finished actor's path to ``~/policy`` (std_msgs/String, transient-local). Stopping the node
mid-fit leaves only the ``.partial`` directory: nothing half-written is ever announced.

    learner --ros-args --params-file config/pendulum.yaml \
        -p learner.bags:="['bags/pendulum/bag_0000']"
"""

from __future__ import annotations

from pathlib import Path
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from poem_ros.nodes.runtime import (claim_numbered, config_from_node, latched, NODE_OPTIONS,
                                    run_node)
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

__all__ = ['LearnerNode', 'find_bags', 'main']


def find_bags(root: Path) -> list[Path]:
    """
    Finished rosbag2 bags (directories with metadata.yaml) under ``root``, sorted.

    Unfinished ``.partial`` ones are skipped.
    """
    if not root.is_dir():
        return []
    return sorted(p.parent for p in root.rglob('metadata.yaml')
                  if not any(part.endswith('.partial') for part in p.parts))


class LearnerNode(Node):
    """
    Service and parameters in, progress and actor announcements out.

    The fit runs in a thread.
    """

    def __init__(self, **kwargs: Any) -> None:
        """Read the config, wire the topics and the service, and start a fit if bags are given."""
        super().__init__(kwargs.pop('node_name', 'learner'), **NODE_OPTIONS, **kwargs)
        self.cfg = config_from_node(self)
        self.opts = self.cfg.learner
        self.out_dir = Path(self.opts.out_dir).expanduser()
        self.pub_progress = self.create_publisher(DiagnosticArray, '~/progress', latched())
        self.pub_policy = self.create_publisher(String, '~/policy', latched())
        self.create_service(Trigger, '~/learn', self._on_learn)
        self.runs: list[Path] = []
        self.failures = 0
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self._lock = threading.Lock()
        if self.opts.bags and self.opts.learn_on_start:
            self.start_fit([Path(b) for b in self.opts.bags])

    @property
    def busy(self) -> bool:
        """Whether a fit is running."""
        return self._worker is not None and self._worker.is_alive()

    def bags_now(self) -> list[Path]:
        """``learner.bags`` and the finished bags under ``learner.bag_dir``, without repeats."""
        bags = [Path(b) for b in self.opts.bags]
        if self.opts.bag_dir:
            bags += find_bags(Path(self.opts.bag_dir).expanduser())
        return list(dict.fromkeys(bags))

    def start_fit(self, bags: list[Path]) -> tuple[bool, str]:
        """Start a fit of these bags in the worker thread unless one is running."""
        with self._lock:
            if self.busy:
                return False, 'a fit is already running'
            if not bags:
                return False, 'no bags: set learner.bags or learner.bag_dir (recorder.out)'
            out = claim_numbered(self.out_dir, 'run')
            self._worker = threading.Thread(
                target=self._fit, args=(bags, out), name='poem-fit', daemon=True
            )
            self._worker.start()
        return True, f'fitting {len(bags)} bag(s) into {out}'

    def _on_learn(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Learn from the bags recorded so far."""
        response.success, response.message = self.start_fit(self.bags_now())
        self.get_logger().info(f'~/learn: {response.message}')
        return response

    def _status(self, level: bytes, message: str, values: dict[str, Any]) -> None:
        """One DiagnosticStatus on ~/progress."""
        status = DiagnosticStatus(
            level=level,
            name=f'{self.get_name()}: fit',
            message=message,
            hardware_id=self.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_progress.publish(msg)

    def _fit(self, bags: list[Path], out: Path) -> None:
        """
        Worker: read, fit, announce.

        Every failure is reported on ~/progress, none escapes the thread.
        """
        from poem_ros.learn.estimators import j_hat_label
        from poem_ros.learn.run import fit_bags, progress_figures
        total = self.cfg.gradient_steps
        j_name = j_hat_label(self.cfg.method)
        t0 = time.perf_counter()

        def progress(row: dict[str, Any]) -> None:
            self._status(
                DiagnosticStatus.OK,
                f"iteration {row['iteration']}/{total}",
                {
                    'iteration': row['iteration'],
                    **progress_figures(row),
                    'j_hat_is': j_name,
                    'seconds': round(time.perf_counter() - t0, 3),
                    'run': out,
                },
            )

        try:
            self.get_logger().info(f'reading {len(bags)} bag(s): {", ".join(map(str, bags))}')
            summary = fit_bags(self.cfg, bags, out, self.opts.seed, log=self.get_logger().info,
                               on_iteration=progress, should_stop=self._stop.is_set)
        except InterruptedError:
            self.get_logger().warning(
                f'fit stopped; the unfinished run {out}.partial is not announced'
            )
            return
        # a worker reports any failure (a bug too) instead of dying silently
        except Exception as exc:  # noqa: BLE001
            self.failures += 1
            self.get_logger().error(f'fit failed: {type(exc).__name__}: {exc}')
            self._status(DiagnosticStatus.ERROR, f'fit failed: {exc}', {'run': out})
            return
        actor = out / 'actor.pt2'
        self.runs.append(out)
        self._status(
            DiagnosticStatus.OK,
            'done',
            {'iterations': summary['iterations'], 'j_hat': summary['j_hat'], 'run': out},
        )
        self.pub_policy.publish(String(data=str(actor.resolve())))
        judged = (
            f"{j_name} {summary['j_hat']:.6g}" if summary['j_hat'] is not None else self.cfg.method
        )
        self.get_logger().info(
            f'new actor {actor} ({judged}) announced on {self.pub_policy.topic_name}'
        )

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the running fit (if any) ends; True when none is running."""
        worker = self._worker
        if worker is not None:
            worker.join(timeout)
        return not self.busy

    def close(self) -> None:
        """Stop a running fit at its next iteration and wait for the worker."""
        self._stop.set()
        if not self.wait(timeout=30.0):
            self.get_logger().warning('the fit did not stop within 30 s')


def main(args: list[str] | None = None) -> int:
    """Console script ``learner``."""
    return run_node(LearnerNode, args, __doc__)


if __name__ == '__main__':
    raise SystemExit(main())
