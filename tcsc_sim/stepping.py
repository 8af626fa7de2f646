"""The command protocol of a plant stepped by a remote controller (lockstep or realtime).

A :class:`SteppingSession` wraps a Simulator and decides, sample by sample, which susceptance
command is held over the next interval (zero-order hold, Section 3.2):

* ``lockstep``: sample k is emitted, then the session waits for the command naming sample k
  (or until ``command_timeout_s`` of wall time, then holds the last valid command and counts a
  miss) before it advances. Deterministic.
* ``realtime``: samples advance on the wall clock every h / ``realtime_factor``; the latest valid
  command is applied when it arrives (a late one still applies, one older than the last applied
  is ignored and counted ``stale``).

Command acceptance: a command must name the TCSCs of the plant, carry finite values and name a
sample that was emitted (``rejected`` otherwise) and newer than the last one applied (``stale``
otherwise). Watchdog: after ``watchdog_samples`` consecutive samples without a valid command the
TCSCs return to nominal compensation (u = 0) and a ``watchdog_nominal`` event is emitted once.
The run ends at the scenario duration with a ``scenario_end`` event.

Threats (issue 17): two different commands for one sample are a conflict (``conflicts``, a
``command_conflict`` event once per episode). While a threat is engaged — a conflict within the
last ``conflict_hold_samples`` samples, or :meth:`set_threat` (the node's publisher watch) — the
``on_intrusion`` policy decides what is applied: ``nominal`` (u = 0), ``hold`` (the command held
when the threat began) or ``alarm`` (commands apply as usual). Commands still advance a lockstep
run; the ones not applied are counted ``overridden``.

The session does no I/O: samples and events go to the ``on_sample`` / ``on_event`` callbacks (a
ROS node publishes them), log lines to ``log``; wall time comes from ``clock``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from tcsc_sim.plant import PlantDescription
from tcsc_sim.sample import Sample
from tcsc_sim.routines.latency import StepTimer

MODES = ('lockstep', 'realtime')
ON_INTRUSION = ('alarm', 'nominal', 'hold')
#: Commands remembered per sample for the conflict check.
CONFLICT_MEMORY = 128
#: Wall time the start condition must hold before sample 0 goes out (both ends of every match set up).
START_SETTLE_S = 0.2
#: Re-emissions of sample 0 when no command answers it (a matched subscriber may still miss it).
START_RETRIES = 3


@dataclass(frozen=True)
class GridEvent:
    """An event for the ``grid/events`` topic: its name (msg_defs.EVENT_CODES), time and sample."""

    name: str
    t_s: float
    k: int
    bus_from: int = 0
    bus_to: int = 0


def _ignore(*_: Any) -> None:
    return None


class SteppingSession:
    """One run of ``sim`` under the lockstep or realtime command protocol.

    Parameters
    ----------
    sim : Simulator
        The plant (tcsc_sim.simulator.Simulator); it is reset here.
    mode : {'lockstep', 'realtime'}
    command_timeout_s : float
        Lockstep: wall time to wait for the command of the current sample.
    watchdog_samples : int
        Consecutive samples without a valid command before nominal compensation.
    realtime_factor : float
        Realtime: simulated seconds per wall second.
    start_timeout_s : float
        Wall time after which the run starts even if the start condition never held.
    keep_history : bool
        Keep every emitted sample in :attr:`history` (for :meth:`trajectory`).
    on_sample, on_event : callable, optional
        Receive each emitted :class:`~tcsc_sim.sample.Sample` / :class:`GridEvent`, in order.
    log : callable, optional
        ``log(level, text, throttled)`` with level 'info' or 'warning'; ``throttled`` marks
        lines that may repeat every sample.
    clock : callable, optional
        Wall clock in seconds (default ``time.monotonic``).
    """

    def __init__(self, sim: Any, mode: str = 'lockstep', *, command_timeout_s: float = 2.0,
                 watchdog_samples: int = 30, realtime_factor: float = 1.0, start_timeout_s: float = 10.0,
                 keep_history: bool = False, on_sample: Callable[[Sample], None] | None = None,
                 on_event: Callable[[GridEvent], None] | None = None,
                 log: Callable[[str, str, bool], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, on_intrusion: str = 'nominal',
                 conflict_hold_samples: int = 30) -> None:
        if mode not in MODES:
            raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
        if on_intrusion not in ON_INTRUSION:
            raise ValueError(f'on_intrusion must be one of {ON_INTRUSION}, got {on_intrusion!r}')
        self.on_intrusion = on_intrusion
        self.conflict_hold_samples = int(conflict_hold_samples)
        self.conflicts = 0
        self.overridden = 0
        self.threat_engagements = 0
        self._threat_external = False
        self._conflict_until = -1
        self._in_conflict = False
        self._threat_on = False
        self._hold_u = None
        self._seen_cmds: dict[int, tuple[float, ...]] = {}
        self.sim = sim
        self.mode = mode
        self.command_timeout_s = float(command_timeout_s)
        self.watchdog_samples = int(watchdog_samples)
        self.realtime_factor = float(realtime_factor)
        self.start_timeout_s = float(start_timeout_s)
        self.keep_history = bool(keep_history)
        self._on_sample = on_sample or _ignore
        self._on_event = on_event or _ignore
        self._log = log or _ignore
        self._clock = clock

        self.rejected = 0
        self.stale = 0
        self.missed = 0          # lockstep: command deadline passed; realtime: samples emitted late
        self.late = 0            # realtime: no new command by the next sample
        self.watchdog_trips = 0
        self.start_retries = 0
        self.watchdog_active = False
        self.started = False
        self.done = False
        self.lost_synchronism_at_s: float | None = None
        self.latency = StepTimer()          # sample emitted -> its command received (wall ms)
        self.period = StepTimer()           # realtime: wall interval between ticks (ms)
        self.history: list[dict[str, Any]] = []

        self.sample: Sample = sim.reset()
        self.plant = PlantDescription.from_simulator(sim, self.sample)
        self.n_samples = int(round(float(sim.scenario.duration_s) / sim.h_s))
        self.held_u = np.zeros(self.plant.n_tcsc)
        self._hold_u = self.held_u.copy()
        self.last_command_sample = -1
        self._samples_without_cmd = 0
        self._pending: tuple[int, np.ndarray] | None = None
        self._pending_events = sim.scenario.switching_events()
        self._emitted_at: dict[int, float] = {}
        self._t_start = clock()
        self._t_wait = 0.0
        self._t_last_tick: float | None = None
        self._ready_since: float | None = None

    # -- commands ----------------------------------------------------------------------------
    def reject(self, reason: str) -> None:
        """Count a command that could not be decoded (the caller's check failed)."""
        self.rejected += 1
        self._log('warning', f'rejected command ({self.rejected} so far): {reason}', True)

    def receive_command(self, k: int, u: Any, tcsc_ids: tuple[int, ...] | None = None) -> str:
        """Offer the command ``u`` for sample ``k``; returns 'accepted', 'stale' or 'rejected'.

        In lockstep an accepted command for the current sample advances the plant at once.
        """
        u = np.asarray(u, dtype=float).reshape(-1)
        if tcsc_ids is not None and tuple(tcsc_ids) != self.plant.tcsc_ids:
            self.reject(f'TCSCs {tuple(tcsc_ids)} are not the plant\'s {self.plant.tcsc_ids}')
            return 'rejected'
        if u.size != self.plant.n_tcsc or not np.all(np.isfinite(u)):
            self.reject(f'{u.tolist()} is not {self.plant.n_tcsc} finite value(s)')
            return 'rejected'
        if k <= self.sample.k:
            self._check_conflict(k, u)
        if k <= self.last_command_sample:
            self.stale += 1
            return 'stale'
        if k > self.sample.k:
            self.rejected += 1
            self._log('warning', f'rejected command for future sample {k} (current sample {self.sample.k})', True)
            return 'rejected'
        t_emitted = self._emitted_at.pop(k, None)
        if t_emitted is not None:
            self.latency.add((self._clock() - t_emitted) * 1e3)
        self._pending = (k, u.copy())
        if self.mode == 'lockstep' and self.started and not self.done and self._take_command(self.sample.k):
            self._watchdog(True)
            self._advance()
        return 'accepted'

    def _take_command(self, for_sample: int | None) -> bool:
        """Adopt the pending command (lockstep: only if it names ``for_sample``)."""
        if self._pending is None:
            return False
        k, u = self._pending
        if for_sample is not None and k != for_sample:
            if k < for_sample:
                self.stale += 1
                self._pending = None
            return False
        self._pending = None
        self.last_command_sample = k
        self._update_threat()
        if self._threat_on and self.on_intrusion != 'alarm':
            self.overridden += 1
            self.held_u = self._guarded_u()
        else:
            self.held_u = u
        self._samples_without_cmd = 0
        if self.watchdog_active:
            self.watchdog_active = False
            self._log('info', 'valid commands again: watchdog released', False)
        return True

    # -- threats -----------------------------------------------------------------------------
    def _check_conflict(self, k: int, u: np.ndarray) -> None:
        vals = tuple(float(x) for x in u)
        first = self._seen_cmds.get(k)
        if first is None:
            self._seen_cmds[k] = vals
            if len(self._seen_cmds) > CONFLICT_MEMORY:
                del self._seen_cmds[next(iter(self._seen_cmds))]
            return
        if first == vals:
            return
        self.conflicts += 1
        self._conflict_until = max(self._conflict_until, self.sample.k + self.conflict_hold_samples)
        if not self._in_conflict:
            self._in_conflict = True
            self._emit_event('command_conflict', 5, 2)
        self._log('warning', f'CONFLICT: two different commands for sample {k}: {list(first)} and '
                             f'{list(vals)} ({self.conflicts} so far); on_intrusion={self.on_intrusion}', True)
        self._update_threat()

    def set_threat(self, active: bool) -> None:
        """The node's publisher watch: an unlisted command publisher is present (or gone)."""
        self._threat_external = bool(active)
        self._update_threat()

    @property
    def threat_engaged(self) -> bool:
        """True while the ``on_intrusion`` policy overrides the commands."""
        return self._threat_on and self.on_intrusion != 'alarm'

    def _guarded_u(self) -> np.ndarray:
        if self.on_intrusion == 'hold':
            return self._hold_u.copy()
        return np.zeros(self.plant.n_tcsc)

    def _update_threat(self) -> None:
        conflict = self.sample.k <= self._conflict_until
        if self._in_conflict and not conflict:
            self._in_conflict = False
        on = self._threat_external or conflict
        if on and not self._threat_on:
            self._threat_on = True
            self.threat_engagements += 1
            self._hold_u = self.held_u.copy()
            if self.on_intrusion != 'alarm':
                self.held_u = self._guarded_u()
                self._log('warning', f'threat: on_intrusion={self.on_intrusion}, applying '
                                     f'{self.held_u.tolist()} until it is gone', False)
        elif not on and self._threat_on:
            self._threat_on = False
            self._log('info', 'threat gone: commands apply again', False)

    def emit_event(self, name: str, bus_from: int = 0, bus_to: int = 0) -> None:
        """Emit an event (e.g. the node's intrusion alarm) stamped with the current sample."""
        self._emit_event(name, bus_from, bus_to)

    def _watchdog(self, got_command: bool) -> None:
        if got_command:
            return
        self._samples_without_cmd += 1
        if self._samples_without_cmd >= self.watchdog_samples and not self.watchdog_active:
            self.watchdog_active = True
            self.watchdog_trips += 1
            self.held_u = np.zeros(self.plant.n_tcsc)
            self._emit_event('watchdog_nominal')
            self._log('warning', f'no valid command for {self._samples_without_cmd} samples: '
                                 'nominal compensation (u = 0)', False)

    # -- samples -----------------------------------------------------------------------------
    def _emit_event(self, name: str, bus_from: int = 0, bus_to: int = 0, t_s: float | None = None) -> None:
        self._on_event(GridEvent(name, self.sample.t_s if t_s is None else t_s, self.sample.k, bus_from, bus_to))

    def _emit_sample(self, s: Sample) -> None:
        self._on_sample(s)
        if s.lost_synchronism and self.lost_synchronism_at_s is None:
            self.lost_synchronism_at_s = s.t_s
            self._emit_event('lost_synchronism')
        self._emitted_at[s.k] = self._clock()
        if len(self._emitted_at) > 256:
            self._emitted_at.pop(min(self._emitted_at))
        if self.keep_history:
            self.history.append({'k': s.k, 't_s': s.t_s, 'rel_angles_rad': s.rel_angles_rad.tolist(),
                                 'speeds_pu': s.speeds_pu.tolist(), 'u_pu': s.u_pu.tolist(),
                                 'tcsc_phasors': np.asarray(s.tcsc_phasors).tolist()})

    def _advance(self) -> None:
        self._update_threat()
        t_from = self.sample.t_s
        t_to = t_from + self.sim.h_s
        # Scenario events taking effect in [t_from, t_to), stamped with their own time and the
        # index of the sample that starts the interval.
        while self._pending_events and self._pending_events[0][0] < t_to - 1e-12:
            t_ev, name, a, b = self._pending_events.pop(0)
            self._emit_event(name, a, b, t_s=max(t_ev, t_from))
        self.sample = self.sim.step(self.held_u)
        self._emit_sample(self.sample)
        if self.sample.k >= self.n_samples:
            self._finish()
            return
        self._t_wait = self._clock()

    def _finish(self) -> None:
        self.done = True
        self._emit_event('scenario_end')
        self._log('info', f'scenario finished at t = {self.sample.t_s:.3f} s after '
                          f'{self._clock() - self._t_start:.2f} s wall; missed {self.missed}, rejected '
                          f'{self.rejected}, stale {self.stale}, clamped {self.sim.clamped_commands}, '
                          f'watchdog trips {self.watchdog_trips}', False)

    # -- start and ticks ---------------------------------------------------------------------
    def start(self) -> None:
        """Emit sample 0 (the wall clock of the run starts now)."""
        self.started = True
        self._t_start = self._clock()
        self._emit_sample(self.sample)
        self._t_wait = self._clock()

    def _waiting(self, ready: Callable[[], bool]) -> bool:
        """True while the run has not started or is over; starts it once ``ready()`` has held
        for START_SETTLE_S (or ``start_timeout_s`` has passed)."""
        if self.done:
            return True
        if self.started:
            return False
        now = self._clock()
        timed_out = now - self._t_start > self.start_timeout_s
        if not (timed_out or ready()):
            self._ready_since = None
        elif self._ready_since is None:
            self._ready_since = now
        elif now - self._ready_since >= START_SETTLE_S or timed_out:
            self.start()
        return True

    def tick(self, ready: Callable[[], bool] = lambda: True) -> None:
        """Timer callback: start-up, then the lockstep deadline or the realtime clock.

        ``ready()`` is the start condition (e.g. every controller is connected).
        """
        if self._waiting(ready):
            return
        if self.mode == 'lockstep':
            self._lockstep_tick()
        else:
            self._realtime_tick()

    def _lockstep_tick(self) -> None:
        """The command deadline; a timely command advances from receive_command."""
        if self._clock() - self._t_wait < self.command_timeout_s:
            return
        if self.sample.k == 0 and self.start_retries < START_RETRIES:
            self.start_retries += 1
            self.history.clear()
            self._emit_sample(self.sample)
            self._t_wait = self._clock()
            return
        self.missed += 1
        self._log('warning', f'no command for sample {self.sample.k} within {self.command_timeout_s} s '
                             f'({self.missed} missed): holding the last command', True)
        self._watchdog(False)
        self._advance()

    def _realtime_tick(self) -> None:
        now = self._clock()
        if self._t_last_tick is not None:
            self.period.add((now - self._t_last_tick) * 1e3)
        self._t_last_tick = now
        # The plant follows the wall clock: timers skip (not queue) missed periods, so a late tick
        # advances every sample that is due, holding the command; the extra ones are counted as
        # missed (their measurements went out late).
        due = int((now - self._t_start) * self.realtime_factor / self.sim.h_s + 1e-9)
        steps = max(1, due - self.sample.k)
        self.missed += steps - 1
        for _ in range(steps):
            got = self._take_command(None)
            if not got:
                self.late += 1
            self._watchdog(got)
            self._advance()
            if self.done:
                return

    # -- reporting ---------------------------------------------------------------------------
    def counters(self) -> dict[str, Any]:
        """Counters of the run (diagnostics and the trajectory file)."""
        return {'samples': self.sample.k, 'sim_time_s': self.sample.t_s, 'missed': self.missed, 'late': self.late,
                'rejected': self.rejected, 'stale': self.stale,
                'clamped': int(self.sim.clamped_commands), 'watchdog_trips': self.watchdog_trips,
                'start_retries': self.start_retries, 'finished': self.done,
                'on_intrusion': self.on_intrusion, 'conflicts': self.conflicts, 'overridden': self.overridden,
                'threat_engaged': self.threat_engaged, 'threat_engagements': self.threat_engagements,
                'watchdog_active': self.watchdog_active, 'mode': self.mode,
                'lost_synchronism_at_s': self.lost_synchronism_at_s,
                'u_min_pu': [float(x) for x in self.plant.u_min],
                'u_max_pu': [float(x) for x in self.plant.u_max],
                'wall_time_s': self._clock() - self._t_start,
                **{f'latency_{k}': v for k, v in self.latency.stats().items()},
                **({f'period_{k}': v for k, v in self.period.stats().items()} if self.mode == 'realtime' else {})}

    def trajectory(self) -> dict[str, Any]:
        """The run as a JSON-serializable dict: counters, plant data and :attr:`history`."""
        return {'counters': self.counters(), 'h_s': self.sim.h_s, 'machine_ids': list(self.plant.machine_ids),
                'angle_ids': list(self.plant.angle_ids),
                'u_min': np.asarray(self.sim.u_min).tolist(), 'u_max': np.asarray(self.sim.u_max).tolist(),
                'scenario': self.sim.scenario.to_dict(), 'samples': self.history}


def audience_ready(listener_names: set[str], discovered: int, matched: int,
                   wait_for_nodes: set[str]) -> bool:
    """Whether a publisher may send its first sample: each of its ``discovered`` listeners is
    matched (a RELIABLE writer delivers nothing to a reader it has not matched yet) and every node
    of ``wait_for_nodes`` is among them (``listener_names``)."""
    return matched >= discovered and wait_for_nodes <= listener_names


def ready_to_start(command_publishers: list[tuple[str, str]], matched_command_publishers: int,
                   allows: Callable[[str, str], bool], topics: list[tuple[set, int, bool]],
                   wait_for_nodes: set[str], relays: set[str] = frozenset(),
                   relay_outputs: set[str] = frozenset(),
                   commander_inputs: dict[tuple[str, str], set[str]] | None = None) -> bool:
    """The simulator's start condition from the ROS graph (the node gathers it; no ROS here).

    ``command_publishers``: (namespace, name) of every discovered publisher of the command, of which
    ``matched_command_publishers`` are matched; ``allows(name, ns)``: the allow-list (an intruder
    that joined before the start neither holds the start up nor counts as a controller);
    ``topics``: per measurement/event publisher of the simulator (listeners (ns, name), matched
    subscriber count, is the event topic). Every discovered listener must be matched, the nodes of
    ``wait_for_nodes`` must listen to every topic, and every controller (allowed command publisher)
    must listen to a measurement topic — or, when ``relays`` (node names, e.g. the state estimator)
    are given, to a topic a relay publishes (``relay_outputs``; ``commander_inputs``: the topics each
    controller subscribes to), each relay itself listening to a measurement topic.
    """
    if matched_command_publishers < len(command_publishers):
        return False
    commanders = {c for c in command_publishers if allows(c[1], c[0])}
    if not commanders:
        return False
    listening: set = set()
    relays_listening: set[str] = set()
    for listeners, matched, is_event in topics:
        names = {n for _, n in listeners}
        if not audience_ready(names, len(listeners), matched, wait_for_nodes):
            return False
        if not is_event:
            listening |= commanders & listeners
            relays_listening |= relays & names
    if not relays <= relays_listening:
        return False
    inputs = commander_inputs or {}
    return all(c in listening or (relays and inputs.get(c, set()) & relay_outputs) for c in commanders)


def diagnostic_status(c: dict[str, Any]) -> tuple[bool, bool, str]:
    """(warn, error, message) of the simulator's diagnostics from its counters."""
    warn = bool(c['missed'] or c['rejected'] or c['watchdog_active'])
    error = bool(c['intrusion_active'] or c['threat_engaged'] or c['intrusions'] or c['conflicts'])
    message = 'watchdog: nominal compensation' if c['watchdog_active'] else 'ok'
    if error:
        message = (f"INTRUSION/CONFLICT ({c['intrusions']} intruders, {c['conflicts']} conflicts; "
                   f"on_intrusion={c['on_intrusion']}{', engaged' if c['threat_engaged'] else ''}): "
                   f"{c['last_alarm']}")
    return warn, error, message
