"""Coordination of the NMPC and the LQR ((4.50)-(4.57)) and the registry factories of Chapter 4.

Policies:
  (a) ``coordinated-switch``: fixed switching time (4.50): NMPC until T after reset, then LQR.
  (b) ``coordinated-lyapunov``: indicator switching (§4.6.2): NMPC until the LQR Lyapunov function
      V(X) = ΔXᵀPΔX falls below a level c inside the LQR's region (latched).
  (c) ``coordinated-reference``: reference-trajectory following (§4.6.3): the NMPC tracks an
      exponential reference model into the equilibrium, then (b)'s switch to the LQR.
  (d) ``coordinated``: u = uL + uN with the LQR absorbed into the prediction model (4.52)-(4.56),
      Algorithm 4.4 — the default coordinated controller.

Every factory is called as factory(sim, **params): the design data come from ``sim.case`` and the
scenario's post-fault topology (lines tripped), never from the plant's state.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from tcsc_control.interface import ControllerConfigError
from tcsc_control.multimachine.criterion import DISSERTATION_WEIGHTS, Weights
from tcsc_control.multimachine.design_model import DesignModel, DesignModelError
from tcsc_control.multimachine.lqr import LQRController, LQRDesign, design_lqr
from tcsc_control.multimachine.measurement import MeasurementBuffer
from tcsc_control.multimachine.nmpc import ExponentialReference, PredictiveController


@dataclass
class Chapter4Setup:
    """Everything a Chapter 4 controller is designed from."""

    model: DesignModel
    weights: Weights
    delta_s: np.ndarray
    lqr: LQRDesign
    u_min: np.ndarray
    u_max: np.ndarray
    h_s: float


#: span u_max - u_min (p.u.) of the dissertation's four-machine TCSC, [-0.5, 1/3]: the range its
#: ρ = 0.025 was chosen for (Sec 4.9)
DISSERTATION_U_SPAN = 0.5 + 1.0 / 3.0
#: the general defaults: the dissertation's common per-machine weights (v = 1, w = 100)
DEFAULT_V, DEFAULT_W = 1.0, 100.0


def default_weights(n: int, u_min, u_max, reference: int = 0) -> Weights:
    """The weights a Chapter 4 controller uses unless given (docs/real-grids.md, "Weights").

    * The dissertation's setting — three controlled machines relative to machine 1 and one
      TCSC — keeps its weights exactly: ``DISSERTATION_WEIGHTS`` (v = (1, 1, 10), w = 100, ρ = 0.025).
    * Any other case (n controlled machines, m TCSCs, any reference): v_i = 1 and w_i = 100 for
      every controlled machine — the dissertation's common per-machine values; its extra weight
      10 on machine 4 singles out the machine *its* study found critical, which has no
      counterpart on another grid — and a per-TCSC ρ_l = 0.025 (s_4m / s_l)², s_l = u_max,l -
      u_min,l the TCSC's range (p.u. susceptance on the system base) and s_4m = 5/6 the
      dissertation TCSC's: the same penalty on a command *as a fraction of its range*
      (Bryson's scaling), so a TCSC with a 70 times wider range (the ieee39 ones) is not
      effectively 5000 times more expensive to move. On the four-machine TCSC it gives ρ = 0.025.
    """
    u_min = np.asarray(u_min, float).reshape(-1)
    u_max = np.asarray(u_max, float).reshape(-1)
    m = u_min.size
    if n == len(DISSERTATION_WEIGHTS.v) and m == 1 and int(reference) == 0:
        return DISSERTATION_WEIGHTS
    span = u_max - u_min
    rho = tuple(float(DISSERTATION_WEIGHTS.rho * (DISSERTATION_U_SPAN / s) ** 2) for s in span)
    return Weights(v=(DEFAULT_V,) * n, w=(DEFAULT_W,) * n, rho=rho)


def resolve_weights(n: int, u_min, u_max, reference: int = 0, *, v=None, w=None,
                    rho=None) -> Weights:
    """``default_weights`` with the given entries replaced. ``v``/``w``: n numbers or one (the same
    for every controlled machine); ``rho``: one number (R = ρI) or one per TCSC."""
    base = default_weights(n, u_min, u_max, reference)

    def per_machine(x, default, name):
        if x is None:
            return tuple(float(e) for e in default)
        vals = np.atleast_1d(np.asarray(x, float)).reshape(-1)
        if vals.size == 1 and n != 1:
            vals = np.full(n, vals[0])
        if vals.size != n:
            raise ControllerConfigError(f'{name} must have {n} entries (one per controlled '
                                        f'machine) or one, got {vals.size}')
        return tuple(float(e) for e in vals)

    if rho is None:
        rho_w = base.rho
    elif np.ndim(rho) == 0:
        rho_w = float(rho)
    else:
        rho_w = tuple(float(e) for e in np.asarray(rho, float).reshape(-1))
        m = np.asarray(u_min).size
        if len(rho_w) != m:
            raise ControllerConfigError(f'rho must be one number or {m} (one per TCSC), got {len(rho_w)}')
    return Weights(v=per_machine(v, base.v, 'v'), w=per_machine(w, base.w, 'w'), rho=rho_w)


def build_setup(sim: Any, *, v=None, w=None, rho: float | None = None,
                transconductances: bool = True, yr1_coupling: bool = True,
                pm: str = 'balanced', out_of_service=None) -> Chapter4Setup:
    """Design model for the post-fault topology, its equilibrium and the LQR.

    Default ``transconductances=True`` (a deliberate deviation from the text's G = 0 design model,
    which stays available as ``transconductances=False``): on the four-machine system the
    transconductances come mostly from the resistive constant-admittance loads, and the G = 0
    model predicts the *opposite* sign of the TCSC's effect on generator 4 (and δ2 barely moving),
    so every G = 0 predictive controller destabilizes the plant (see docs/chapter4-multimachine.md and
    test_ch4_design.py::test_g0_model_has_wrong_control_sign).
    """
    from tcsc_sim.grid.network import build_psp_network, initial_conditions

    case = sim.case
    if not hasattr(case, 'generators') or not hasattr(case, 'n_gen'):
        raise ControllerConfigError('the Chapter 4 controllers need a multimachine case '
                                    f'(got {type(case).__name__})')
    if out_of_service is None:
        scenario = getattr(sim, 'scenario', None)
        out_of_service = scenario.lines_out_at_end() if scenario is not None else ()
    n = case.n_gen - 1
    ref = int(getattr(case, 'reference', 0))
    u_min = np.asarray(sim.u_min, float).reshape(-1)
    u_max = np.asarray(sim.u_max, float).reshape(-1)
    weights = resolve_weights(n, u_min, u_max, ref, v=v, w=w, rho=rho)
    E, delta0_abs, Pm = initial_conditions(case)
    net = build_psp_network(case, transconductances=True, out_of_service=out_of_service)
    M = np.array([g.M for g in case.generators], float)
    D = np.array([g.D for g in case.generators], float)
    if ref == 0:
        delta0 = (np.asarray(delta0_abs) - delta0_abs[0])[1:]
    else:   # δi - δref of the non-reference machines in case order (the plant's rel_angles_rad)
        others = [i for i in range(case.n_gen) if i != ref]
        delta0 = (np.asarray(delta0_abs) - delta0_abs[ref])[others]
    h_s = float(sim.h_s)
    omega_b = float(getattr(case, 'omega_b', 377.0))
    if out_of_service:
        # post-fault equilibrium of the plant's own network (G and full Yr1), plant Pm
        exact = DesignModel.from_network(net, M, D, Pm, delta0, h_s=h_s, transconductances=True,
                                         yr1_coupling=True, pm='plant', omega_b=omega_b,
                                         reference=ref)
        try:
            delta_s = exact.equilibrium(delta0)
        except DesignModelError:
            # no equilibrium with the reference machine held (the real grids: D = 0, the
            # reference cannot absorb the post-fault change of the losses): the plant's relative
            # equilibrium, all machines accelerating together
            delta_s = relative_equilibrium(net, E, M, Pm, ref, delta0)
    else:
        delta_s = delta0
    model = DesignModel.from_network(net, M, D, Pm, delta_s, h_s=h_s,
                                     transconductances=transconductances,
                                     yr1_coupling=yr1_coupling, pm=pm, omega_b=omega_b,
                                     reference=ref)
    if pm == 'plant':
        delta_s_model = model.equilibrium(delta_s)
    else:
        delta_s_model = delta_s
    lqr = design_lqr(model, delta_s_model, weights)
    return Chapter4Setup(model, weights, np.asarray(delta_s_model), lqr,
                         np.asarray(sim.u_min, float), np.asarray(sim.u_max, float), h_s)


def relative_equilibrium(net: Any, E: np.ndarray, M: np.ndarray, Pm: np.ndarray, ref: int,
                         guess: np.ndarray) -> np.ndarray:
    """Relative angles (non-reference machines, case order) at which every machine has the same
    acceleration: Pm_i - Pe_i(δ) = M_i a, a = Σ(Pm - Pe)/ΣM (the swing equations' synchronous
    motion without damping; with the reference's Pm = its Pe it is the usual equilibrium).
    ControllerConfigError if there is none near ``guess``."""
    from scipy.optimize import root

    nG = E.size
    others = [i for i in range(nG) if i != ref]
    E_net = net.E
    net.E = np.asarray(E, float)
    MT = float(np.sum(M))

    def resid(x):
        full = np.zeros(nG)
        full[others] = x
        pe = net.electrical_power(full, np.zeros(net.F.shape[0]))
        acc = (np.asarray(Pm) - pe)
        return (acc - M * np.sum(acc) / MT)[others]

    try:
        sol = root(resid, np.asarray(guess, float), method='hybr', tol=1e-13)
    finally:
        net.E = E_net
    if not sol.success or np.max(np.abs(resid(sol.x))) > 1e-9:
        raise ControllerConfigError('the post-fault network has no equilibrium near the pre-fault '
                                    f'angles (residual {np.max(np.abs(sol.fun)):.3g} p.u.)')
    return sol.x


_DESIGN_KEYS = ('v', 'w', 'rho', 'transconductances', 'yr1_coupling', 'pm')
_NMPC_KEYS = ('horizon', 'max_iter', 'tol', 'mode', 'horizon_policy', 'warm_start', 'saturate_predictions',
              'reuse_hessian')


def _split(params: dict, allowed: tuple[str, ...], name: str) -> tuple[dict, dict]:
    unknown = set(params) - set(_DESIGN_KEYS) - set(allowed)
    if unknown:
        raise ControllerConfigError(f'controller {name!r}: unknown parameters {sorted(unknown)}; '
                                    f'allowed: {sorted(_DESIGN_KEYS + allowed)}')
    design = {k: params[k] for k in _DESIGN_KEYS if k in params}
    rest = {k: params[k] for k in allowed if k in params}
    return design, rest


def _nmpc(setup: Chapter4Setup, absorb: bool, **kw: Any) -> PredictiveController:
    return PredictiveController(setup.model, setup.weights, delta_s=setup.delta_s,
                                u_min=setup.u_min, u_max=setup.u_max, lqr=setup.lqr,
                                absorb_lqr=absorb, **kw)


# ---------------------------------------------------------------------- switching policies
class SwitchingController:
    """NMPC first, then the LQR once ``rule`` fires (latched until reset)."""

    def __init__(self, nmpc: PredictiveController, lqr: LQRController, *, rule: str,
                 switch_time_s: float | None = None, level: float | None = None,
                 h_s: float = 1 / 60) -> None:
        if rule not in ('time', 'lyapunov'):
            raise ControllerConfigError(f"rule must be 'time' or 'lyapunov', got {rule!r}")
        if rule == 'time' and not (switch_time_s is not None and switch_time_s >= 0):
            raise ControllerConfigError('fixed switching needs switch_time_s >= 0')
        if rule == 'lyapunov' and not (level is not None and level > 0):
            raise ControllerConfigError('indicator switching needs a level > 0')
        self.nmpc, self.lqr = nmpc, lqr
        self.rule, self.switch_time_s, self.level, self.h_s = rule, switch_time_s, level, h_s
        self.buffer = MeasurementBuffer(nmpc.n)
        self.reset()

    def reset(self) -> None:
        self.nmpc.reset()
        self.lqr.reset()
        self.buffer.reset()
        self._t0: float | None = None
        self._switched_at: float | None = None
        self._v_prev = math.inf
        self._diag: dict[str, Any] = {}

    def compute(self, sample) -> np.ndarray:
        t0 = time.perf_counter()
        dk, dkm1 = self.buffer.push(sample)
        if self._t0 is None:
            self._t0 = float(sample.t_s)
        ds = self.lqr.design.delta_s
        V = self.lqr.design.lyapunov(np.concatenate([dk - ds, dkm1 - ds]))
        if self._switched_at is None:
            if self.rule == 'time':
                fire = float(sample.t_s) - self._t0 >= self.switch_time_s - 1e-9
            else:
                # inside the level set and decreasing (dV < 0 along the trajectory)
                fire = V <= self.level and V < self._v_prev and float(sample.t_s) > self._t0
            if fire:
                self._switched_at = float(sample.t_s)
        self._v_prev = V
        # both keep their measurement history; only one command is applied
        u_lqr = self.lqr.compute(sample)
        if self._switched_at is None:
            u = self.nmpc.compute(sample)
            diag = self.nmpc.diagnostics()
        else:
            u = u_lqr
            diag = dict(self.lqr.diagnostics())
            diag['source'] = 'lqr'
        diag = dict(diag)
        diag.update({'measurement_gap': self.buffer.last_gap,
                     'measurement_gaps': self.buffer.gaps,
                     'rejected_samples': self.buffer.rejected,
                     'switched': self._switched_at is not None,
                     'switched_at_s': self._switched_at if self._switched_at is not None else float('nan'),
                     'lyapunov': V, 'solve_time_ms': (time.perf_counter() - t0) * 1e3})
        self._diag = diag
        return u

    def diagnostics(self) -> dict[str, Any]:
        return dict(self._diag)


def estimate_lqr_level(setup: Chapter4Setup, n_dirs: int = 200, seed: int = 0) -> float:
    """A level c such that {V ≤ c} is (by sampling) inside the LQR's region A_LQR(Xs) (§4.6.2).

    V = ΔXᵀPΔX decreases along the linear closed loop; on the nonlinear design model with the
    clipped LQR the sampled points of the surface V = c must still satisfy V(X_{k+1}) < V(X_k)
    (a positively invariant level set). Bisection in log10(c). A sampled estimate of (4.57), not
    a certificate.
    """
    P, ds, F = setup.lqr.P, setup.delta_s, setup.lqr.F
    n = ds.size
    L = np.linalg.cholesky(np.linalg.inv(P))
    rng = np.random.default_rng(seed)
    Z = rng.normal(size=(n_dirs, 2 * n))
    Z /= np.linalg.norm(Z, axis=1, keepdims=True)

    def ok(c: float) -> bool:
        for z in Z:
            dX = math.sqrt(c) * (L @ z)
            d, dp = ds + dX[:n], ds + dX[n:]
            u = np.clip(-F @ dX, setup.u_min, setup.u_max)
            nxt = setup.model.step(d, dp, u)
            Vn = setup.lqr.lyapunov(np.concatenate([nxt - ds, d - ds]))
            if not (math.isfinite(Vn) and Vn < c):
                return False
        return True

    lo, hi = -10.0, 8.0
    if not ok(10.0 ** lo):
        raise ControllerConfigError('could not find a level set of V inside the LQR region')
    if ok(10.0 ** hi):
        return 10.0 ** hi
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if ok(10.0 ** mid):
            lo = mid
        else:
            hi = mid
    return 10.0 ** lo


# ---------------------------------------------------------------------- registry factories
def make_lqr(sim: Any, **params: Any) -> LQRController:
    """'lqr': u = -F(X - Xs) (4.44), Q (4.31), R = ρ, linearized from the design model of
    ``build_setup`` — by default the one that keeps the transconductances (the text's G = 0
    model with ``transconductances=False``)."""
    design, _ = _split(params, (), 'lqr')
    setup = build_setup(sim, **design)
    return LQRController(setup.lqr, setup.u_min, setup.u_max)


def make_nmpc(sim: Any, **params: Any) -> PredictiveController:
    """'nmpc': Algorithm 4.3 (horizon 4, ≤ 10 CDFP iterations, clipped, by default)."""
    design, kw = _split(params, _NMPC_KEYS, 'nmpc')
    return _nmpc(build_setup(sim, **design), False, **kw)


def make_coordinated(sim: Any, **params: Any) -> PredictiveController:
    """'coordinated': Algorithm 4.4, u = uN - Fa(Y_k - Ys) - Fb(Y_{k-1} - Ys)."""
    design, kw = _split(params, _NMPC_KEYS, 'coordinated')
    return _nmpc(build_setup(sim, **design), True, **kw)


def make_coordinated_switch(sim: Any, **params: Any) -> SwitchingController:
    """'coordinated-switch': fixed switching time (4.50), default T = 3 s after reset."""
    p = dict(params)
    T = float(p.pop('switch_time_s', 3.0))
    design, kw = _split(p, _NMPC_KEYS, 'coordinated-switch')
    setup = build_setup(sim, **design)
    return SwitchingController(_nmpc(setup, False, **kw),
                               LQRController(setup.lqr, setup.u_min, setup.u_max),
                               rule='time', switch_time_s=T, h_s=setup.h_s)


def make_coordinated_lyapunov(sim: Any, **params: Any) -> SwitchingController:
    """'coordinated-lyapunov': switch when V(X) ≤ level (default: estimated, estimate_lqr_level)."""
    p = dict(params)
    level = p.pop('level', None)
    design, kw = _split(p, _NMPC_KEYS, 'coordinated-lyapunov')
    setup = build_setup(sim, **design)
    level = estimate_lqr_level(setup) if level is None else float(level)
    return SwitchingController(_nmpc(setup, False, **kw),
                               LQRController(setup.lqr, setup.u_min, setup.u_max),
                               rule='lyapunov', level=level, h_s=setup.h_s)


def make_coordinated_reference(sim: Any, **params: Any) -> SwitchingController:
    """'coordinated-reference': NMPC tracking an exponential reference (τ = 0.5 s), then LQR."""
    p = dict(params)
    level = p.pop('level', None)
    tau = float(p.pop('tau_s', 0.5))
    design, kw = _split(p, _NMPC_KEYS, 'coordinated-reference')
    setup = build_setup(sim, **design)
    level = estimate_lqr_level(setup) if level is None else float(level)
    ref = ExponentialReference(setup.delta_s, tau, setup.h_s)
    nmpc = PredictiveController(setup.model, setup.weights, delta_s=setup.delta_s,
                                u_min=setup.u_min, u_max=setup.u_max, lqr=setup.lqr,
                                reference=ref, **kw)
    return SwitchingController(nmpc, LQRController(setup.lqr, setup.u_min, setup.u_max),
                               rule='lyapunov', level=level, h_s=setup.h_s)
