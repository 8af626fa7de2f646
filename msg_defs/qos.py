"""QoS profiles per topic, with the reason for each choice."""
from __future__ import annotations

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

# Measurements and commands: every sample matters to a predictive controller and to lockstep
# co-simulation, so RELIABLE; a short KEEP_LAST queue because a stale sample is worth less than a
# fresh one (the controller uses the sample time carried in the message). VOLATILE: a late joiner
# must not act on old samples. No deadline/liveliness: a deadline offered by a subscriber would
# make it incompatible with publishers using default QoS (they offer an infinite deadline).
MEASUREMENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
COMMAND_QOS = MEASUREMENT_QOS

# Publishers keep a deeper history than subscribers read: a RELIABLE writer can only repair what it
# still holds, and a late-matching reader (the recorder) in a lockstep run at hundreds of samples
# per second otherwise lost the first samples (seen: 33 of 601 missing from a bag with depth 10).
MEASUREMENT_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.VOLATILE)
COMMAND_PUB_QOS = MEASUREMENT_PUB_QOS

# Events are rare and must all arrive, also to a recorder that starts a little late.
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)

# A recorder must not drop at 1 kHz during stalls: KEEP_LAST 10 was measured to drop on this
# machine; depth 1000 covers a one-second stall at 1 kHz.
RECORDER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)

# /clock: rclpy's TimeSource subscribes with depth 1 BEST_EFFORT; a RELIABLE publisher is
# compatible with it (and with RELIABLE recorders).
CLOCK_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)

DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
