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

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tcsc_control.channel.impairment import ImpairedChannel, ImpairmentConfig
from tcsc_sim.sample import Sample
from tcsc_sim.simulator import run_closed_loop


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


class ImpairedLinks:
    """A controller as the plant sees it through the measurement and command links (steps 1-4 of
    the module doc), itself a controller for ``run_closed_loop``: ``compute(sample_k)`` returns
    the command the actuator holds over [t_k, t_k+1].

    ``controller`` None = nominal compensation (its zero commands still travel the command link).
    """

    def __init__(self, sim, controller, measurement: ImpairmentConfig, command: ImpairmentConfig,
                 noise: MeasurementNoise, seed: int, u_min: np.ndarray, u_max: np.ndarray) -> None:
        self.controller = controller
        self.h = float(sim.h_s)
        self.n_tcsc = int(sim.n_tcsc)
        self.measurement, self.command, self.noise, self.seed = measurement, command, noise, int(seed)
        self.lo, self.hi = np.asarray(u_min, float), np.asarray(u_max, float)
        self._observe = getattr(controller, 'observe_plant_sample', None)
        self.reset()

    def reset(self) -> None:
        self.meas = ImpairedChannel(self.measurement, self.h, seed=measurement_seed(self.seed), name='measurement')
        self.cmd = ImpairedChannel(self.command, self.h, seed=command_seed(self.seed), name='command')
        if self.controller is not None:
            self.controller.reset()
        self._std: np.ndarray | None = None
        self._sizes: tuple[int, int] | None = None
        self.u_hold = np.zeros(self.n_tcsc)
        self.u_ctrl = np.zeros(self.n_tcsc)
        self.last_used = -1
        self.computed = self.held = self.out_of_order = self.age_max = 0

    def compute(self, sample: Sample) -> np.ndarray:
        if self._sizes is None:
            self._sizes = (len(sample.rel_angles_rad), len(sample.speeds_pu))
            if self.noise.any:
                self._std = self.noise.frame_std(*self._sizes, self.n_tcsc)
        n_ang, n_spd = self._sizes
        t, k = sample.t_s, sample.k
        if self._observe is not None:
            self._observe(k)
        self.meas.submit((sample.t_s, sample.k), t, values=frame_values(sample), noise_std=self._std)
        for d in self.meas.poll(t):
            t_j, j = d.payload
            if j <= self.last_used:
                self.out_of_order += 1
                continue
            self.last_used = j
            if self.controller is None:
                u = np.zeros(self.n_tcsc)
            else:
                s = frame_to_sample(d.values, j, t_j, n_ang, n_spd, self.n_tcsc, self.u_ctrl)
                u = np.asarray(self.controller.compute(s), float).reshape(self.n_tcsc)
                if not np.all(np.isfinite(u)):
                    u = np.zeros(self.n_tcsc)   # the controller node's fallback
            self.u_ctrl = np.clip(u, self.lo, self.hi)
            self.computed += 1
            self.cmd.submit((t_j, j), t, values=self.u_ctrl)
        arrived = self.cmd.poll(t)
        if arrived:
            self.u_hold = arrived[-1].values
            self.age_max = max(self.age_max, k - arrived[-1].payload[1])
        else:
            self.held += 1
        return self.u_hold.copy()


def run_impaired_loop(sim, controller, measurement: ImpairmentConfig | None = None,
                      command: ImpairmentConfig | None = None, noise: MeasurementNoise | None = None,
                      seed: int = 0, duration_s: float | None = None, stop_on_loss: bool = False,
                      u_min: np.ndarray | None = None, u_max: np.ndarray | None = None) -> ImpairedRun:
    """Run ``controller`` on ``sim`` through the measurement and command links (see module doc):
    ``run_closed_loop`` with the controller wrapped in ``ImpairedLinks``.

    ``controller`` None = nominal compensation. ``u_pu[k]`` is the command held over [t_k, t_k+1].
    """
    links = ImpairedLinks(sim, controller, measurement or ImpairmentConfig(), command or ImpairmentConfig(),
                          noise or MeasurementNoise(), seed,
                          sim.u_min if u_min is None else u_min, sim.u_max if u_max is None else u_max)
    run = run_closed_loop(sim, links, duration_s=duration_s, stop_on_loss=stop_on_loss)
    return ImpairedRun(t_s=run.t_s, rel_angles_rad=run.rel_angles_rad, speeds_pu=run.speeds_pu,
                       u_pu=run.u_pu, stable=run.stable, lost_synchronism_at_s=run.lost_synchronism_at_s,
                       computed=links.computed, held=links.held, out_of_order=links.out_of_order,
                       command_age_samples_max=links.age_max, measurement_stats=links.meas.stats(),
                       command_stats=links.cmd.stats(), wall_time_s=run.wall_time_s)
