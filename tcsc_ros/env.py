"""Network safety defaults for every process of the package that starts rclpy."""
from __future__ import annotations

import os

DEFAULT_DISCOVERY_RANGE = 'LOCALHOST'
DEFAULT_DOMAIN_ID = '42'


def apply_network_defaults(domain_id: str | int | None = None,
                           env: dict[str, str] | None = None) -> dict[str, str]:
    """Set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID unless already set.

    Must run before rclpy.init. Works on ``env`` (default: os.environ) and returns it, so that a
    launcher can prepare a child environment. What the user exported always wins.
    """
    target = os.environ if env is None else env
    target.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', DEFAULT_DISCOVERY_RANGE)
    target.setdefault('ROS_DOMAIN_ID', str(DEFAULT_DOMAIN_ID if domain_id is None else domain_id))
    # Pin BLAS to one thread: threaded OpenBLAS inflates control-loop tail latency on small boxes.
    for var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
        target.setdefault(var, '1')
    return target
