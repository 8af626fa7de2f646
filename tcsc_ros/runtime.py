"""Small rclpy helpers shared by every node: the console-script main loop and diagnostics."""
from __future__ import annotations

import sys
import time
from typing import Any, Callable, Iterable, Sequence

from tcsc_ros.env import apply_network_defaults


class NodeConfigError(ValueError):
    """A node parameter is invalid at start-up (message says what is allowed)."""


EXECUTORS = ('events', 'single')


def make_executor(kind: str | None = None):
    """The executor of a node process: ``TCSC_WAC_EXECUTOR`` = events (default) | single.

    rclpy's EventsExecutor was measured fastest here (about twice the lockstep rate of the
    SingleThreadedExecutor, and about a third of its CPU for the recorder at 1 kHz,
    test/bench/bench_bag.py); it hangs when spun without a timeout, so run_node only ever spins
    with one.
    """
    import os

    kind = kind or os.environ.get('TCSC_WAC_EXECUTOR', 'events')
    if kind not in EXECUTORS:
        raise NodeConfigError(f'TCSC_WAC_EXECUTOR must be one of {EXECUTORS}, got {kind!r}')
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor()


def run_node(make_node: Callable[[], Any], args: Sequence[str] | None = None,
             done: Callable[[Any], bool] | None = None, spin_timeout_s: float = 0.05,
             config_errors: tuple[type[BaseException], ...] = (),
             exit_code: Callable[[Any, Any], int] | None = None) -> int:
    """Console-script main: network defaults, rclpy.init(args), spin until shutdown or ``done(node)``.

    SIGINT and SIGTERM end the spin loop (the node's own handlers, not rclpy's); the node's
    ``close()`` (if any) runs before it is destroyed, so files are flushed. A NodeConfigError, one
    of ``config_errors`` or an invalid parameter (wrong type, out of range) while building the node
    prints the message and returns 2 (no traceback). ``exit_code(node, closed)``, given the return
    value of ``close()``, decides the exit code of a run that ended normally (default 0).
    """
    apply_network_defaults()
    import signal
    import threading

    import rclpy
    from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                                  ParameterException)
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    # Our own SIGINT/SIGTERM handling: a flag the spin loop checks, so that the context is never
    # shut down under a spinning executor (that crashed the EventsExecutor here).
    try:
        rclpy.init(args=list(args) if args is not None else sys.argv,
                   signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 — e.g. an --enclave the keystore does not have
        if not is_security_error(exc):
            raise
        print(f'error: {exc}', file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda signum, frame: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    node = None
    executor = None
    code = 0
    try:
        executor = make_executor()
        node = make_node()
        executor.add_node(node)
        freeze_startup_heap()
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=spin_timeout_s)
            if done is not None and done(node):
                break
    except (NodeConfigError, InvalidParameterTypeException, InvalidParameterValueException,
            ParameterException, *config_errors) as exc:
        hint = (' (a floating-point parameter needs a decimal point, e.g. 5.0)'
                if isinstance(exc, InvalidParameterTypeException) else '')
        print(f'error: {exc}{hint}', file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # noqa: BLE001
        if not is_security_error(exc):
            raise
        # SROS2: ROS_SECURITY_ENABLE with a DDS without the security plugins, a bad keystore ...
        print(f'error: {exc}', file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            closed = close() if close is not None else None
            if exit_code is not None and code == 0:
                code = exit_code(node, closed)
            if executor is not None:
                executor.remove_node(node)  # EventsExecutor aborts if a node dies under it
            node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code


def freeze_startup_heap() -> None:
    """Collect once, then move every object alive now (imports, the node) out of the collector's
    reach (``gc.freeze``), so that the loop's collections only traverse what the loop allocates.

    Measured (test/bench/bench_ros_breakdown.py): without it a full collection of the simulator
    process stalled one lockstep sample by ~100 ms in the middle of a 10 s run.
    """
    import gc

    gc.collect()
    gc.freeze()


def is_security_error(exc: BaseException) -> bool:
    """An rcl/rmw error about DDS-Security (keystore, enclave, missing security plugins)."""
    text = str(exc).lower()
    return 'security' in text or 'enclave' in text


class Throttle:
    """True at most once per ``period_s`` of wall time (for throttled logging)."""

    def __init__(self, period_s: float = 2.0) -> None:
        self.period_s = period_s
        self._last = -float('inf')

    def __call__(self) -> bool:
        now = time.monotonic()
        if now - self._last >= self.period_s:
            self._last = now
            return True
        return False


def diagnostic_array(stamp, name: str, hardware_id: str, values: dict[str, Any],
                     level_warn: bool = False, message: str = 'ok', level_error: bool = False):
    """A diagnostic_msgs/DiagnosticArray with one status carrying ``values`` as key/value strings
    (level ERROR if ``level_error``, else WARN if ``level_warn``, else OK)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    arr = DiagnosticArray()
    arr.header.stamp = stamp
    status = DiagnosticStatus()
    status.level = (DiagnosticStatus.ERROR if level_error else
                    DiagnosticStatus.WARN if level_warn else DiagnosticStatus.OK)
    status.name = name
    status.hardware_id = hardware_id
    status.message = message
    status.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    arr.status = [status]
    return arr


def _fmt(v: Any) -> str:
    if v is None:
        return ''
    if isinstance(v, float):
        return repr(v)  # full precision: bag analysis reads limits and counters back
    if isinstance(v, (list, tuple)):
        return ','.join(_fmt(x) for x in v)
    return str(v)


def write_stats(path: str, data: dict[str, Any]) -> None:
    """Write a node's end-of-run counters (its ``stats_out`` parameter) as JSON; '' = nowhere."""
    if not path:
        return
    import json
    from pathlib import Path

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, default=str))


def check_choice(name: str, value: str, allowed: Iterable[str]) -> str:
    allowed = list(allowed)
    if value not in allowed:
        raise NodeConfigError(f'parameter {name}={value!r} is not one of {allowed}')
    return value
