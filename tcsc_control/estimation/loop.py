"""The closed loop on PMU estimates, in-process (issue 18, item 3): a controller wrapper.

Per plant sample k (time t_k), inside ``tcsc_sim.simulator.run_closed_loop``:

1. ``measurement='ideal'``: the plant's sample goes to the controller unchanged (exactly
   ``run_closed_loop``);
2. ``measurement='pmu'``: at a reporting instant the PMU model (``tcsc_sim.measurement.PmuModel``)
   turns the plant's state into frames (class none | P | M errors, seeded), the estimator
   (``RotorAngleEstimator``) updates; at every control sample the estimator's Sample (its angles
   carried forward to t_k with the estimated speeds between frames) goes to the controller. The
   estimator is given the command in force (the controller's own, ``sample.u_pu``) and the
   topology in force (the scenario's switching timeline: breaker status known).
3. A controller that refuses the estimate (NaN for an unobservable machine, ``ControllerInputError``)
   or returns a non-finite command: nominal compensation for that sample — the controller node's
   fallback — counted in ``fallbacks``.

The estimation error against the plant's truth (rel. angles) is recorded per sample (``errors_rad``)
and summarized in ``error_summary()``; the estimator's counters and residual are in ``diagnostics()``.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from tcsc_control.estimation.rotor_angles import RotorAngleEstimator
from tcsc_control.interface import ControllerInputError
from tcsc_sim.measurement.pmu import PmuErrorModel, PmuModel, PmuPlacement
from tcsc_sim.sample import Sample
from tcsc_sim.simulator import run_closed_loop

MEASUREMENTS = ('ideal', 'pmu')


class EstimatedFeedback:
    """``controller`` fed by PMU estimates of ``sim`` (module doc); itself a controller for
    ``run_closed_loop``. ``controller`` None: nominal compensation (the estimator still runs)."""

    def __init__(self, sim, controller, *, measurement: str = 'pmu', rate_fps: float | None = None,
                 pmu_class: str = 'none', seed: int = 0, placement: PmuPlacement | None = None,
                 error_model: PmuErrorModel | None = None,
                 estimator_options: dict[str, Any] | None = None) -> None:
        if measurement not in MEASUREMENTS:
            raise ValueError(f'measurement must be one of {MEASUREMENTS}, got {measurement!r}')
        self.sim = sim
        self.controller = controller
        self.measurement = measurement
        self.n_tcsc = int(sim.n_tcsc)
        self.ref = int(getattr(sim.case, 'reference', 0))
        self.pmu = self.estimator = None
        if measurement == 'pmu':
            self.pmu = PmuModel(sim, placement, rate_fps=rate_fps, pmu_class=pmu_class, seed=seed,
                                error_model=error_model)
            self.estimator = RotorAngleEstimator(sim, self.pmu.placement, **(estimator_options or {}))
        self._diag_inner = hasattr(controller, 'diagnostics')
        self.reset()

    def reset(self) -> None:
        if self.controller is not None and hasattr(self.controller, 'reset'):
            self.controller.reset()
        if self.pmu is not None:
            self.pmu.reset()
            self.estimator.reset()
        self.fallbacks = 0
        self.last_fallback_reason = ''
        self.errors_rad: list[np.ndarray] = []
        self.t_s: list[float] = []
        self.step_ms: list[float] = []     # estimator update + sample (ms)
        self.pmu_ms: list[float] = []      # PMU frames from the plant state (ms)
        self.degraded = 0
        self._diag: dict[str, Any] = {}

    def _estimate(self, sample: Sample) -> Sample:
        t0 = time.perf_counter()
        frames = self.pmu.frames(sample)
        topo = self.pmu.topology_at(sample.t_s) if frames else None
        t1 = time.perf_counter()
        if frames:
            self.estimator.update(frames, sample.t_s, u=sample.u_pu, topology=topo)
        s = self.estimator.sample(sample.k, sample.t_s, sample.u_pu, sample)
        t2 = time.perf_counter()
        self.pmu_ms.append((t1 - t0) * 1e3)
        self.step_ms.append((t2 - t1) * 1e3)
        self.errors_rad.append(np.asarray(s.rel_angles_rad) - np.asarray(sample.rel_angles_rad))
        self.t_s.append(float(sample.t_s))
        if self.estimator.last is not None and self.estimator.last.degraded:
            self.degraded += 1
        return s

    def compute(self, sample: Sample) -> np.ndarray:
        s = sample if self.pmu is None else self._estimate(sample)
        if self.controller is None:
            return np.zeros(self.n_tcsc)
        if self.pmu is None:
            u = self.controller.compute(s)
            if self._diag_inner:
                self._diag = dict(self.controller.diagnostics())
            return u
        reason = ''
        try:
            u = np.asarray(self.controller.compute(s), dtype=float).reshape(self.n_tcsc)
            if not np.all(np.isfinite(u)):
                reason = f'controller returned {u.tolist()}'
        except ControllerInputError as exc:
            reason = f'controller refused the estimate: {exc}'
        if reason:
            self.fallbacks += 1
            self.last_fallback_reason = reason
            u = np.zeros(self.n_tcsc)
        diag: dict[str, Any] = {}
        if self._diag_inner:
            try:
                diag = dict(self.controller.diagnostics())
            except Exception:  # noqa: BLE001
                diag = {}
        diag.update(self.estimator.diagnostics())
        err = self.errors_rad[-1]
        diag['est_error_max_deg'] = float(np.degrees(np.nanmax(np.abs(err)))) if np.any(np.isfinite(err)) \
            else math.nan
        diag['est_fallbacks'] = self.fallbacks
        self._diag = diag
        return u

    def diagnostics(self) -> dict[str, Any]:
        return dict(self._diag)

    def error_summary(self, t_from_s: float = -math.inf) -> dict[str, Any]:
        """Estimation error of the rel. angles against the plant (deg): RMS and max over samples
        at or after ``t_from_s`` and over machines, per machine RMS, and the share of samples
        with an estimate."""
        if not self.errors_rad:
            return {'rms_deg': math.nan, 'max_deg': math.nan, 'per_machine_rms_deg': [],
                    'estimated_share': math.nan}
        E = np.degrees(np.array(self.errors_rad))
        t = np.array(self.t_s)
        E = E[t >= t_from_s - 1e-12]
        fin = np.isfinite(E)
        def _rms(a):
            a = a[np.isfinite(a)]
            return float(np.sqrt(np.mean(a ** 2))) if a.size else math.nan
        return {'rms_deg': _rms(E), 'max_deg': float(np.max(np.abs(E[fin]))) if fin.any() else math.nan,
                'per_machine_rms_deg': [_rms(E[:, j]) for j in range(E.shape[1])],
                'estimated_share': float(fin.mean()) if E.size else math.nan}


def run_estimated_loop(sim, controller, *, duration_s: float | None = None, stop_on_loss: bool = False,
                       **options: Any):
    """``run_closed_loop`` with ``controller`` wrapped in ``EstimatedFeedback(sim, controller,
    **options)``; returns (trajectory, wrapper)."""
    fb = EstimatedFeedback(sim, controller, **options)
    traj = run_closed_loop(sim, fb, duration_s=duration_s, stop_on_loss=stop_on_loss)
    return traj, fb
