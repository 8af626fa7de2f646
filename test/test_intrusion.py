"""The publisher watch and the response policy (tcsc_ros.intrusion), without ROS."""
from __future__ import annotations

import pytest

from tcsc_ros.intrusion import (UNKNOWN_NAME, UNKNOWN_NAMESPACE, AllowList, PublisherWatch, ResponsePolicy,
                                format_gid)

T = '/tcsc/susceptance_cmd'
CTRL = ('tcsc_coordinated_controller', '/', [1, 15, 0, 1])
SPOOF = ('spoofer', '/', [1, 15, 9, 9])


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _watch(allowed=('tcsc_coordinated_controller',), **kw):
    clock = Clock()
    return PublisherWatch(list(allowed), ('tcsc_simulator', '/'), clock=clock, wall_clock=clock, **kw), clock


def test_listed_publisher_is_fine_unlisted_alarms_at_once_and_clears():
    w, clock = _watch()
    assert w.update(T, [CTRL]) == [] and not w.suspicious
    alarms = w.update(T, [CTRL, SPOOF])
    assert [a.kind for a in alarms] == ['intrusion'] and w.suspicious and w.intrusions == 1
    text = alarms[0].text
    assert "'spoofer'" in text and "namespace '/'" in text and '01.0f.09.09' in text
    assert w.update(T, [CTRL, SPOOF]) == [] and w.intrusions == 1          # one alarm per publisher
    assert [a.kind for a in w.update(T, [CTRL])] == ['cleared'] and not w.suspicious
    assert w.counters()['intrusions'] == 1 and w.first_alarm_wall_time == 0.0


def test_second_writer_under_a_listed_name_is_an_impostor():
    w, _ = _watch()
    w.update(T, [CTRL])
    impostor = ('tcsc_coordinated_controller', '/', [1, 15, 7, 7])
    alarms = w.update(T, [CTRL, impostor])
    assert [a.kind for a in alarms] == ['impostor'] and alarms[0].endpoint.gid == '01.0f.07.07'
    # the trusted controller restarts: its old writer goes, the new one is trusted
    assert [a.kind for a in w.update(T, [])] == ['cleared']
    assert w.update(T, [impostor]) == [] and not w.suspicious


def test_unidentified_publisher_is_suspicious_at_once_and_alarms_after_the_grace():
    w, clock = _watch(grace_s=0.5)
    unknown = (UNKNOWN_NAME, UNKNOWN_NAMESPACE, [1, 2, 3])
    assert w.update(T, [unknown]) == [] and w.suspicious        # the policy may engage already
    clock.t = 0.2
    assert w.update(T, [('tcsc_coordinated_controller', '/', [1, 2, 3])]) == [] and not w.suspicious
    w2, clock2 = _watch(grace_s=0.5)
    w2.update(T, [unknown])
    clock2.t = 0.6
    assert [a.kind for a in w2.update(T, [unknown])] == ['unidentified']
    assert [a.kind for a in w2.update(T, [('spoofer', '/', [1, 2, 3])])] == ['intrusion']
    assert w2.intrusions == 1          # the same publisher, now named


def test_trusted_writer_whose_node_name_vanishes_at_shutdown_stays_trusted():
    """At a node's shutdown the graph drops its name before its writers: the same GID, trusted
    under a listed name, then reported as unknown, is no alarm (it was one at the end of a loaded
    scenario run); a new unknown GID still alarms after the grace."""
    w, clock = _watch(grace_s=0.5)
    w.update(T, [CTRL])
    clock.t = 2.0
    going = (UNKNOWN_NAME, UNKNOWN_NAMESPACE, CTRL[2])
    assert w.update(T, [going]) == [] and not w.suspicious and w.intrusions == 0
    assert w.update(T, []) == []
    stranger = (UNKNOWN_NAME, UNKNOWN_NAMESPACE, [1, 15, 5, 5])
    assert w.update(T, [stranger]) == [] and w.suspicious
    clock.t = 2.6
    assert [a.kind for a in w.update(T, [stranger])] == ['unidentified']


def test_own_node_and_wildcard_and_namespaces():
    w, _ = _watch()
    assert w.update(T, [('tcsc_simulator', '/', [4])]) == []
    off, _ = _watch(allowed=['*'])
    assert off.update(T, [SPOOF]) == [] and not off.enabled
    a = AllowList(['tcsc_channel', '/area1/tcsc_coordinated_controller'])
    assert a.allows('tcsc_channel', '/area9') and a.allows('tcsc_coordinated_controller', '/area1')
    assert not a.allows('tcsc_coordinated_controller', '/area2') and not a.allows('x', '/')
    assert format_gid([1, 255]) == '01.ff'


def test_response_policy():
    assert ResponsePolicy('nominal').engaged(True, False)
    assert not ResponsePolicy('nominal', authenticated=True).engaged(True, False)   # tags keep it out
    assert ResponsePolicy('hold', authenticated=True).engaged(False, True)          # a leaked key
    assert not ResponsePolicy('alarm').engaged(True, True)
    with pytest.raises(ValueError):
        ResponsePolicy('ignore')
