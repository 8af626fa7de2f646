"""The execution engine of the studies: independent simulations, serially or on a Dask cluster.

A study describes its work as a list of *tasks*: a module-level function and, per task, one
picklable argument (a dict of the case name or case object, the scenario and the controller
settings). ``Engine.map`` runs ``fn(task)`` for every task and returns the results in task order,
whichever engine ran them. The results are the same bit for bit: a task is a pure function of its
argument (each builds its own simulator and controller), floats cross process boundaries exactly
(pickle), and every worker process inherits this process's environment (numpy kernel path).

Engines
-------
``Engine(workers=0)``
    Serial, in this process, in task order (debugging; the default of the library functions).
``Engine(workers=N)`` (N >= 1; ``None``: one per core)
    An in-process Dask ``LocalCluster`` of N single-threaded worker processes, every server bound
    to 127.0.0.1, no dashboard. Started on the first ``map`` and kept until ``close()``.
``Engine(scheduler='tcp://HOST:PORT')``
    An existing Dask cluster (``dask scheduler`` / ``dask worker``, docs/screening.md). The package
    must be installed on every worker; what is sent is pickled, so the cluster must be trusted.

Failures: with ``errors='raise'`` (the sweeps) the first exception of a task is raised here, as it
would be serially. With ``errors='row'`` (the screen) each task runs guarded on its worker: an
exception becomes ``Outcome.error`` (``'Type: message'``) and the other tasks complete. A worker
lost mid-task is Dask's business: the scheduler re-runs its tasks on the remaining workers; only a
task that kills ``distributed.scheduler.allowed-failures`` workers comes back as an engine error
(``Outcome.engine_error``). A scheduler that cannot be reached raises ``EngineError`` after
``connect_timeout_s``.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
import time
import traceback
import uuid
from dataclasses import dataclass
from typing import Any, Callable, Sequence

__all__ = ['Engine', 'EngineError', 'Outcome', 'Progress', 'add_engine_arguments', 'engine_from_args',
           'default_workers', 'resolve', 'serial']

#: how long a connection to a given scheduler may take before EngineError (s)
CONNECT_TIMEOUT_S = 6.0


class EngineError(RuntimeError):
    """The engine cannot run the tasks (scheduler unreachable, cluster failed to start)."""


@dataclass
class Outcome:
    """What one task gave: its value, or the error it raised (``'Type: message'``).

    ``engine_error``: the error is the engine's (a task whose workers kept dying), not the task's;
    a resumed screen runs such a task again.
    """

    value: Any = None
    error: str | None = None
    engine_error: bool = False
    traceback: str = ''

    @property
    def ok(self) -> bool:
        return self.error is None


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):     # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _format_error(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f'{type(exc).__name__}: {text[0] if text else ""}'.rstrip(': ').rstrip()


def guarded(fn: Callable[[Any], Any], task: Any) -> Outcome:
    """``fn(task)`` as an Outcome: an exception becomes the outcome's error (runs on the worker)."""
    try:
        return Outcome(fn(task))
    except Exception as exc:            # noqa: BLE001 - reported in the task's row
        return Outcome(None, _format_error(exc), traceback=traceback.format_exc(limit=20))


def _noop(x: Any) -> Any:
    return x


def _call(pair: tuple[Callable[[Any], Any], Any]) -> Any:
    fn, task = pair
    return fn(task)


class Progress:
    """``label: done/total [#####.....] ETA`` on stderr, redrawn in place; only on a terminal."""

    def __init__(self, total: int, label: str = 'tasks', stream=None, enabled: bool | None = None,
                 done: int = 0) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = (bool(getattr(self.stream, 'isatty', lambda: False)()) if enabled is None
                        else enabled)
        self.total, self.label, self.done = int(total), label, int(done)
        self._start_done = self.done
        self._t0 = time.monotonic()
        self._last = 0.0
        self.draw(force=True)

    def update(self, n: int = 1) -> None:
        self.done += n
        self.draw(force=self.done >= self.total)

    def draw(self, force: bool = False) -> None:
        if not self.enabled or self.total <= 0:
            return
        now = time.monotonic()
        if not force and now - self._last < 0.2:
            return
        self._last = now
        frac = self.done / self.total
        width = 30
        bar = '#' * int(round(frac * width))
        ran = self.done - self._start_done
        eta = ''
        if 0 < ran and self.done < self.total:
            eta = f' ETA {(now - self._t0) / ran * (self.total - self.done):.0f} s'
        elif self.done >= self.total:
            eta = f' {now - self._t0:.1f} s'
        self.stream.write(f'\r{self.label}: {self.done}/{self.total} [{bar:<{width}}] {frac:4.0%}{eta}  ')
        if self.done >= self.total:
            self.stream.write('\n')
        self.stream.flush()


class Engine:
    """Runs independent tasks serially or on Dask (see the module docstring).

    Parameters
    ----------
    workers : int or None
        0: serial in this process; N >= 1: a LocalCluster of N worker processes; None: one per
        core. Ignored with ``scheduler``.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://HOST:PORT``).
    connect_timeout_s : float
        Limit for reaching ``scheduler`` (EngineError after it).
    """

    def __init__(self, workers: int | None = 0, scheduler: str | None = None, *,
                 connect_timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        if workers is not None and workers < 0:
            raise EngineError(f'--workers must be >= 0, got {workers}')
        self.scheduler = scheduler or None
        self.workers = default_workers() if workers is None and not self.scheduler else workers
        self.connect_timeout_s = float(connect_timeout_s)
        self._client = None
        self._cluster = None

    # ------------------------------------------------------------------ description
    @property
    def serial(self) -> bool:
        return not self.scheduler and not self.workers

    def describe(self) -> dict[str, Any]:
        """JSON-ready: which engine ran the tasks."""
        if self.serial:
            return {'kind': 'serial'}
        if self.scheduler:
            return {'kind': 'dask', 'scheduler': self.scheduler}
        return {'kind': 'dask-local', 'workers': self.workers}

    # ------------------------------------------------------------------ lifecycle
    def client(self):
        """The Dask client (started on first use; None for the serial engine)."""
        if self.serial:
            return None
        if self._client is None:
            self._start()
        return self._client

    def _start(self) -> None:
        import dask
        from distributed import Client

        if self.scheduler:
            try:
                with dask.config.set({'distributed.comm.timeouts.connect': f'{self.connect_timeout_s}s'}):
                    self._client = Client(self.scheduler, timeout=self.connect_timeout_s,
                                          set_as_default=False)
            except Exception as exc:     # noqa: BLE001 - OSError, TimeoutError, garbage replies
                raise EngineError(f'cannot reach the Dask scheduler at {self.scheduler} within '
                                  f'{self.connect_timeout_s:g} s ({_format_error(exc)}); is '
                                  f'`dask scheduler` running there and the port open?') from None
            return
        from distributed import LocalCluster

        try:
            self._cluster = LocalCluster(n_workers=int(self.workers), threads_per_worker=1,
                                         processes=True, host='127.0.0.1', dashboard_address='127.0.0.1:0',
                                         silence_logs=logging.CRITICAL, scheduler_port=0,
                                         scheduler_kwargs={'dashboard': False})
            self._client = Client(self._cluster, set_as_default=False)
        except Exception as exc:         # noqa: BLE001
            self.close()
            raise EngineError(f'cannot start a local Dask cluster of {self.workers} workers: '
                              f'{_format_error(exc)}') from exc

    def close(self) -> None:
        """Shut down what this engine started (the client; the LocalCluster and its workers)."""
        client, cluster = self._client, self._cluster
        self._client = self._cluster = None
        for obj in (client, cluster):
            if obj is not None:
                try:
                    obj.close()
                except Exception:        # noqa: BLE001 - best effort at shutdown
                    pass

    def __enter__(self) -> 'Engine':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ running
    def map(self, fn: Callable[[Any], Any], tasks: Sequence[Any], *, errors: str = 'raise',
            on_result: Callable[[int, Outcome], None] | None = None,
            priorities: Sequence[float] | None = None, progress: Progress | None = None,
            name: str = 'task') -> list:
        """``fn(task)`` for every task; the results in task order.

        Parameters
        ----------
        fn : callable
            A module-level function (workers import it by name).
        tasks : sequence
            One picklable argument per task.
        errors : 'raise' or 'row'
            'raise': return the values, raise the first task exception. 'row': return Outcomes
            (a task's exception in its ``error``; the others complete).
        on_result : callable, optional
            ``on_result(index, outcome)`` in this process as each task completes (any order).
        priorities : sequence of float, optional
            Higher runs earlier on a cluster (long tasks first shortens the tail).
        progress : Progress, optional
            Updated once per completed task.
        name : str
            Prefix of the Dask task keys.
        """
        if errors not in ('raise', 'row'):
            raise ValueError(f"errors must be 'raise' or 'row', got {errors!r}")
        tasks = list(tasks)
        if not tasks:
            return []
        results: list[Any] = [None] * len(tasks)

        def done(i: int, out: Outcome) -> None:
            results[i] = out if errors == 'row' else out.value
            if on_result is not None:
                on_result(i, out)
            if progress is not None:
                progress.update()

        if self.serial:
            for i, task in enumerate(tasks):
                done(i, guarded(fn, task) if errors == 'row' else Outcome(fn(task)))
            return results
        self._map_dask(fn, tasks, errors, done, priorities, name)
        return results

    def _map_dask(self, fn, tasks, errors, done, priorities, name) -> None:
        from distributed import as_completed

        client = self.client()
        tag = uuid.uuid4().hex[:8]
        futures = {}
        for i, task in enumerate(tasks):
            prio = 0 if priorities is None else priorities[i]
            if errors == 'row':
                fut = client.submit(guarded, fn, task, key=f'{name}-{tag}-{i}', pure=False,
                                    priority=prio, retries=0)
            else:
                fut = client.submit(fn, task, key=f'{name}-{tag}-{i}', pure=False, priority=prio)
            futures[fut.key] = (i, fut)
        try:
            for fut in as_completed([f for _, f in futures.values()], loop=client.loop):
                i = futures[fut.key][0]
                if fut.status == 'finished':
                    value = fut.result()
                    out = value if errors == 'row' else Outcome(value)
                elif errors == 'raise':
                    fut.result()         # raises the task's exception (or KilledWorker)
                    continue             # pragma: no cover
                else:                    # the guard did not run to its end: the engine failed
                    exc = fut.exception()
                    out = Outcome(None, f'engine: {_format_error(exc)}', engine_error=True)
                fut.release()
                done(i, out)
        finally:
            for _, fut in futures.values():
                fut.release()

    def calls(self, pairs: Sequence[tuple[Callable[[Any], Any], Any]], **kw) -> list:
        """``map`` over ``(fn, task)`` pairs of different functions (one batch, one result list)."""
        return self.map(_call, list(pairs), **kw)

    def overhead_probe(self, n: int = 200) -> float:
        """Mean round-trip seconds per no-op task through this engine (scheduling overhead)."""
        self.map(_noop, list(range(min(n, 8))))       # warm-up: workers up, functions imported
        t0 = time.perf_counter()
        self.map(_noop, list(range(n)))
        return (time.perf_counter() - t0) / n


def serial() -> Engine:
    """The serial engine (what the library functions use when given no engine)."""
    return Engine(0)


def resolve(engine: Engine | None) -> Engine:
    """``engine``, or the serial engine for None."""
    return engine if engine is not None else Engine(0)


def add_engine_arguments(parser: argparse.ArgumentParser, *, default_workers_: int | None = None
                         ) -> None:
    """``--workers N`` and ``--scheduler ADDR`` on a study's parser.

    ``default_workers_``: None: one worker per core (the screen); 0: serial (the older sweeps).
    """
    per_core = 'one per core' if default_workers_ is None else str(default_workers_)
    parser.add_argument('--workers', type=int, default=default_workers_, metavar='N',
                        help=f'local Dask worker processes (default {per_core}; 0: serial, in '
                             'this process)')
    parser.add_argument('--scheduler', default='', metavar='tcp://HOST:PORT',
                        help='run on an existing Dask cluster instead (docs/screening.md)')


def engine_from_args(args: argparse.Namespace) -> Engine:
    """The engine ``--workers`` / ``--scheduler`` ask for (EngineError for --workers < 0)."""
    return Engine(getattr(args, 'workers', 0), getattr(args, 'scheduler', '') or None)
