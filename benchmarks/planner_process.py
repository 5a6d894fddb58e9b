"""What the node benchmarks share: the planner executable on its own DDS domain, percentiles."""

import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile

import numpy as np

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


def percentiles(values) -> str:
    values = np.asarray(values) * 1e3
    return (f'median {np.median(values):6.1f} ms  p95 {np.percentile(values, 95):6.1f} ms  '
            f'max {values.max():6.1f} ms')
