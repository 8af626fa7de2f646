"""tcsc_control.channel.relay: the lockstep and realtime relays without ROS."""
from __future__ import annotations

import numpy as np

from msg_defs import LabelledArray
from tcsc_control.channel.impairment import ImpairmentConfig
from tcsc_control.channel.loop import MeasurementNoise
from tcsc_control.channel.relay import INBOX_LIMIT, LockstepRelay, RealtimeRelay

TOPICS = ('grid/rotor_angles', 'grid/rotor_speeds', 'tcsc/bus_phasors')


def _parts(k: int):
    return [LabelledArray(TOPICS[0], k / 60, k, (2, 3, 4), np.full((3, 1), 0.1)),
            LabelledArray(TOPICS[1], k / 60, k, (1, 2, 3, 4), np.ones((4, 1))),
            LabelledArray(TOPICS[2], k / 60, k, (1,), np.array([[1.0, 0.0, 1.0, 0.0]]))]


class Clock:
    t = 0.0

    def __call__(self):
        return self.t


def _lockstep(cmd_cfg=ImpairmentConfig(), ready=True, **security):
    frames, cmds, clock = [], [], Clock()
    relay = LockstepRelay(TOPICS, ImpairmentConfig(), cmd_cfg, 1 / 60, 0, MeasurementNoise(), answer_timeout_s=1.0,
                          publish_frame=lambda t, k, parts: frames.append((k, parts)) or True,
                          publish_command=lambda t, k, u: cmds.append((k, u.tolist())),
                          downstream_ready=lambda: ready, clock=clock, **security)
    return relay, frames, cmds, clock


def test_lockstep_frame_command_round_trip():
    relay, frames, cmds, _ = _lockstep()
    for p in _parts(0)[:2]:
        relay.measurement(p.topic, p)
    assert frames == []                          # incomplete frame
    relay.measurement(TOPICS[2], _parts(0)[2])
    assert [k for k, _ in frames] == [0] and relay.forwarded == 1 and cmds == []
    relay.command(0.0, 0, np.array([0.2]))
    assert cmds == [(0, [0.2])] and relay.commands_to_plant == 1 and relay.held == 0
    relay.measurement(TOPICS[0], _parts(0)[0])   # an old sample again
    relay.command(0.0, 0, np.array([0.3]))       # and an old command
    assert relay.stale_input == 2


def test_lockstep_controller_timeout_sends_nothing():
    relay, frames, cmds, clock = _lockstep()
    for p in _parts(0):
        relay.measurement(p.topic, p)
    clock.t = 2.0
    relay.tick()
    assert relay.controller_timeouts == 1 and cmds == []


def test_lockstep_lost_command_holds_the_last_one():
    relay, frames, cmds, _ = _lockstep(cmd_cfg=ImpairmentConfig(delay_samples=1))
    for k in range(2):
        for p in _parts(k):
            relay.measurement(p.topic, p)
        relay.command(k / 60, k, np.array([0.1 * (k + 1)]))
    assert cmds == [(0, [0.0]), (1, [0.1])] and relay.held == 1 and relay.counters()['command_age_max_samples'] == 1


def test_lockstep_wrong_command_size_rejected_and_inbox_bounded():
    relay, frames, cmds, _ = _lockstep(ready=False)
    for p in _parts(0):
        relay.measurement(p.topic, p)
    relay.ready_frames.clear()
    relay._downstream_ready = lambda: True
    for p in _parts(1):
        relay.measurement(p.topic, p)
    relay.command(0.0, 1, np.array([0.1, 0.2]))
    assert relay.rejected == 1
    for k in range(2, 200):
        relay.measurement(TOPICS[0], _parts(k)[0])
    assert len(relay.inbox) <= INBOX_LIMIT + 1


def test_realtime_forwards_when_due():
    out, cmds, clock = [], [], Clock()
    relay = RealtimeRelay(TOPICS, ImpairmentConfig(delay_ms=10.0), ImpairmentConfig(), 1 / 60, 0, MeasurementNoise(),
                          publish_measurement=lambda topic, t, k, v, ids: out.append((topic, k)) or True,
                          publish_command=lambda t, k, u: cmds.append(k), clock=clock)
    relay.measurement(TOPICS[1], _parts(3)[1])
    relay.command(0.05, 3, np.array([0.1]))
    relay.tick()
    assert out == [] and cmds == [3]
    clock.t = 0.02
    relay.tick()
    assert out == [(TOPICS[1], 3)] and relay.forwarded == 1
    assert set(relay.counters()) >= {'grid/rotor_speeds.delivered', 'command.delivered', 'rejected'}


# -- security: conflicts and the on_intrusion policy (issue 17) ---------------------------------
def _step(relay, k, u):
    for p in _parts(k):
        relay.measurement(p.topic, p)
    relay.command(k / 60, k, np.array([u]))


def test_lockstep_conflicting_copies_are_conflicts_and_engage_the_policy():
    seen = []
    relay, frames, cmds, _ = _lockstep(conflict_hold_samples=2, on_conflict=lambda topic, k: seen.append((topic, k)))
    _step(relay, 0, 0.2)
    relay.measurement(TOPICS[0], _parts(0)[0])                    # an identical copy: stale, no conflict
    assert relay.conflicts == 0 and relay.stale_input == 1
    forged = LabelledArray(TOPICS[0], 0.0, 0, (2, 3, 4), np.full((3, 1), 0.7))
    relay.measurement(TOPICS[0], forged)                           # a different copy of a relayed sample
    assert relay.conflicts == 1 and seen == [(TOPICS[0], 0)]
    relay.command(0.0, 0, np.array([0.2]))                         # the same command again: no conflict
    relay.command(0.0, 0, np.array([-0.5]))                        # a second, different one
    assert relay.conflicts == 2 and seen == [(TOPICS[0], 0)]       # one event per hold window
    for k in range(1, 5):
        _step(relay, k, 0.3)
    # nominal (default) for samples 1..2 (conflict at 0 + 2 samples), then the controller again
    assert cmds == [(0, [0.2]), (1, [0.0]), (2, [0.0]), (3, [0.3]), (4, [0.3])]
    assert relay.overridden == 2 and not relay.threat_engaged
    c = relay.counters()
    assert c['conflicts'] == 2 and c['overridden'] == 2 and c['on_intrusion'] == 'nominal'


def test_lockstep_intruder_policy_nominal_hold_alarm():
    for policy, expected in (('nominal', [0.1, 0.0, 0.0, 0.4]), ('hold', [0.1, 0.1, 0.1, 0.4]),
                             ('alarm', [0.1, 0.2, 0.3, 0.4])):
        relay, frames, cmds, _ = _lockstep(on_intrusion=policy)
        _step(relay, 0, 0.1)
        relay.set_threat(True)                                     # the watch: an unlisted publisher
        _step(relay, 1, 0.2)
        _step(relay, 2, 0.3)
        relay.set_threat(False)                                    # it left
        _step(relay, 3, 0.4)
        assert [u for _, (u,) in cmds] == expected, policy
        assert relay.overridden == (0 if policy == 'alarm' else 2)


def test_realtime_conflicting_command_engages_the_policy():
    cmds, clock = [], Clock()
    relay = RealtimeRelay(TOPICS, ImpairmentConfig(), ImpairmentConfig(), 1 / 60, 0, MeasurementNoise(),
                          publish_measurement=lambda *a: True, publish_command=lambda t, k, u: cmds.append((k, u.tolist())),
                          clock=clock, conflict_hold_samples=1)
    relay.command(0.0, 5, np.array([0.2]))
    relay.command(0.0, 5, np.array([0.2]))    # a duplicate is no conflict
    relay.tick()
    relay.command(0.0, 5, np.array([-0.5]))
    relay.tick()
    relay.command(0.1, 6, np.array([0.3]))
    relay.command(0.1, 7, np.array([0.3]))
    relay.tick()
    assert relay.conflicts == 1
    assert cmds == [(5, [0.2]), (5, [0.2]), (5, [0.0]), (6, [0.0]), (7, [0.3])]
    relay.measurement(TOPICS[1], _parts(3)[1])
    relay.measurement(TOPICS[1], LabelledArray(TOPICS[1], 3 / 60, 3, (1, 2, 3, 4), np.full((4, 1), 1.01)))
    assert relay.conflicts == 2
