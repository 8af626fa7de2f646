"""SteppingSession (tcsc_sim.stepping): the plant's command protocol without ROS."""
from __future__ import annotations

import numpy as np
import pytest

from tcsc_sim.events import Scenario
from tcsc_sim.simulator import make_simulator
from tcsc_sim.stepping import GridEvent, SteppingSession


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _session(mode='lockstep', duration_s=0.2, fault=True, **kw):
    scen = Scenario.from_options(fault_bus=3 if fault else 0, fault_cycles=3.0 if fault else 0.0,
                                 duration_s=duration_s)
    clock = FakeClock()
    samples: list = []
    events: list[GridEvent] = []
    logs: list = []
    s = SteppingSession(make_simulator('four_machine', scen), mode, clock=clock, on_sample=samples.append,
                        on_event=events.append, log=lambda *a: logs.append(a), **kw)
    return s, clock, samples, events, logs


def test_start_waits_for_ready_then_settles():
    s, clock, samples, _, _ = _session(start_timeout_s=10.0)
    s.tick(lambda: False)
    clock.t = 1.0
    s.tick(lambda: True)          # ready from now on
    clock.t = 1.1
    s.tick(lambda: True)
    assert not s.started and samples == []
    clock.t = 1.25
    s.tick(lambda: True)
    assert s.started and [x.k for x in samples] == [0]


def test_start_timeout_starts_without_ready():
    s, clock, samples, _, _ = _session(start_timeout_s=0.5)
    clock.t = 0.6
    s.tick(lambda: False)
    clock.t = 0.7
    s.tick(lambda: False)
    assert s.started and len(samples) == 1


def test_lockstep_accepts_current_sample_and_advances():
    s, clock, samples, _, _ = _session()
    s.start()
    assert s.receive_command(0, [0.3]) == 'accepted'
    assert s.sample.k == 1 and s.last_command_sample == 0 and float(s.held_u[0]) == 0.3
    assert samples[-1].k == 1 and float(samples[-1].u_pu[0]) == 0.3


def test_command_rejection_rules():
    s, clock, _, _, logs = _session()
    s.start()
    assert s.receive_command(5, [0.1]) == 'rejected'            # a sample not emitted yet
    assert s.receive_command(0, [0.1], tcsc_ids=(7,)) == 'rejected'   # no TCSC 7
    assert s.receive_command(0, [0.1, 0.2]) == 'rejected'       # wrong size
    assert s.receive_command(0, [float('nan')]) == 'rejected'   # non-finite
    s.reject('undecodable')
    assert s.rejected == 5 and s.sample.k == 0
    assert s.receive_command(0, [0.1]) == 'accepted'
    assert s.receive_command(0, [0.2]) == 'stale'               # already applied
    assert s.stale == 1 and s.rejected == 5
    assert all(level == 'warning' for level, _, _ in logs)


def test_lockstep_deadline_holds_last_command_and_counts_miss():
    s, clock, samples, _, _ = _session(command_timeout_s=0.01)
    s.start()
    s.receive_command(0, [0.25])
    clock.t += 0.02
    s.tick()
    assert s.missed == 1 and s.sample.k == 2 and float(samples[-1].u_pu[0]) == 0.25


def test_sample_0_is_sent_again_before_missing():
    s, clock, samples, _, _ = _session(command_timeout_s=0.01, keep_history=True)
    s.start()
    for _ in range(3):
        clock.t += 0.02
        s.tick()
    assert s.start_retries == 3 and s.missed == 0 and [x.k for x in samples] == [0, 0, 0, 0]
    assert len(s.history) == 1      # the history restarts with each repetition
    clock.t += 0.02
    s.tick()
    assert s.missed == 1 and s.sample.k == 1


def test_watchdog_returns_to_nominal_once_and_releases():
    s, clock, samples, events, logs = _session(command_timeout_s=0.01, watchdog_samples=3)
    s.start()
    s.receive_command(0, [0.4])
    for _ in range(5):
        clock.t += 0.02
        s.tick()
    assert s.watchdog_trips == 1 and s.watchdog_active
    assert [e.name for e in events].count('watchdog_nominal') == 1
    assert float(samples[-1].u_pu[0]) == 0.0
    k = s.sample.k
    assert s.receive_command(k, [0.2]) == 'accepted'
    assert not s.watchdog_active and s.watchdog_trips == 1
    assert ('info', 'valid commands again: watchdog released', False) in logs


def test_scenario_events_and_end():
    s, clock, samples, events, _ = _session(duration_s=0.2)
    s.start()
    while not s.done:
        s.receive_command(s.sample.k, [0.0])
    assert s.sample.k == s.n_samples == 12 and samples[-1].k == 12
    names = [e.name for e in events]
    assert names[-1] == 'scenario_end' and 'fault_applied' in names and 'fault_cleared' in names
    on = events[names.index('fault_applied')]
    assert on.k == 0 and on.bus_from == 3
    clear = events[names.index('fault_cleared')]
    assert clear.t_s == pytest.approx(3 / 60) and clear.k == 3   # the sample starting its interval
    assert s.receive_command(s.sample.k, [0.1]) in ('accepted', 'stale')
    assert s.sample.k == 12    # nothing advances after the end


def test_realtime_applies_late_command_and_counts_late_samples():
    s, clock, samples, _, _ = _session('realtime', duration_s=1.0)
    s.start()
    h = s.sim.h_s
    clock.t = h
    s.tick()                                    # no command: late
    assert s.sample.k == 1 and s.late == 1
    assert s.receive_command(0, [0.3]) == 'accepted'   # late (sample 0) but newer than any applied
    clock.t = 2 * h
    s.tick()
    assert s.sample.k == 2 and float(samples[-1].u_pu[0]) == 0.3 and s.late == 1
    assert s.receive_command(0, [0.5]) == 'stale'
    clock.t = 5 * h + 1e-6                      # a tick that comes three periods late
    s.tick()
    assert s.sample.k == 5 and s.missed == 2 and s.late == 4


def test_history_and_trajectory():
    s, clock, _, _, _ = _session(duration_s=0.1, keep_history=True)
    s.start()
    while not s.done:
        s.receive_command(s.sample.k, [0.1])
    assert [h['k'] for h in s.history] == list(range(7))
    assert s.history[1]['u_pu'] == [0.1] and len(s.history[0]['rel_angles_rad']) == 3
    traj = s.trajectory()
    assert traj['samples'] is s.history and traj['angle_ids'] == [2, 3, 4]
    assert traj['counters']['finished'] and traj['counters']['samples'] == 6
    assert traj['counters']['latency_count'] == 6


def test_no_history_unless_asked():
    s, clock, _, _, _ = _session(duration_s=0.05)
    s.start()
    s.receive_command(0, [0.0])
    assert s.history == []


def test_lost_synchronism_event_once():
    scen = Scenario.from_options(fault_bus=3, fault_cycles=30.0, duration_s=3.0)
    events: list[GridEvent] = []
    s = SteppingSession(make_simulator('four_machine', scen), on_event=events.append, clock=FakeClock())
    s.start()
    while not s.done:
        s.receive_command(s.sample.k, [0.0])
    assert [e.name for e in events].count('lost_synchronism') == 1
    assert s.lost_synchronism_at_s is not None


def test_bad_mode_refused():
    with pytest.raises(ValueError, match='mode'):
        SteppingSession(make_simulator('four_machine'), 'fast')


def test_counters_report_limits():
    s, _, _, _, _ = _session()
    c = s.counters()
    assert c['mode'] == 'lockstep' and c['u_min_pu'] == [float(x) for x in np.asarray(s.sim.u_min)]
    assert 'period_count' not in c


# -- threats (issue 17) ----------------------------------------------------------------------
def test_two_different_commands_for_one_sample_are_a_conflict_and_engage_nominal():
    s, clock, samples, events, logs = _session(duration_s=1.0, conflict_hold_samples=5)
    s.start()
    assert s.receive_command(0, [0.3]) == 'accepted'
    assert s.receive_command(0, [0.3]) == 'stale' and s.conflicts == 0      # an identical copy
    assert s.receive_command(0, [-0.5]) == 'stale' and s.conflicts == 1     # another commander
    assert [e.name for e in events if e.name == 'command_conflict'] == ['command_conflict']
    assert s.threat_engaged and float(s.held_u[0]) == 0.0                   # nominal at once
    for _ in range(3):
        s.receive_command(s.sample.k, [0.2])
    assert s.overridden == 3 and all(float(x.u_pu[0]) == 0.0 for x in samples[-3:])
    for _ in range(5):
        s.receive_command(s.sample.k, [0.2])
    assert not s.threat_engaged and float(samples[-1].u_pu[0]) == 0.2       # released after the hold
    c = s.counters()
    assert c['conflicts'] == 1 and c['on_intrusion'] == 'nominal' and c['overridden'] == 6   # samples 1..1+5


@pytest.mark.parametrize('policy,expected', [('nominal', 0.0), ('hold', 0.3), ('alarm', 0.1)])
def test_external_threat_applies_the_policy(policy, expected):
    s, clock, samples, events, _ = _session(duration_s=1.0, on_intrusion=policy)
    s.start()
    s.receive_command(0, [0.3])
    s.set_threat(True)                       # the node's watch: an unlisted publisher
    s.receive_command(1, [0.1])
    s.receive_command(2, [0.1])
    assert float(samples[-1].u_pu[0]) == pytest.approx(expected)
    assert s.sample.k == 3                   # commands still advance the lockstep run
    s.set_threat(False)
    s.receive_command(3, [0.1])
    assert float(samples[-1].u_pu[0]) == 0.1
    assert s.overridden == (0 if policy == 'alarm' else 2) and s.threat_engagements == 1


def test_bad_on_intrusion_refused():
    with pytest.raises(ValueError, match='on_intrusion'):
        _session(on_intrusion='ignore')
