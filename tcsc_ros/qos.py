"""The rclpy QoS profiles of the contract's ``msg_defs.qos`` specs (one per topic role)."""
from __future__ import annotations

from typing import Any, Sequence

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from msg_defs import qos as spec
from msg_defs.qos import QosSpec

_RELIABILITY = {'reliable': ReliabilityPolicy.RELIABLE, 'best_effort': ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {'volatile': DurabilityPolicy.VOLATILE, 'transient_local': DurabilityPolicy.TRANSIENT_LOCAL}


def profile(s: QosSpec) -> QoSProfile:
    """The rclpy profile of a contract QoS spec (KEEP_LAST ``depth``)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=s.depth,
                      reliability=_RELIABILITY[s.reliability], durability=_DURABILITY[s.durability])


MEASUREMENT_QOS = profile(spec.MEASUREMENT_QOS)
COMMAND_QOS = profile(spec.COMMAND_QOS)
MEASUREMENT_PUB_QOS = profile(spec.MEASUREMENT_PUB_QOS)
COMMAND_PUB_QOS = profile(spec.COMMAND_PUB_QOS)
EVENT_QOS = profile(spec.EVENT_QOS)
RECORDER_QOS = profile(spec.RECORDER_QOS)
CLOCK_PUB_QOS = profile(spec.CLOCK_PUB_QOS)
DIAGNOSTICS_QOS = profile(spec.DIAGNOSTICS_QOS)


def matching_qos(offers: Sequence[Any], base: Any):
    """A subscription QoS (history and depth of ``base``) that matches every offered profile:
    RELIABLE / TRANSIENT_LOCAL only if every publisher offers it (a RELIABLE request does not
    match a BEST_EFFORT publisher; TRANSIENT_LOCAL gets what a latching publisher sent before the
    subscriber joined). No offers: RELIABLE, VOLATILE."""
    reliable = all(p.reliability == ReliabilityPolicy.RELIABLE for p in offers)
    latched = bool(offers) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offers)
    return QoSProfile(history=base.history, depth=base.depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
