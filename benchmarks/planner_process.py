"""What the node benchmarks share: the planner process and a tester node on their DDS domain."""

import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path as PathMsg
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from nco2_ros.ros.tools.bags import Received, Recorder
from nco2_ros.ros.outputs import status_values
from nco2_ros.ros.qos import LATCHED, STATUS_QOS

TIMEOUT = 60.0


class PlannerProcess:
    """The ``planner`` executable with parameter overrides, on a domain limited to this host."""

    def __init__(self, overrides: list[str], prefix: str) -> None:
        self.log_dir = Path(tempfile.mkdtemp(prefix=prefix))
        self.domain = 10 + os.getpid() % 90
        env = {**os.environ, 'ROS_DOMAIN_ID': str(self.domain), 'ROS_LOG_DIR': str(self.log_dir),
               'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
        # This process's own rclpy context must join the same domain.
        os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_LOG_DIR',
                                               'ROS_AUTOMATIC_DISCOVERY_RANGE')})
        self.log = self.log_dir / 'planner.log'
        with open(self.log, 'w') as log:
            self.process = subprocess.Popen(
                [str(Path(sys.executable).with_name('planner')), '--ros-args',
                 *(arg for o in overrides for arg in ('-p', o))],
                env=env, stdout=log, stderr=subprocess.STDOUT)

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            self.process.wait(timeout=TIMEOUT)


class Bench:
    """The planner process and a spinning tester node that records its paths and statuses."""

    def __init__(self, overrides: list[str], name: str) -> None:
        self.planner = PlannerProcess(overrides, f'{name}_')
        self.log_dir = self.planner.log_dir
        self.context = Context()
        rclpy.init(context=self.context, domain_id=self.planner.domain)
        self.node = Node(name, context=self.context)
        # Arrival of the serialized path, what any subscriber gets first: this Python
        # tester's conversion into message objects (about 4 ms for 277 poses) is its own cost.
        # Created before the recorder, whose callbacks the executor runs after this one.
        self._lock = threading.Lock()
        self._path_arrivals: list[float] = []
        self.node.create_subscription(PathMsg, '/planned_path', self._path_arrived, LATCHED,
                                      raw=True)
        self.recorder = Recorder(self.node, {'/planned_path': (PathMsg, LATCHED),
                                             '/plan_status': (DiagnosticArray, STATUS_QOS)})
        self._statuses: list[tuple[Received, dict[str, str]]] = []
        self.publishers = []
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._spinning = threading.Thread(target=self.executor.spin, daemon=True)
        self._spinning.start()

    def _path_arrived(self, _serialized: bytes) -> None:
        arrived = time.monotonic()
        with self._lock:
            self._path_arrivals.append(arrived)

    def path_arrivals(self) -> list[float]:
        """Monotonic receipt times of the planned paths, serialized."""
        with self._lock:
            return list(self._path_arrivals)

    def statuses(self) -> list[tuple[Received, dict[str, str]]]:
        """Return the plan statuses received so far with their values, each parsed once."""
        received = self.recorder.received('/plan_status')
        self._statuses += [(r, status_values(r.message)) for r in received[len(self._statuses):]]
        return self._statuses

    def publisher(self, kind, topic: str, qos):
        self.publishers.append(self.node.create_publisher(kind, topic, qos))
        return self.publishers[-1]

    def connected(self) -> bool:
        """Whether the planner subscribes to every publisher and publishes what is recorded."""
        return self.recorder.matched() and all(
            p.get_subscription_count() for p in self.publishers)

    def close(self) -> None:
        self.planner.stop()
        self.executor.shutdown()
        # The spin must be over before the context goes: a C++ thread of a spin still running
        # at interpreter exit aborts the process ("terminate called without an active
        # exception") after its figures are printed.
        self._spinning.join(TIMEOUT)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def percentiles(values) -> str:
    values = np.asarray(values) * 1e3
    return (f'median {np.median(values):6.1f} ms  p95 {np.percentile(values, 95):6.1f} ms  '
            f'max {values.max():6.1f} ms')
