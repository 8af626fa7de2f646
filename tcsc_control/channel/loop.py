"""The closed loop with a wide-area link in it (offline, no ROS): the lockstep relay's semantics.

Per plant sample k (time t_k):

1. the measurement frame of sample k (rotor angles, speeds, TCSC phasors — one PMU frame, lost or
   delayed as a whole) enters the measurement link at t_k;
2. every frame the link delivers at t_k is handed to the controller, oldest first, unless it is
   older than the newest frame already used (then it is counted ``out_of_order`` and discarded,
   as the controller node does); the controller sees the frame's own t_s and k — a late frame is
   never presented as sample k;
3. each command computed is submitted to the command link at t_k (its delay models the
   computation plus the return telemetry);
4. the actuator holds the last command the command link has delivered by t_k (zero-order hold,
   ``held`` counts the samples at which no new command arrived) and the plant steps with it.

With identity links this is exactly ``run_closed_loop``. ``tcsc_channel`` in lockstep mode does the
same over ROS (same draws for the same seed), so the two can be compared sample by sample.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tcsc_control.channel.impairment import ImpairedChannel, ImpairmentConfig
from tcsc_sim.sample import Sample


@dataclass(frozen=True)
class MeasurementNoise:
    """Standard deviation of the additive noise per measured quantity."""

    angle_rad: float = 0.0
    speed_pu: float = 0.0
    voltage_pu: float = 0.0
    phase_rad: float = 0.0

    def frame_std(self, n_angles: int, n_speeds: int, n_tcsc: int) -> np.ndarray:
        """One std per element of the frame [angles, speeds, phasors (V, θ, V, θ per TCSC)]."""
        ph = np.tile([self.voltage_pu, self.phase_rad, self.voltage_pu, self.phase_rad], n_tcsc)
        return np.concatenate([np.full(n_angles, self.angle_rad), np.full(n_speeds, self.speed_pu), ph])

    @property
    def any(self) -> bool:
        return max(self.angle_rad, self.speed_pu, self.voltage_pu, self.phase_rad) > 0.0


def frame_values(sample: Sample) -> np.ndarray:
    return np.concatenate([np.asarray(sample.rel_angles_rad, float).reshape(-1),
                           np.asarray(sample.speeds_pu, float).reshape(-1),
                           np.asarray(sample.tcsc_phasors, float).reshape(-1)])


def frame_to_sample(values: np.ndarray, k: int, t_s: float, n_angles: int, n_speeds: int, n_tcsc: int,
                    u_pu: np.ndarray) -> Sample:
    v = np.asarray(values, float)
    return Sample(k=int(k), t_s=float(t_s), rel_angles_rad=v[:n_angles].copy(),
                  speeds_pu=v[n_angles:n_angles + n_speeds].copy(),
                  tcsc_phasors=v[n_angles + n_speeds:].reshape(n_tcsc, 4).copy(), u_pu=np.array(u_pu, float))


def measurement_seed(seed: int) -> int:
    return int(seed) * 2 + 0


def command_seed(seed: int) -> int:
    return int(seed) * 2 + 1


@dataclass
class ImpairedRun:
    """The sampled run (row k = plant sample k) and the link counters."""

    t_s: np.ndarray
    rel_angles_rad: np.ndarray
    speeds_pu: np.ndarray
    u_pu: np.ndarray
    stable: bool
    lost_synchronism_at_s: float | None
    computed: int
    held: int
    out_of_order: int
    command_age_samples_max: int
    measurement_stats: dict[str, Any] = field(default_factory=dict)
    command_stats: dict[str, Any] = field(default_factory=dict)
    wall_time_s: float = 0.0

    @property
    def samples(self) -> int:
        return int(self.t_s.shape[0])


def run_impaired_loop(sim, controller, measurement: ImpairmentConfig | None = None,
                      command: ImpairmentConfig | None = None, noise: MeasurementNoise | None = None,
                      seed: int = 0, duration_s: float | None = None, stop_on_loss: bool = False,
                      u_min: np.ndarray | None = None, u_max: np.ndarray | None = None) -> ImpairedRun:
    """Run ``controller`` on ``sim`` through the measurement and command links (see module doc).

    ``controller`` None = nominal compensation. ``u_pu[k]`` is the command held over [t_k, t_k+1].
    """
    measurement = measurement or ImpairmentConfig()
    command = command or ImpairmentConfig()
    noise = noise or MeasurementNoise()
    h = float(sim.h_s)
    meas = ImpairedChannel(measurement, h, seed=measurement_seed(seed), name='measurement')
    cmd = ImpairedChannel(command, h, seed=command_seed(seed), name='command')
    if duration_s is None:
        duration_s = sim.scenario.duration_s
    n_steps = int(round(duration_s / h))
    n_tcsc = int(sim.n_tcsc)
    lo = np.asarray(sim.u_min if u_min is None else u_min, float)
    hi = np.asarray(sim.u_max if u_max is None else u_max, float)
    if controller is not None:
        controller.reset()
    observe = getattr(controller, 'observe_plant_sample', None)
    t0 = time.perf_counter()
    sample = sim.reset()
    n_ang, n_spd = len(sample.rel_angles_rad), len(sample.speeds_pu)
    std = noise.frame_std(n_ang, n_spd, n_tcsc) if noise.any else None
    rows_t, rows_a, rows_w, rows_u = [sample.t_s], [sample.rel_angles_rad], [sample.speeds_pu], []
    u_hold = np.zeros(n_tcsc)
    u_ctrl = np.zeros(n_tcsc)
    last_used = -1
    computed = held = out_of_order = age_max = 0
    lost_at = sample.t_s if sample.lost_synchronism else None
    for _ in range(n_steps):
        if lost_at is not None and stop_on_loss:
            break
        t, k = sample.t_s, sample.k
        if observe is not None:
            observe(k)
        meas.submit((sample.t_s, sample.k), t, values=frame_values(sample), noise_std=std)
        for d in meas.poll(t):
            t_j, j = d.payload
            if j <= last_used:
                out_of_order += 1
                continue
            last_used = j
            if controller is None:
                u = np.zeros(n_tcsc)
            else:
                s = frame_to_sample(d.values, j, t_j, n_ang, n_spd, n_tcsc, u_ctrl)
                u = np.asarray(controller.compute(s), float).reshape(n_tcsc)
                if not np.all(np.isfinite(u)):
                    u = np.zeros(n_tcsc)   # the controller node's fallback
            u_ctrl = np.clip(u, lo, hi)
            computed += 1
            cmd.submit((t_j, j), t, values=u_ctrl)
        arrived = cmd.poll(t)
        if arrived:
            u_hold = arrived[-1].values
            age_max = max(age_max, k - arrived[-1].payload[1])
        else:
            held += 1
        rows_u.append(u_hold.copy())
        sample = sim.step(u_hold)
        rows_t.append(sample.t_s)
        rows_a.append(sample.rel_angles_rad)
        rows_w.append(sample.speeds_pu)
        if lost_at is None and sample.lost_synchronism:
            lost_at = sample.t_s
    rows_u.append(rows_u[-1] if rows_u else u_hold)
    return ImpairedRun(t_s=np.array(rows_t), rel_angles_rad=np.array(rows_a, float),
                       speeds_pu=np.array(rows_w, float), u_pu=np.array(rows_u, float),
                       stable=lost_at is None, lost_synchronism_at_s=lost_at, computed=computed,
                       held=held, out_of_order=out_of_order, command_age_samples_max=age_max,
                       measurement_stats=meas.stats(), command_stats=cmd.stats(),
                       wall_time_s=time.perf_counter() - t0)
