"""The wide-area link between the grid and a remote controller as a relay, without ROS.

``tcsc_channel`` (channel_node.py) translates messages to and from the relays here:

* :class:`LockstepRelay`: deterministic, the semantics and random draws of
  :func:`tcsc_control.channel.loop.run_impaired_loop`. The relay's clock is the plant's sample:
  when the three measurements (rotor angles, speeds, TCSC phasors) of plant sample k are in, their
  frame enters the measurement link at t_k (one PMU frame, lost or delayed as a whole); the frames
  due at t_k go to the controller; the relay waits (``answer_timeout_s`` of wall time) for the
  controller's commands to the frames it released (predicted as the controller node computes: a
  complete frame newer than the last one it used), puts them into the command link and sends the
  plant the newest command the link has delivered by t_k, stamped (t_k, k) — the actuator's
  zero-order hold; with no new command the held one is repeated (``held``). A controller that
  does not answer in time gets nothing sent for that sample (``controller_timeouts``), so the
  plant's own deadline and watchdog stay in charge.
* :class:`RealtimeRelay`: the clock is the wall clock; each measurement topic has its own link
  (seed derived from the seed and the topic name) and messages leave unchanged (header kept) when
  due.

Input that failed validation upstream (decoding, authentication) is counted (``rejected``) and
never forwarded.

Security (issue 17; the node feeds the watch's verdict in with :meth:`_Relay.set_threat`): two
*different* copies of one measurement sample, or two different commands for one sample, are a
``conflict`` (counted, ``on_conflict(topic, k)`` called; the first copy is the one relayed). While
threatened — an unlisted publisher on a consumed topic (``set_threat(True)``) or within
``conflict_hold_samples`` samples after a conflict — ``on_intrusion`` decides what the relay sends
the plant: ``nominal`` (u = 0 in place of the controller's command), ``hold`` (the command sent
before the threat) or ``alarm`` (the controller's command, unchanged); overridden commands are
counted (``overridden``). Measurements are relayed unchanged either way: the controller has its
own watch, and the commands are what moves the TCSC.
"""
from __future__ import annotations

import time
import zlib
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from tcsc_ros.intrusion import POLICIES
from tcsc_control.channel.impairment import ImpairedChannel, ImpairmentConfig
from tcsc_control.channel.loop import MeasurementNoise, command_seed, measurement_seed

#: Incomplete plant samples kept at most (bounded memory when no controller ever appears).
INBOX_LIMIT = 64
#: Samples per topic remembered by the realtime relay's conflict check.
SEEN_LIMIT = 64


class Part(Protocol):
    """A decoded measurement or command (msg_defs.LabelledArray)."""

    t_s: float
    sample: int
    item_ids: tuple[int, ...]

    @property
    def flat(self) -> np.ndarray: ...


def topic_seed(seed: int, topic: str) -> int:
    """Seed of the realtime link of one measurement topic."""
    return (measurement_seed(seed) * 1_000_003 + zlib.crc32(topic.encode())) % (2**63)


class _Relay:
    """Counters and the noise of both relays.

    Parameters
    ----------
    topics : sequence of str
        The measurement topics, in frame order: rotor angles, rotor speeds, TCSC phasors.
    noise : MeasurementNoise
        Additive noise on the measured values (never on the t_s/sample header).
    log : callable, optional
        ``log(text)`` for throttled warnings.
    on_intrusion : str
        ``nominal`` | ``hold`` | ``alarm``: the command sent to the plant while threatened.
    conflict_hold_samples : int
        Samples the policy stays engaged after a conflict.
    on_conflict : callable, optional
        ``on_conflict(topic, k)`` at the first conflict of a hold window (an event, a log line).
    """

    def __init__(self, topics: Sequence[str], noise: MeasurementNoise,
                 log: Callable[[str], None] | None = None, *, on_intrusion: str = 'nominal',
                 conflict_hold_samples: int = 30,
                 on_conflict: Callable[[str, int], None] | None = None) -> None:
        if on_intrusion not in POLICIES:
            raise ValueError(f'on_intrusion must be one of {POLICIES}, got {on_intrusion!r}')
        self.topics = tuple(topics)
        self.noise = noise
        self._log = log or (lambda text: None)
        self.on_intrusion = on_intrusion
        self.conflict_hold_samples = int(conflict_hold_samples)
        self._on_conflict = on_conflict or (lambda topic, k: None)
        self.conflicts = 0
        self.overridden = 0
        self._threat_external = False
        self._conflict_until = -1
        self._threat_on = False
        self._last_sent: np.ndarray | None = None
        self._u_threat: np.ndarray | None = None
        self.rejected = 0
        self.stale_input = 0
        self.forwarded = 0
        self.held = 0
        self.controller_timeouts = 0
        self.commands_to_plant = 0
        self.command_age_max = 0
        self.n_tcsc: int | None = None     # known from the first phasor frame

    def reject(self, what: str, reason: Any) -> None:
        self.rejected += 1
        self._log(f'rejected {what} ({self.rejected} so far): {reason}')

    # -- security ----------------------------------------------------------------------------
    def set_threat(self, on: bool) -> None:
        """The node's publisher watch: True while an unlisted publisher engages the policy."""
        self._threat_external = bool(on)

    def conflict(self, topic: str, k: int) -> None:
        """Two different messages for sample ``k`` of ``topic``."""
        self.conflicts += 1
        first = self._conflict_until < k
        self._conflict_until = max(self._conflict_until, k + self.conflict_hold_samples)
        self._log(f'CONFLICT: two different {topic} messages for sample {k} ({self.conflicts} so far); '
                  f'on_intrusion={self.on_intrusion}')
        if first:
            self._on_conflict(topic, k)

    @property
    def threat_engaged(self) -> bool:
        return self._threat_on

    def _to_plant(self, k: int, u: np.ndarray) -> np.ndarray:
        """The command the plant gets for sample ``k`` given the controller's ``u`` and the policy."""
        on = self.on_intrusion != 'alarm' and (self._threat_external or k <= self._conflict_until)
        if on and not self._threat_on:
            self._u_threat = (np.zeros_like(u) if self._last_sent is None else self._last_sent.copy())
        self._threat_on = on
        if on:
            self.overridden += 1
            u = self._u_threat.copy() if self.on_intrusion == 'hold' else np.zeros_like(u)
        self._last_sent = np.asarray(u, float).copy()
        return u

    def _command_size_ok(self, u: np.ndarray) -> bool:
        if self.n_tcsc is not None and u.size != self.n_tcsc:
            self.reject('command', f'{u.size} TCSC values, the plant has {self.n_tcsc}')
            return False
        return True

    def links(self) -> dict[str, ImpairedChannel]:
        raise NotImplementedError

    def counters(self) -> dict[str, Any]:
        out: dict[str, Any] = {'rejected': self.rejected, 'stale_input': self.stale_input,
                               'forwarded': self.forwarded, 'commands_to_plant': self.commands_to_plant,
                               'held': self.held, 'controller_timeouts': self.controller_timeouts,
                               'command_age_max_samples': self.command_age_max,
                               'conflicts': self.conflicts, 'overridden': self.overridden,
                               'on_intrusion': self.on_intrusion, 'threat_engaged': self._threat_on}
        for name, link in self.links().items():
            for key, value in link.stats().items():
                out[f'{name}.{key}'] = value
        return out


class LockstepRelay(_Relay):
    """The relay clocked by the plant's samples (see the module docstring).

    Parameters
    ----------
    meas_cfg, cmd_cfg : ImpairmentConfig
        The measurement and command links.
    h_s : float
        Control sample (s).
    seed : int
        Seed of both links (the same draws as run_impaired_loop with this seed).
    answer_timeout_s : float
        Wall time to wait for the controller's commands.
    publish_frame : callable
        ``publish_frame(t_s, k, parts) -> bool`` sends one frame to the controller, ``parts`` a
        list of ``(topic, values, item_ids)``; False if it could not be encoded.
    publish_command : callable
        ``publish_command(t_s, k, u)`` sends a command to the plant.
    downstream_ready : callable
        True once a controller listens and publishes commands.
    clock : callable
        Wall clock (s) for the answer timeout.
    """

    def __init__(self, topics: Sequence[str], meas_cfg: ImpairmentConfig, cmd_cfg: ImpairmentConfig, h_s: float,
                 seed: int, noise: MeasurementNoise, *, answer_timeout_s: float,
                 publish_frame: Callable[[float, int, list], bool],
                 publish_command: Callable[[float, int, np.ndarray], None],
                 downstream_ready: Callable[[], bool], log: Callable[[str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, **security: Any) -> None:
        super().__init__(topics, noise, log, **security)
        self.meas_link = ImpairedChannel(meas_cfg, h_s, measurement_seed(seed), 'measurement')
        self.cmd_link = ImpairedChannel(cmd_cfg, h_s, command_seed(seed), 'command')
        self.answer_timeout_s = float(answer_timeout_s)
        self._publish_frame = publish_frame
        self._publish_command = publish_command
        self._downstream_ready = downstream_ready
        self._clock = clock
        self.inbox: dict[int, dict[str, Part]] = {}
        self.ready_frames: list[int] = []
        self._u_hold: np.ndarray | None = None
        self._plant: tuple[float, int] | None = None
        self._last_plant_k = -1
        self._ctrl_last_used = -1
        self._awaiting: set[int] = set()
        self._await_t0 = 0.0
        self._last_cmd_in = -1
        self._last_cmd_u: np.ndarray | None = None
        self._released: dict[int, dict[str, Part]] = {}

    def links(self) -> dict[str, ImpairedChannel]:
        return {'measurement': self.meas_link, 'command': self.cmd_link}

    def measurement(self, topic: str, arr: Part) -> None:
        """One decoded measurement message from the plant."""
        k = arr.sample
        if k <= self._last_plant_k:
            self._check_copy(self._released.get(k, {}), topic, k, arr)
            self.stale_input += 1
            return
        parts = self.inbox.setdefault(k, {})
        if topic in parts:
            self._check_copy(parts, topic, k, arr)
            self.stale_input += 1
            return
        parts[topic] = arr
        if len(parts) == len(self.topics):
            self.ready_frames.append(k)
            self.tick()
        if len(self.inbox) > INBOX_LIMIT:
            del self.inbox[min(self.inbox)]
            self.ready_frames = [j for j in self.ready_frames if j in self.inbox]

    def _check_copy(self, parts: dict[str, Part], topic: str, k: int, arr: Part) -> None:
        old = parts.get(topic)
        if old is not None and (old.item_ids != arr.item_ids or not np.array_equal(old.flat, arr.flat)):
            self.conflict(topic, k)

    def command(self, t_s: float, k: int, u: np.ndarray) -> None:
        """One decoded command from the controller."""
        if not self._command_size_ok(u):
            return
        if k <= self._last_cmd_in or self._plant is None:
            if (k == self._last_cmd_in and self._last_cmd_u is not None
                    and (u.shape != self._last_cmd_u.shape or not np.array_equal(u, self._last_cmd_u))):
                self.conflict('command', k)
            self.stale_input += 1
            return
        self._last_cmd_in = k
        self._last_cmd_u = np.array(u, float)
        self.cmd_link.submit((t_s, k), self._plant[0], values=u)
        if self._awaiting:
            self._awaiting = {j for j in self._awaiting if j > k}
            if not self._awaiting:
                self._deliver_command()

    def tick(self) -> None:
        """Timer callback: the answer timeout, then the next complete frame."""
        if self._awaiting:
            if self._clock() - self._await_t0 > self.answer_timeout_s:
                self.controller_timeouts += 1
                self._log(f'controller did not answer frames {sorted(self._awaiting)} '
                          f'within {self.answer_timeout_s} s')
                self._awaiting = set()
                self._plant = None  # nothing is sent for this sample: the simulator's deadline applies
            return
        # Frames complete in arrival order; one older than the plant's current sample, or trimmed
        # from the inbox, can never be a plant sample any more.
        while self.ready_frames and (self.ready_frames[0] <= self._last_plant_k
                                     or self.ready_frames[0] not in self.inbox):
            self.ready_frames.pop(0)
            self.stale_input += 1
        if not self.ready_frames or not self._downstream_ready():
            return
        k = self.ready_frames.pop(0)
        parts = self.inbox.pop(k)
        for old in [j for j in self.inbox if j < k]:
            del self.inbox[old]
        self._last_plant_k = k
        self._released[k] = parts   # kept a while for the conflict check of late copies
        if len(self._released) > SEEN_LIMIT:
            del self._released[min(self._released)]
        a, w, ph = (parts[t] for t in self.topics)
        if self._u_hold is None:
            self.n_tcsc = len(ph.item_ids)
            self._u_hold = np.zeros(self.n_tcsc)
        t = a.t_s
        self._plant = (t, k)
        frame = np.concatenate([a.flat, w.flat, ph.flat])
        std = self.noise.frame_std(a.flat.size, w.flat.size, len(ph.item_ids)) if self.noise.any else None
        self.meas_link.submit((t, k, a.item_ids, w.item_ids, ph.item_ids), t, values=frame, noise_std=std)
        expected: set[int] = set()
        for dlv in self.meas_link.poll(t):
            t_j, j, ia, iw, ip = dlv.payload
            na, nw = len(ia), len(iw)
            v = dlv.values
            parts_out = [(self.topics[0], v[:na], ia), (self.topics[1], v[na:na + nw], iw),
                         (self.topics[2], v[na + nw:], ip)]
            if not self._publish_frame(t_j, j, parts_out):
                continue
            self.forwarded += 1
            if j > self._ctrl_last_used:   # the controller node computes a complete, newer frame
                self._ctrl_last_used = j
                expected.add(j)
        if expected:
            self._awaiting = expected
            self._await_t0 = self._clock()
        else:
            self._deliver_command()

    def _deliver_command(self) -> None:
        if self._plant is None:
            return
        t, k = self._plant
        arrived = self.cmd_link.poll(t)
        if arrived:
            self._u_hold = np.asarray(arrived[-1].values, float)
            self.command_age_max = max(self.command_age_max, k - int(arrived[-1].payload[1]))
        else:
            self.held += 1
        self._publish_command(t, k, self._to_plant(k, self._u_hold))
        self.commands_to_plant += 1
        self._plant = None


class RealtimeRelay(_Relay):
    """The relay on the wall clock: one link per measurement topic, one for the commands.

    ``publish_measurement(topic, t_s, k, values, item_ids) -> bool`` and
    ``publish_command(t_s, k, u)`` send what is due at :meth:`tick`.
    """

    def __init__(self, topics: Sequence[str], meas_cfg: ImpairmentConfig, cmd_cfg: ImpairmentConfig, h_s: float,
                 seed: int, noise: MeasurementNoise, *,
                 publish_measurement: Callable[[str, float, int, np.ndarray, tuple], bool],
                 publish_command: Callable[[float, int, np.ndarray], None],
                 log: Callable[[str], None] | None = None, clock: Callable[[], float] = time.monotonic,
                 **security: Any) -> None:
        super().__init__(topics, noise, log, **security)
        self.meas_links = {t: ImpairedChannel(meas_cfg, h_s, topic_seed(seed, t), t) for t in self.topics}
        self.cmd_link = ImpairedChannel(cmd_cfg, h_s, command_seed(seed), 'command')
        self._publish_measurement = publish_measurement
        self._publish_command = publish_command
        self._clock = clock
        self._seen: dict[str, dict[int, tuple]] = {}

    def links(self) -> dict[str, ImpairedChannel]:
        return {**self.meas_links, 'command': self.cmd_link}

    def _check_conflict(self, topic: str, k: int, ids: tuple, values: np.ndarray) -> None:
        """Remember what sample ``k`` of ``topic`` carried; a different copy is a conflict (both
        copies are still relayed in realtime: the receivers keep their own checks)."""
        seen = self._seen.setdefault(topic, {})
        old = seen.get(k)
        if old is None:
            seen[k] = (tuple(ids), np.array(values, float))
            if len(seen) > SEEN_LIMIT:
                del seen[min(seen)]
        elif old[0] != tuple(ids) or not np.array_equal(old[1], values):
            self.conflict(topic, k)

    def _noise_std(self, topic: str, n: int) -> np.ndarray | None:
        if not self.noise.any:
            return None
        if topic == self.topics[0]:
            return np.full(n, self.noise.angle_rad)
        if topic == self.topics[1]:
            return np.full(n, self.noise.speed_pu)
        return self.noise.frame_std(0, 0, n)

    def measurement(self, topic: str, arr: Part) -> None:
        self._check_conflict(topic, arr.sample, arr.item_ids, arr.flat)
        self.meas_links[topic].submit((arr.t_s, arr.sample, arr.item_ids), self._clock(),
                                      values=arr.flat, noise_std=self._noise_std(topic, len(arr.item_ids)))

    def command(self, t_s: float, k: int, u: np.ndarray) -> None:
        if self._command_size_ok(u):
            self._check_conflict('command', k, (), u)
            self.cmd_link.submit((t_s, k), self._clock(), values=u)

    def tick(self) -> None:
        now = self._clock()
        for topic in self.topics:
            for dlv in self.meas_links[topic].poll(now):
                t_j, j, ids = dlv.payload
                if self._publish_measurement(topic, t_j, j, dlv.values, ids):
                    self.forwarded += 1
        for dlv in self.cmd_link.poll(now):
            t_j, j = dlv.payload
            self._publish_command(t_j, j, self._to_plant(j, np.asarray(dlv.values, float)))
            self.commands_to_plant += 1
