"""Synthetic runs written straight to a bag (no ROS): fixtures for tests and the analysis benchmark.

The relative angles are a known sum of damped sinusoids after a fault cleared at ``t_clear_s``, so
the analysis' mode fit, peak and settling time can be checked against exact values.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from msg_defs.contract import (EVENT_CODES, GRID_EVENTS, ROTOR_ANGLES, ROTOR_SPEEDS,
                               SUSCEPTANCE_CMD, TCSC_PHASORS, TopicSpec, encode)
from tcsc_control.bag.writer import BagWriter, make_qos, typestore

ARRAY_TYPE = 'std_msgs/msg/Float64MultiArray'
_RELIABLE_VOLATILE = make_qos(history=1, depth=10, reliability=1, durability=2)


def array_cdr(spec: TopicSpec, t_s: float, sample: int, values, item_ids=None) -> bytes:
    """CDR bytes of the contract message (built by msg_defs.encode, serialized by rosbags)."""
    msg = encode(spec, t_s, sample, values, item_ids)
    store = typestore()
    dim_cls = store.types['std_msgs/msg/MultiArrayDimension']
    layout_cls = store.types['std_msgs/msg/MultiArrayLayout']
    arr_cls = store.types[ARRAY_TYPE]
    d = msg.layout.dim[0]
    rmsg = arr_cls(layout=layout_cls(dim=[dim_cls(label=d.label, size=d.size, stride=d.stride)],
                                     data_offset=0),
                   data=np.asarray(msg.data, dtype=np.float64))
    return bytes(store.serialize_cdr(rmsg, ARRAY_TYPE))


@dataclass(frozen=True)
class SyntheticMode:
    freq_hz: float
    damping_ratio: float
    amplitude_rad: float


def angles_at(t: np.ndarray, base_rad: Sequence[float], modes: Sequence[SyntheticMode],
              t_clear_s: float) -> np.ndarray:
    """δ(t): constant ``base`` before t_clear, base + Σ damped cosines after (per machine)."""
    tau = np.clip(t - t_clear_s, 0.0, None)
    y = np.zeros_like(t)
    for m in modes:
        wn = 2 * math.pi * m.freq_hz / math.sqrt(1 - m.damping_ratio ** 2)
        y += m.amplitude_rad * np.exp(-m.damping_ratio * wn * tau) * np.sin(2 * math.pi * m.freq_hz * tau)
    return np.asarray(base_rad)[None, :] + y[:, None] * np.linspace(1.0, 0.5, len(base_rad))[None, :]


def write_synthetic_run(path: str | os.PathLike, *, duration_s: float = 10.0, rate_hz: float = 60.0,
                        t_clear_s: float = 0.05, modes: Sequence[SyntheticMode] = (
                            SyntheticMode(1.0, 0.1, 0.3),), base_rad=(0.3, 0.5, 0.4),
                        lost_synchronism: bool = False, overwrite: bool = False) -> dict:
    """Write a run of ``duration_s`` at ``rate_hz`` (angles, speeds, phasors, command, events).

    Returns the arrays written (t_s, angles, speeds, u) for comparison.
    """
    n = int(round(duration_s * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    delta = angles_at(t, base_rad, modes, t_clear_s)
    speeds = np.hstack([np.ones((n, 1)), 1.0 + np.gradient(delta, t, axis=0) / 377.0])
    u = np.clip(-0.5 * (speeds[:, 1:2] - 1.0) * 377.0, -0.2, 0.2)
    ph = np.column_stack([1.0 + 0.01 * np.sin(t), delta[:, 0] * 0.5, 0.98 + 0 * t, delta[:, 0] * 0.3])
    w = BagWriter(path, overwrite=overwrite)
    for spec in (ROTOR_ANGLES, ROTOR_SPEEDS, TCSC_PHASORS, SUSCEPTANCE_CMD, GRID_EVENTS):
        w.add_topic('/' + spec.name, ARRAY_TYPE, [_RELIABLE_VOLATILE])
    ids = list(range(2, 2 + delta.shape[1]))
    ns = 1_000_000_000
    w.write('/grid/events', 0, array_cdr(GRID_EVENTS, 0.0, 0, [EVENT_CODES['fault_applied'], 3, 0]))
    k_clear = int(round(t_clear_s * rate_hz))
    for k in range(n):
        stamp = int(round(t[k] * ns))
        w.write('/grid/rotor_angles', stamp, array_cdr(ROTOR_ANGLES, t[k], k, delta[k], ids))
        w.write('/grid/rotor_speeds', stamp, array_cdr(ROTOR_SPEEDS, t[k], k, speeds[k]))
        w.write('/grid/tcsc_phasors', stamp, array_cdr(TCSC_PHASORS, t[k], k, ph[k]))
        w.write('/tcsc/susceptance_cmd', stamp + 1000, array_cdr(SUSCEPTANCE_CMD, t[k], k, u[k]))
        if k == k_clear:
            w.write('/grid/events', stamp, array_cdr(GRID_EVENTS, t[k], k,
                                                     [EVENT_CODES['fault_cleared'], 3, 0]))
    if lost_synchronism:
        w.write('/grid/events', int(t[-1] * ns), array_cdr(
            GRID_EVENTS, t[-1], n - 1, [EVENT_CODES['lost_synchronism'], 0, 0]))
    w.close()
    return {'t_s': t, 'rel_angles_rad': delta, 'speeds_pu': speeds, 'u_pu': u}
