r"""
The `learner` node: fits POEM to bags in a worker thread and announces each new actor.

Bags come from ``learner.bags`` (fitted at start when ``learner.learn_on_start``) and, on a call
of the ``~/learn`` service (std_srvs/Trigger), from every finished bag under ``learner.bag_dir``
too (the recorder's ``recorder.out``). Each bag is read once: its transitions are kept under
``learner.cache`` (default ``learner.out_dir/bag-cache``) and taken from there while the bag's
files and the reading settings are unchanged (:mod:`poem_ros.bags.cache`). The fit is
:func:`poem_ros.learn.run.fit_bags`, exactly as ``poem fit`` runs it, into
``learner.out_dir/run_NNNN`` (built as ``.partial``, renamed when complete). Progress
(iteration, Ĵ, ‖∇‖, or the reason a fit failed) goes to ``~/progress``
(diagnostic_msgs/DiagnosticArray, transient-local: a late listener hears the last status); the
finished actor's path to ``~/policy`` (std_msgs/String, transient-local). Stopping the node mid-fit
leaves only the ``.partial`` directory: nothing half-written is ever announced.

At start the learner names every unfinished run (``*.partial``) in ``learner.out_dir``; a fit whose
config, data and seed are those of one's checkpoint resumes it instead of starting a new run, any
other leaves it as it is, named in one line. A run that cannot be written (a full disk, a
read-only ``out_dir``) fails the fit with one line on ``~/progress`` and in the log naming the
directory and the cause; the node stays up, and ``~/learn`` fits again once the disk has room.

    learner --ros-args --params-file config/pendulum.yaml \
        -p learner.bags:="['bags/pendulum/bag_0000']"
"""

from __future__ import annotations

from pathlib import Path
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from poem_ros.bags.files import find_bags
from poem_ros.core.dataset import Transitions
from poem_ros.errors import PoemError, RunError
from poem_ros.learn.estimators import fit_identity, j_hat_label
from poem_ros.learn.run import fit_bags, progress_figures, signing_key_of, write_failure
from poem_ros.learn.run_dirs import claim_numbered, unfinished_runs
from poem_ros.nodes.runtime import config_from_node, latched, NODE_OPTIONS, run_node
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

__all__ = ['LearnerNode', 'cache_folder', 'main']

SECTIONS = ('system', 'gamma', 'method', 'initial_state', 'behavior', 'data', 'mixture', 'qvalue',
            'transition', 'nopg', 'averager', 'rollout', 'baselines', 'guard', 'policy',
            'optimizer', 'topics', 'learner')
"""The config sections the learner reads (a fit of any method, from bags): the ROS parameters it
declares."""


class LearnerNode(Node):
    """
    Service and parameters in, progress and actor announcements out.

    The fit runs in a thread.
    """

    def __init__(self, **kwargs: Any) -> None:
        """Read the config, wire the topics and the service, and start a fit if bags are given."""
        super().__init__(kwargs.pop('node_name', 'learner'), **NODE_OPTIONS, **kwargs)
        self.cfg = config_from_node(self, SECTIONS)
        self.opts = self.cfg.learner
        self.out_dir = Path(self.opts.out_dir).expanduser()
        self.cache = cache_folder(self.opts.cache, self.out_dir)
        try:
            self._check_signing_key()
        except PoemError:  # a bad key: leave no half-built node in the graph
            self.destroy_node()
            raise
        self.pub_progress = self.create_publisher(DiagnosticArray, '~/progress', latched())
        self.pub_policy = self.create_publisher(String, '~/policy', latched())
        self.create_service(Trigger, '~/learn', self._on_learn)
        self.runs: list[Path] = []
        self.failures = 0
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self._lock = threading.Lock()
        self._name_unfinished()
        if self.opts.bags and self.opts.learn_on_start:
            self.start_fit([Path(b) for b in self.opts.bags])

    def _check_signing_key(self) -> None:
        """Read learner.signing_key once at start (a bad key stops the node in one line)."""
        if signing_key_of(self.cfg, self.out_dir / 'run', self.get_logger().warning) is None:
            self.get_logger().info('runs are not signed (learner.signing_key empty)')
        else:
            self.get_logger().info(f'signing every run with the key in {self.opts.signing_key}')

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

    def _name_unfinished(self) -> None:
        """Name each unfinished run in out_dir in one line (log, and ~/progress when any)."""
        try:
            if not (self.out_dir.is_dir() and any(self.out_dir.glob('*.partial'))):
                return
            found = unfinished_runs(self.out_dir)
        except (OSError, PoemError) as exc:
            why = str(exc) if isinstance(exc, PoemError) else (
                f'cannot read the unfinished runs in {self.out_dir}: {exc.strerror or exc}'
            )
            self.get_logger().error(why)
            self._status(DiagnosticStatus.ERROR, why, {'out_dir': self.out_dir})
            return
        for run in found:
            self.get_logger().warning(
                f'unfinished run {run.describe()}: a fit of the same config, data and seed resumes'
                ' it, any other leaves it as it is'
            )
        if found:
            self._status(
                DiagnosticStatus.WARN,
                f'{len(found)} unfinished run(s) in {self.out_dir}: '
                + '; '.join(run.describe() for run in found),
                {'unfinished': len(found)},
            )

    def start_fit(self, bags: list[Path]) -> tuple[bool, str]:
        """Start a fit of these bags in the worker thread unless one is running."""
        with self._lock:
            if self.busy:
                return False, 'a fit is already running'
            if not bags:
                return False, 'no bags: set learner.bags or learner.bag_dir (recorder.out)'
            self._worker = threading.Thread(
                target=self._fit, args=(bags,), name='poem-fit', daemon=True
            )
            self._worker.start()
        return True, f'fitting {len(bags)} bag(s) into {self.out_dir}'

    def _run_for(self, data: Transitions) -> Path:
        """
        Return the run to fit ``data`` into.

        An unfinished run whose checkpoint is of this very fit (config, data, seed) is resumed;
        else a new ``run_NNNN`` is claimed. Unfinished runs of other fits are left, each named.
        """
        identity = fit_identity(self.cfg, data, self.opts.seed)
        found = unfinished_runs(self.out_dir)
        match = next((u for u in found if u.identity == identity and not u.in_use), None)
        for other in found:
            if other is not match and other.identity is not None:
                self.get_logger().info(
                    f'left {other.describe()} as it is: its checkpoint is of another fit (config,'
                    ' data or seed differ)'
                )
        if match is not None:
            self.get_logger().info(
                f'resuming {match.describe()}: its checkpoint is of this fit (same config, data'
                ' and seed)'
            )
            return match.run
        try:
            return claim_numbered(self.out_dir, 'run')
        except OSError as exc:
            raise RunError(write_failure(self.out_dir, exc)) from None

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

    def _failed(self, message: str, run: Path | str) -> None:
        """Report a failed fit in one line: the log and ~/progress (ERROR)."""
        self.failures += 1
        self.get_logger().error(f'fit failed: {message}')
        self._status(DiagnosticStatus.ERROR, f'fit failed: {message}', {'run': run})

    def _fit(self, bags: list[Path]) -> None:
        """
        Worker: read, choose the run (resume or claim), fit, announce.

        Every failure is reported on ~/progress in one line, none escapes the thread.
        """
        total = self.cfg.gradient_steps
        j_name = j_hat_label(self.cfg.method)
        t0 = time.perf_counter()
        chosen: list[Path] = []

        def choose(data: Transitions) -> Path:
            """Pick the run once the data are read, and remember it."""
            chosen.append(self._run_for(data))
            return chosen[-1]

        def progress(row: dict[str, Any]) -> None:
            """Publish one metrics row on ~/progress."""
            self._status(
                DiagnosticStatus.OK,
                f"iteration {row['iteration']}/{total}",
                {
                    'iteration': row['iteration'],
                    **progress_figures(row),
                    'j_hat_is': j_name,
                    'seconds': round(time.perf_counter() - t0, 3),
                    'run': chosen[-1],
                },
            )

        try:
            self.get_logger().info(f'reading {len(bags)} bag(s): {", ".join(map(str, bags))}')
            summary = fit_bags(self.cfg, bags, choose, self.opts.seed,
                               log=self.get_logger().info, on_iteration=progress,
                               should_stop=self._stop.is_set, cache=self.cache)
        except InterruptedError:
            where = f'{chosen[-1]}.partial' if chosen else f'in {self.out_dir}'
            self.get_logger().warning(
                f'fit stopped; the unfinished run {where} is not announced (a fit of the same'
                ' config, data and seed resumes it)'
            )
            return
        except PoemError as exc:
            self._failed(str(exc), chosen[-1] if chosen else self.out_dir)
            return
        # a worker reports any failure (a bug too) instead of dying silently
        except Exception as exc:  # noqa: BLE001
            first = str(exc).splitlines()[0] if str(exc) else ''
            self._failed(f'{type(exc).__name__}: {first}', chosen[-1] if chosen else self.out_dir)
            return
        out = chosen[-1]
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


def cache_folder(cache: str, out_dir: Path) -> Path | None:
    """Return learner.cache's folder: ``out_dir/bag-cache`` when empty, None when ``none``."""
    if cache == 'none':
        return None
    return Path(cache).expanduser() if cache else out_dir / 'bag-cache'


def main(args: list[str] | None = None) -> int:
    """Console script ``learner``."""
    return run_node(LearnerNode, args, __doc__)


if __name__ == '__main__':
    raise SystemExit(main())
