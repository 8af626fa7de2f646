"""QoS of every contract topic, with the reason for each choice, as plain data.

The contract states the policies; ``tcsc_ros.qos`` turns each ``QosSpec`` into the rclpy
``QoSProfile`` the nodes use (so the contract imports no rclpy).
"""
from __future__ import annotations

from dataclasses import dataclass

RELIABILITIES = ('reliable', 'best_effort')
DURABILITIES = ('volatile', 'transient_local')


@dataclass(frozen=True)
class QosSpec:
    """KEEP_LAST ``depth`` with a reliability and a durability policy (rclpy names, lower case)."""

    depth: int
    reliability: str = 'reliable'
    durability: str = 'volatile'

    def __post_init__(self) -> None:
        if not (isinstance(self.depth, int) and self.depth >= 1):
            raise ValueError(f'QosSpec.depth must be an integer >= 1, got {self.depth!r}')
        if self.reliability not in RELIABILITIES:
            raise ValueError(f'QosSpec.reliability must be one of {RELIABILITIES}, got {self.reliability!r}')
        if self.durability not in DURABILITIES:
            raise ValueError(f'QosSpec.durability must be one of {DURABILITIES}, got {self.durability!r}')


# Measurements and commands: every sample matters to a predictive controller and to lockstep
# co-simulation, so RELIABLE; a short KEEP_LAST queue because a stale sample is worth less than a
# fresh one (the controller uses the sample time carried in the message). VOLATILE: a late joiner
# must not act on old samples. No deadline/liveliness: a deadline offered by a subscriber would
# make it incompatible with publishers using default QoS (they offer an infinite deadline).
MEASUREMENT_QOS = QosSpec(10, 'reliable', 'volatile')
# Commands: the same, but 100 deep. With KEEP_LAST 10 the simulator's reader silently lost a
# command now and then when two writers answered a sample at nearly the same instant (the
# controller and a spoofer, test_security_attack.py): in 5 of 8 loaded runs with a compiled,
# 4x faster four-machine controller (tried, not kept), never with rclpy's SingleThreadedExecutor
# (0 of 6), 0 of 8 at depth 100; no message_lost event, and a direct take found nothing (rclpy's
# EventsExecutor and Fast DDS's unread-count bookkeeping; the mechanism is not pinned down). The
# simulator rejects stale commands by their sample index, so depth costs no freshness here.
COMMAND_QOS = QosSpec(100, 'reliable', 'volatile')

# Publishers keep a deeper history than subscribers read: a RELIABLE writer can only repair what it
# still holds, and a late-matching reader (the recorder) in a lockstep run at hundreds of samples
# per second otherwise lost the first samples (seen: 33 of 601 missing from a bag with depth 10).
MEASUREMENT_PUB_QOS = QosSpec(1000, 'reliable', 'volatile')
COMMAND_PUB_QOS = MEASUREMENT_PUB_QOS

# Events are rare and must all arrive, also to a recorder that starts a little late.
EVENT_QOS = QosSpec(100, 'reliable', 'transient_local')

# A recorder must not drop at 1 kHz during stalls: KEEP_LAST 10 was measured to drop on this
# machine; depth 1000 covers a one-second stall at 1 kHz.
RECORDER_QOS = QosSpec(1000, 'reliable', 'volatile')

# /clock: rclpy's TimeSource subscribes with depth 1 BEST_EFFORT; a RELIABLE publisher is
# compatible with it (and with RELIABLE recorders).
CLOCK_PUB_QOS = QosSpec(1, 'reliable', 'volatile')

DIAGNOSTICS_QOS = QosSpec(10, 'reliable', 'volatile')
