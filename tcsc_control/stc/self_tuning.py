"""The bilinear self-tuning controller object (indirect STC, Fig 5.1; Algorithm 5.3).

Per sample (``compute``):

1. measure the M output signals (one per controlled machine) and reject the sample if any is
   non-finite (counted; the last safe command is held and nothing reaches the identifiers);
2. optional lead-lag prefilter (5.77) and one-sample measurement delay;
3. one RLS step per machine (Algorithm 5.1 + Sec 5.3 modifications, :mod:`identifier`) with the
   regressor (5.71) built from the previous outputs and the command actually applied;
4. the chosen bilinear predictive controller on the updated models: one-step (5.37)-(5.39),
   two-step (5.54) (global, Remark 5.2, or Newton, Appendix E), N-step GPC (5.40)/(5.57) with the
   shared minimizer, or MIN-MAX (5.41)-(5.45);
5. compensation (5.36) u' = zeta * u [R: the OCR of (5.36) is unreadable; a plain gain, as the text
   describes], optional one-sample computation delay, and the command goes out.

Choices where the text is silent:

* Outputs are absolute signals (speed ~1 p.u., current 0.5..2 p.u.), as the dissertation's
  parameter ranges imply, unless ``y_offset`` is given (deviation models, e.g. rotor angle minus its
  post-fault value); ``yref`` is the post-fault equilibrium value per signal (given by the caller)
  or, if None, the first valid measurement.
* The regressor's u is the command the plant actually held (``Sample.u_pu``, i.e. after plant
  clamping) divided by zeta (``regressor_u='computed'``, default): the models live in the
  controller's units, so zeta "scales the control to its range" (Sec 5.9.3) and the published
  parameter bounds apply to those units. ``'applied'`` keeps the physical input in the regressor
  (zeta is then a pure loop-gain factor); on the detailed SMIB with zeta = 10 that reading lets the
  estimates explain y ~ 1 by the large constant u during the first swing and loses synchronism.
* The optimizer's command range is [u_min, u_max] / zeta so that the compensated command stays in
  the TCSC range.
* After start or after a rejected sample the histories are refilled with the current values
  (steady-state assumption) and identification waits until n + 1 genuine samples are stored.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from tcsc_control.interface import ControllerConfigError
from tcsc_control.stc import bilinear_model as bm
from tcsc_control.stc.identifier import IdentifierConfig, RLSIdentifier
from tcsc_control.stc.minmax import solve_minmax
from tcsc_control.stc.ngpc import MachineModel, shifted_warm_start, solve_ngpc
from tcsc_control.stc.one_step import solve_one_step
from tcsc_control.stc.prefilter import LeadLag
from tcsc_control.stc.two_step import solve_global, solve_newton, two_step_terms
from tcsc_sim.sample import Sample

CONTROLLER_TYPES = ('one_step', 'two_step', 'two_step_newton', 'ngpc', 'minmax')


def read_signal(sample: Sample, spec: str) -> float:
    """Value of the output signal named ``spec`` in a Sample:
    'speed:i' (speeds_pu[i]), 'rel_angle:j' (rel_angles_rad[j]), 'power:i' (electrical_power_pu[i]),
    'extra:key' (Sample.extra[key], e.g. armature current). Missing -> nan (rejected upstream)."""
    kind, _, arg = spec.partition(':')
    try:
        if kind == 'speed':
            return float(sample.speeds_pu[int(arg)])
        if kind == 'rel_angle':
            return float(sample.rel_angles_rad[int(arg)])
        if kind == 'power':
            return float(sample.electrical_power_pu[int(arg)])
        if kind == 'extra':
            return float(sample.extra[arg])
    except (IndexError, KeyError, TypeError, ValueError):
        return math.nan
    raise ControllerConfigError(
        f"signal {spec!r}: kind must be 'speed:i', 'rel_angle:j', 'power:i' or 'extra:key'")


@dataclass
class STCConfig:
    """Everything Algorithm 5.3 takes as input (defaults: SMIB-like, one-step, plain RLS)."""

    signals: Sequence[str] = ('speed:0',)
    order: int = 2
    theta0: Sequence[float] | Sequence[Sequence[float]] | None = None    # one list, or one per signal
    q0: float = 1.0                       # T_{-1} = q0 * I (Q for Potter, P for covariance)
    form: str = 'potter'
    lambda_normal: float = 1.0
    lambda_fault: float | None = None
    deadzone_eps: float | None = 1e-4
    param_bounds: dict[str, tuple[float, float]] = field(default_factory=dict)   # {'b1': (lo, hi)}
    trace_min: float | None = None
    trace_max: float | None = None
    reset_scale: float | None = None
    normalization: float | str = 1.0
    controller: str = 'one_step'
    horizon: int = 1
    rho1: float = 0.1
    v: Sequence[float] | None = None
    w: Sequence[float] | None = None
    chi: Sequence[Sequence[float]] | None = None
    minmax_aggregate: str = 'sum'
    yref: Sequence[float] | None = None
    y_offset: Sequence[float] | None = None   # subtracted from each measured signal (deviation models)
    compensation: float = 1.0             # zeta of (5.36)
    prefilter: tuple[float, float] | None = None     # (T1, T2) of (5.77)
    measurement_delay: int = 0
    computation_delay: int = 0
    adapt: bool = True                    # False: fixed model theta0 (Sec 5.9.1)
    identify_during_fault: bool = True    # False: no RLS step while Sample.fault_on (Sec 5.3.5)
    regressor_u: str = 'computed'
    ngpc_max_iter: int = 10
    ngpc_tol: float = 1e-8
    tcsc_index: int = 0

    def validate(self) -> None:
        bm.check_order(self.order)
        if not self.signals:
            raise ControllerConfigError('STC needs at least one output signal')
        if self.controller not in CONTROLLER_TYPES:
            raise ControllerConfigError(f'controller must be one of {CONTROLLER_TYPES}, got {self.controller!r}')
        if self.horizon < 1:
            raise ControllerConfigError(f'horizon must be >= 1, got {self.horizon}')
        if self.controller in ('two_step', 'two_step_newton'):
            if len(self.signals) != 1:
                raise ControllerConfigError('the two-step controller (5.54) is single-output')
        if not (self.rho1 > 0 and math.isfinite(self.rho1)):
            raise ControllerConfigError(f'rho1 must be a finite number > 0, got {self.rho1}')
        if not (self.compensation > 0 and math.isfinite(self.compensation)):
            raise ControllerConfigError(f'compensation (5.36) must be > 0, got {self.compensation}')
        if self.measurement_delay not in (0, 1) or self.computation_delay not in (0, 1):
            raise ControllerConfigError('measurement_delay and computation_delay must be 0 or 1 sample')
        if self.regressor_u not in ('applied', 'computed'):
            raise ControllerConfigError("regressor_u must be 'applied' or 'computed'")
        M = len(self.signals)
        for name, vec in (('v', self.v), ('w', self.w), ('yref', self.yref), ('y_offset', self.y_offset)):
            if vec is not None and len(vec) != M:
                raise ControllerConfigError(f'{name} needs one entry per signal ({M}), got {len(vec)}')
            if vec is not None and not all(math.isfinite(float(x)) for x in vec):
                raise ControllerConfigError(f'{name} must be finite, got {list(vec)}')
            if vec is not None and name in ('v', 'w') and min(float(x) for x in vec) < 0:
                raise ControllerConfigError(f'weights {name} must be >= 0, got {list(vec)}')
        for s in self.signals:
            kind = s.partition(':')[0]
            if kind not in ('speed', 'rel_angle', 'power', 'extra'):
                raise ControllerConfigError(
                    f"signal {s!r}: kind must be 'speed:i', 'rel_angle:j', 'power:i' or 'extra:key'")

    def theta0_for(self, j: int) -> list[float]:
        p = bm.n_params(self.order)
        if self.theta0 is None:
            th = [0.0] * p
            th[bm.param_index('b1', self.order)] = 1.0
            return th
        first = self.theta0[0]
        th = list(self.theta0[j]) if isinstance(first, (list, tuple, np.ndarray)) else list(self.theta0)
        if len(th) != p:
            raise ControllerConfigError(f'theta0 needs 3n = {p} entries for order {self.order}, got {len(th)}')
        return [float(x) for x in th]


class SelfTuningController:
    """Bilinear STC implementing :class:`tcsc_control.interface.Controller` (one TCSC)."""

    def __init__(self, config: STCConfig, u_min: float, u_max: float, n_tcsc: int = 1,
                 h_s: float = 1.0 / 60.0) -> None:
        config.validate()
        if not u_min < u_max:
            raise ControllerConfigError(f'need u_min < u_max, got {u_min}, {u_max}')
        if not 0 <= config.tcsc_index < n_tcsc:
            raise ControllerConfigError(f'tcsc_index {config.tcsc_index} outside 0..{n_tcsc - 1}')
        self.config = config
        self.u_min, self.u_max = float(u_min), float(u_max)
        self.n_tcsc = n_tcsc
        self.h_s = h_s
        self.M = len(config.signals)
        n = config.order
        bounds = {bm.param_index(k, n): tuple(v) for k, v in config.param_bounds.items()}
        self.identifiers = [RLSIdentifier(IdentifierConfig(
            theta0=config.theta0_for(j), t0=config.q0, form=config.form,
            lambda_normal=config.lambda_normal, lambda_fault=config.lambda_fault,
            deadzone_eps=config.deadzone_eps, bounds=bounds, trace_min=config.trace_min,
            trace_max=config.trace_max, reset_scale=config.reset_scale,
            normalization=config.normalization)) for j in range(self.M)]
        self.filters = ([LeadLag(config.prefilter[0], config.prefilter[1], h_s) for _ in range(self.M)]
                        if config.prefilter is not None else None)
        z = config.compensation
        self._lo, self._hi = self.u_min / z, self.u_max / z
        self.reset()

    # ------------------------------------------------------------------ Controller protocol
    def reset(self) -> None:
        for ident in self.identifiers:
            ident.reset()
        if self.filters:
            for f in self.filters:
                f.reset()
        n = self.config.order
        self._y_hist: list[deque] | None = None           # per machine: y_{k-1}..y_{k-n-1}
        self._u_hist: deque = deque([0.0] * n, maxlen=n)   # u_{k-2}..u_{k-n-1} (regressor units)
        self._valid = 0                                    # genuine samples since (re)fill
        self._y_delay: list[float] | None = None
        self._u_out_delay = 0.0
        self._last_cmd = 0.0                               # last applied-units command issued
        self._U_prev: np.ndarray | None = None
        self._u2_prev = (0.0, 0.0)
        self._yref = list(self.config.yref) if self.config.yref is not None else None
        self.rejected = 0
        self.control_failures = 0
        self.steps = 0
        self.u_at_bound = 0
        self._diag: dict[str, Any] = {}

    def compute(self, sample: Sample) -> np.ndarray:
        t0 = time.perf_counter()
        cfg = self.config
        ys = [read_signal(sample, s) for s in cfg.signals]
        if cfg.y_offset is not None:
            ys = [y - off for y, off in zip(ys, cfg.y_offset)]
        if not all(math.isfinite(y) for y in ys):
            self.rejected += 1
            self._y_hist = None                           # histories broken: refill next time
            self._y_delay = None
            self._diag.update(rejected_inputs=self.rejected, rejected_this_step=True,
                              solve_ms=1e3 * (time.perf_counter() - t0))
            return self._out(self._last_cmd)
        if self.filters:
            ys = [f.step(y) for f, y in zip(self.filters, ys)]
        if cfg.measurement_delay:
            prev = self._y_delay
            self._y_delay = ys
            ys = prev if prev is not None else ys
        u_held = float(sample.u_pu[cfg.tcsc_index]) if sample.u_pu is not None and \
            len(sample.u_pu) > cfg.tcsc_index else math.nan
        if not math.isfinite(u_held):
            u_held = self._last_cmd
        if cfg.regressor_u == 'computed':
            u_held /= cfg.compensation
        n = cfg.order
        if self._yref is None:
            self._yref = list(ys)
        if self._y_hist is None:
            self._y_hist = [deque([y] * (n + 1), maxlen=n + 1) for y in ys]
            self._u_hist = deque([u_held] * n, maxlen=n)
            self._valid = 0
        else:
            for h, y in zip(self._y_hist, ys):
                h.appendleft(y)
            self._u_hist.appendleft(u_held)
            self._valid += 1
        # (iii) one RLS step per machine
        ident_ran = False
        if cfg.adapt and self._valid >= n + 1 and (cfg.identify_during_fault or not sample.fault_on):
            u_lags = list(self._u_hist)
            for ident, h in zip(self.identifiers, self._y_hist):
                hy = list(h)
                ident.update(bm.regressor(hy[1:n + 1], u_lags), hy[0], fault_on=bool(sample.fault_on))
            ident_ran = True
        # (iv)-(viii) control on the current models
        try:
            u, info = self._control()
            if not math.isfinite(u):
                raise FloatingPointError('non-finite control from the predictive controller')
        except (ControllerConfigError, FloatingPointError, ZeroDivisionError, np.linalg.LinAlgError) as exc:
            # degenerate model at this sample: hold the last command, count and report it
            self.control_failures += 1
            u = self._last_cmd / cfg.compensation
            info = {'control_failure': str(exc)}
        self.steps += 1
        if u <= self._lo or u >= self._hi:
            self.u_at_bound += 1
        cmd = cfg.compensation * u                         # (5.36)
        if cfg.computation_delay:
            cmd, self._u_out_delay = self._u_out_delay, cmd
        self._last_cmd = cmd
        ms = 1e3 * (time.perf_counter() - t0)
        self._record(info, ident_ran, ms)
        return self._out(cmd)

    def diagnostics(self) -> dict[str, Any]:
        return dict(self._diag)

    # ------------------------------------------------------------------ internals
    def _out(self, cmd: float) -> np.ndarray:
        out = np.zeros(self.n_tcsc)
        out[self.config.tcsc_index] = min(max(cmd, self.u_min), self.u_max)
        return out

    def _control(self) -> tuple[float, dict[str, Any]]:
        cfg = self.config
        n = cfg.order
        u_past = list(self._u_hist)[:n - 1]
        y_pasts = [list(h)[:n] for h in self._y_hist]
        thetas = [ident.theta.tolist() for ident in self.identifiers]
        yref = self._yref
        info: dict[str, Any] = {}
        if cfg.controller in ('one_step', 'minmax'):
            terms = [bm.one_step_terms(th, n, yp, u_past) for th, yp in zip(thetas, y_pasts)]
            if cfg.controller == 'one_step':
                r = solve_one_step(terms, yref, cfg.rho1, v=cfg.v, w=cfg.w,
                                   y_prev=[yp[0] for yp in y_pasts], chi=cfg.chi,
                                   u_min=self._lo, u_max=self._hi)
                return r.u, info
            r = solve_minmax(terms, yref, cfg.rho1, v=cfg.v, aggregate=cfg.minmax_aggregate,
                             u_min=self._lo, u_max=self._hi)
            info['minmax_chosen'] = r.chosen
            return r.u, info
        if cfg.controller in ('two_step', 'two_step_newton'):
            E = two_step_terms(thetas[0], n, y_pasts[0], u_past)
            if cfg.controller == 'two_step':
                r = solve_global(E, yref[0], yref[0], cfg.rho1, u_min=self._lo, u_max=self._hi)
                info['stationary_candidates'] = r.candidates
            else:
                r = solve_newton(E, yref[0], yref[0], cfg.rho1, u_start=self._u2_prev,
                                 u_min=self._lo, u_max=self._hi)
                info.update(iterations=r.iterations, converged=r.converged, rho_used=r.rho_used,
                            rho_raised=r.rho_raised, newton_fallback=not r.converged)
                if not r.converged:                 # singular / diverged Newton: Remark 5.2 solve
                    r = solve_global(E, yref[0], yref[0], cfg.rho1, u_min=self._lo, u_max=self._hi)
            self._u2_prev = (r.u1, r.u2)
            info['hessian_pd'] = r.hessian_pd
            return r.u1, info
        models = [MachineModel(th, n, yp, u_past) for th, yp in zip(thetas, y_pasts)]
        r = solve_ngpc(models, yref, cfg.rho1, cfg.horizon,
                       U0=shifted_warm_start(self._U_prev, cfg.horizon), u_min=self._lo,
                       u_max=self._hi, v=cfg.v, w=cfg.w, chi=cfg.chi, max_iter=cfg.ngpc_max_iter,
                       tol=cfg.ngpc_tol)
        self._U_prev = r.U
        info.update(iterations=r.iterations, converged=r.converged, minimizer_status=r.status)
        return r.u, info

    def _record(self, info: dict[str, Any], ident_ran: bool, ms: float) -> None:
        d: dict[str, Any] = {'controller': self.config.controller, 'solve_ms': ms,
                             'rejected_inputs': self.rejected, 'rejected_this_step': False,
                             'control_failures': self.control_failures,
                             'identification_ran': ident_ran, 'u_at_bound_count': self.u_at_bound,
                             'u_computed': self._last_cmd / self.config.compensation,
                             'u_command': self._last_cmd}
        names = bm.param_names(self.config.order)
        clips = resets = div = 0
        for j, ident in enumerate(self.identifiers):
            for nm, val in zip(names, ident.theta):
                d[f'theta_{j}_{nm}'] = float(val)
            d[f'trace_{j}'] = ident.trace()
            d[f'deadzone_{j}'] = bool(ident.last.deadzone_active) if ident_ran else False
            d[f'pred_error_{j}'] = float(ident.last.error) if ident_ran else 0.0
            d[f'yref_{j}'] = float(self._yref[j])
            clips += ident.clip_events
            resets += ident.resets
            div += ident.divergences
        d['param_clip_count'] = clips
        d['regularization_resets'] = resets
        d['divergences'] = div
        d.update(info)
        self._diag = d


def make_stc(sim, **params: Any) -> SelfTuningController:
    """Registry factory: ``make_controller('stc', sim, signals=[...], order=2, ...)``; keywords are
    :class:`STCConfig` fields. Limits, TCSC count and sample period come from ``sim``."""
    known = set(STCConfig.__dataclass_fields__)
    bad = sorted(set(params) - known)
    if bad:
        raise ControllerConfigError(f'unknown STC parameters {bad}; allowed: {sorted(known)}')
    if 'param_bounds' in params:
        params['param_bounds'] = {k: tuple(v) for k, v in dict(params['param_bounds']).items()}
    if params.get('prefilter') is not None:
        params['prefilter'] = tuple(params['prefilter'])
    cfg = STCConfig(**params)
    idx = cfg.tcsc_index
    return SelfTuningController(cfg, float(np.asarray(sim.u_min).reshape(-1)[idx]),
                                float(np.asarray(sim.u_max).reshape(-1)[idx]),
                                n_tcsc=int(getattr(sim, 'n_tcsc', 1)), h_s=float(getattr(sim, 'h_s', 1 / 60)))
