"""Test-wide setup: network safety first, then rclpy fixtures (own Context per test)."""
from __future__ import annotations

import os
import time
from typing import Callable, Iterator

import pytest

# Before anything can import rclpy: stay on loopback, in the suite's own domain (never the
# user's: TCSC_WAC_TEST_DOMAIN_ID chooses it, default 87).
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
# Under pytest-xdist each worker (gw0, gw1, ...) gets a domain 10 lower: the tests derive their
# private domains as (domain % 100) + 1..7, so up to 4 workers never share one (lower, not higher:
# the RTPS ports of domains above ~100 fall into the kernel's ephemeral range).
_WORKER = int(os.environ.get('PYTEST_XDIST_WORKER', 'gw0')[2:] or 0)
TEST_DOMAIN_ID = str(int(os.environ.get('TCSC_WAC_TEST_DOMAIN_ID', '87')) - 10 * _WORKER)
if _WORKER > 3 or int(TEST_DOMAIN_ID) < 0:
    raise pytest.UsageError(f'xdist worker {_WORKER} has no ROS domain block of its own (at most 4 '
                            'workers, TCSC_WAC_TEST_DOMAIN_ID >= 30)')
os.environ['ROS_DOMAIN_ID'] = TEST_DOMAIN_ID
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('MPLBACKEND', 'Agg')


@pytest.fixture
def ros_context() -> Iterator[object]:
    """A fresh, initialized rclpy Context, shut down after the test."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)


@pytest.fixture
def executor(ros_context):
    """A SingleThreadedExecutor on the test's context (always spun with a finite timeout)."""
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        ex.shutdown(timeout_sec=1.0)


def spin_until(executor, predicate: Callable[[], bool], timeout: float = 5.0,
               step: float = 0.01) -> bool:
    """Spin ``executor`` (finite timeouts only) until ``predicate()`` is true or ``timeout`` s pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=step)
    return bool(predicate())


@pytest.fixture
def spin():
    """The spin_until helper as a fixture."""
    return spin_until
