"""Multimachine plant on the standard (PSS/E) dynamic models: the ``dynamics: full`` plant of a
``psse:`` case (docs/standard-models.md, "The multimachine plant").

Network and operating point are those of the classical case the same RAW file gives
(``tcsc_sim.psse.convert``): the case buses, branches (circuits, transformers, end shunts), fixed
shunts, the TCSCs and the solved power flow; loads are constant admittances at the solved
voltages (``tcsc_sim.grid.network.operating_conditions``). The machines are the DYR records:

* ``GENROU`` (``tcsc_sim.plants.standard.Genrou``) as PSS/E's Norton source: the current
  ``E''/(Ra + j X''d)`` behind the admittance ``1/(Ra + j X''d)`` added to the Ybus at its bus,
  converted from MBASE to SBASE (``I_sys = I_mbase MBASE/SBASE``, ``Z_sys = Z_mbase SBASE/MBASE``);
  Ra = ZR of the RAW generator record, whose ZX must equal X''d (PSS/E's ZSORCE);
* ``GENCLS``: E' constant behind ZSORCE = ZR + j ZX (Norton likewise), swing equation
  ``2H dΔω/dt = (PMECH - D Δω)/(1 + Δω) - Pe`` as GENROU's;
* exciters (SEXS, IEEEX1, EXDC2) give EFD, TGOV1 gives PMECH, IEEEST gives VOTHSG to the exciter
  (inputs per its ICS: 1 speed deviation, 3 electrical power on MBASE, 4 accelerating power,
  5 terminal voltage); without an exciter EFD is constant, without a governor PMECH is.

Per evaluation: Norton currents of the machines -> bus voltages of the machine buses through the
network impedance ``Z = Y(u, topology)^-1`` restricted to those buses (computed once per topology
and held command u: one LU of the bus admittance matrix) -> PSS output, exciter EFD and governor
PMECH (``output``) -> every model's ``derivatives``. The machines are batched: one stacked model
per (model class, set of bypassed blocks), whose parameters are arrays over its machines, so that
one call of the library's ``derivatives`` evaluates them all.

Integration: fixed-step RK4 with ``substeps`` steps per control interval (an interval split by a
switching instant gets proportionally many per segment) and the models' ``project`` after every
step (the non-windup limits; the library's recommendation). Faults ground their bus (V = 0), line
trips open circuits, exactly as the classical plant reads ``scenario.topology_timeline()``; a TCSC
adds ``j u_k`` to the series admittance of its line (the network algebra of
``tcsc_sim.grid.network``, (2.62)).

Machines are numbered as the classical import numbers them (RAW generator order; the reference is
the swing-bus machine, or the case's ``reference_machine``). ``Sample``: ``rel_angles_rad`` =
δ_i - δ_ref (GENROU: q-axis angle; GENCLS: angle of E'), ``speeds_pu`` = 1 + Δω,
``tcsc_phasors`` = [|V_from|, ∠V_from, |V_to|, ∠V_to] (angles relative to δ_ref),
``electrical_power_pu`` = terminal power on SBASE; extra: ``tcsc<k>_p_pu``/``q_pu`` (flow into
the TCSC line at its from bus), ``efd_pu_<i>``, ``pm_pu_<i>`` (MBASE), ``vt_pu_<i>``.

The controllers are designed on ``sim.case``, which is the classical case of the same RAW/DYR
(``StandardMultimachineCase`` is a ``ClassicalMultimachineCase``): the Chapter 4 controllers
design on the classical model and act on this plant.
"""
from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from tcsc_sim.case import CaseError
from tcsc_sim.events import (Fault, MechanicalPowerModulation, ParameterOverride, Scenario,
                             ScenarioError, Topology, VoltageModulation)
from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase
from tcsc_sim.grid.network import line_admittance_of, operating_conditions
from tcsc_sim.grid.powerflow import build_ybus
from tcsc_sim.plants.standard import (MODELS, ExciterInputs, Genrou, GovernorInputs,
                                      ModelDataError, PssInputs)
from tcsc_sim.plants.standard.base import QuadraticSaturation
from tcsc_sim.plants.timeline import config_at, integrate_interval
from tcsc_sim.psse.errors import PsseFormatError
from tcsc_sim.psse.model import Gencls as GenclsRecord
from tcsc_sim.psse.model import PsseCase
from tcsc_sim.sample import Sample

__all__ = ['StandardMultimachineCase', 'StandardMultimachineSimulator', 'stack_models']

#: IEEEST input signal codes this plant feeds (PSS/E ICS)
PSS_INPUTS = {1: 'rotor speed deviation', 3: 'electrical power (MBASE)',
              4: 'accelerating power (MBASE)', 5: 'terminal voltage'}


# ------------------------------------------------------------------------------ the case

@dataclass
class StandardMultimachineCase(ClassicalMultimachineCase):
    """A ``psse:`` case run on its standard dynamic models (``dynamics: full``).

    All fields of the classical case of the same RAW/DYR (the controllers' design model, the
    network, the TCSCs, the power flow), plus the PSS/E data (``psse``) the machines come from.
    """

    psse: PsseCase | None = None
    model: str = 'multimachine_standard'

    @classmethod
    def from_classical(cls, mm: ClassicalMultimachineCase, pcase: PsseCase
                       ) -> 'StandardMultimachineCase':
        """The full-dynamics case of a classical case converted from ``pcase``; its machine
        models are built and initialized once here, so bad data or a set point beyond a limit
        is reported at load time (ModelDataError / ModelInitError, naming the record and field)."""
        kw = {f.name: getattr(mm, f.name) for f in fields(ClassicalMultimachineCase)}
        kw['model'] = 'multimachine_standard'
        case = cls(**kw, psse=pcase)
        case.machine_models()
        return case

    @classmethod
    def from_dict(cls, data: dict, source: str = '<dict>') -> 'StandardMultimachineCase':
        raise CaseError(f'{source}: model: multimachine_standard is built from PSS/E data: give '
                        f'psse: {{raw: FILE, dyr: FILE}} (dynamics: full)')

    def machine_models(self) -> '_Machines':
        """The machines' models and equilibrium (cached)."""
        cached = getattr(self, '_machines_cache', None)
        if cached is None:
            cached = _Machines(self)
            object.__setattr__(self, '_machines_cache', cached)
        return cached

    def make_simulator(self, scenario=None, h_s: float = 1 / 60, **options):
        return StandardMultimachineSimulator(self, scenario, h_s=h_s, **options)


# ------------------------------------------------------------------------------ batching

class _Param(np.ndarray):
    """A parameter array of a stacked model: arithmetic as an ndarray (results plain arrays);
    ``p == scalar`` is one bool (the library's bypass tests ``if T == 0.0``; a group holds only
    machines whose zero parameters coincide, so the answer is the same for all)."""

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        inputs = tuple(np.asarray(i) if isinstance(i, _Param) else i for i in inputs)
        return getattr(ufunc, method)(*inputs, **kwargs)

    def __eq__(self, other):
        return bool(np.all(np.asarray(self) == other))

    def __ne__(self, other):
        return not self.__eq__(other)

    __hash__ = None


class _VecSaturation:
    """QuadraticSaturation of several machines at once (A, B per machine)."""

    def __init__(self, sats: list[QuadraticSaturation]) -> None:
        self.a = np.array([s.a for s in sats])
        self.b = np.array([s.b for s in sats])
        self.on = np.array([s.active for s in sats])
        self.active = bool(self.on.any())

    def __call__(self, x):
        x = np.asarray(x, dtype=float)
        if not self.active:
            return np.zeros_like(x)
        xs = np.where(x > 0.0, x, 1.0)
        return np.where(self.on & (x > self.a), self.b * (xs - self.a) ** 2 / xs, 0.0)


def _stack_value(vals: list):
    if all(v is None for v in vals):
        return None
    if isinstance(vals[0], QuadraticSaturation):
        return _VecSaturation(vals)
    if isinstance(vals[0], tuple):
        return tuple(_stack_value(list(col)) for col in zip(*vals))
    if isinstance(vals[0], dict):
        return {k: _stack_value([v[k] for v in vals]) for k in vals[0]}
    if isinstance(vals[0], (int, float, complex, np.number)) and not isinstance(vals[0], bool):
        if all(v == vals[0] for v in vals):
            return vals[0]
        return np.array(vals).view(_Param)
    if all(v == vals[0] for v in vals):
        return vals[0]
    raise TypeError(f'cannot stack {vals!r}')


def stack_models(models: list) -> Any:
    """One model whose parameters are arrays over ``models`` (same class, same bypassed blocks):
    its ``derivatives``/``output``/``project`` evaluate all of them on states of shape (n, B)."""
    cls = type(models[0])
    if len(models) == 1:
        return models[0]
    obj = object.__new__(cls)
    for f in fields(cls):
        vals = [getattr(m, f.name) for m in models]
        object.__setattr__(obj, f.name, vals[0] if f.name == 'record' else _stack_value(vals))
    for attr in ('_c', '_sat', '_den', '_order'):
        if attr in models[0].__dict__:
            object.__setattr__(obj, attr, _stack_value([m.__dict__[attr] for m in models]))
    return obj


def _group_key(model) -> tuple:
    """Models that can share one stacked model: same class, same zero (bypassed) CONs."""
    zeros = tuple(getattr(model, f.name) == 0.0 for f in fields(model)
                  if isinstance(getattr(model, f.name), float))
    nones = tuple(getattr(model, f.name) is None for f in fields(model))
    return (type(model).__name__, zeros, nones, model.__dict__.get('_order'))


class _SexsBank:
    """SEXS (TE > 0) fused over machines: the library's equations (tcsc_sim.plants.standard.
    exciters.Sexs) with one pass for output and derivatives; same call signature."""

    LIMITS_TIMES_VT = False

    def __init__(self, models) -> None:
        a = lambda n: np.array([getattr(m, n) for m in models], dtype=float)    # noqa: E731
        self.ta_tb, self.tb, self.k, self.te = a('ta_tb'), a('tb'), a('k'), a('te')
        self.emin, self.emax = a('emin'), a('emax')

    def output(self, x, inputs):
        return np.minimum(np.maximum(x[1], self.emin), self.emax)

    def derivatives(self, x, inputs):
        u = inputs.vref - inputs.ecomp + inputs.vs
        e = u - x[0]
        f = (self.k * (x[0] + self.ta_tb * e) - x[1]) / self.te
        hold = ((x[1] >= self.emax) & (f > 0.0)) | ((x[1] <= self.emin) & (f < 0.0))
        return np.stack([e / self.tb, np.where(hold, 0.0, f)])

    def project(self, x):
        x = np.array(x, dtype=float, copy=True)
        x[1] = np.minimum(np.maximum(x[1], self.emin), self.emax)
        return x


class _Tgov1Bank:
    """TGOV1 fused over machines: the library's equations (tcsc_sim.plants.standard.governors.
    Tgov1); same call signature."""

    LIMITS_TIMES_VT = False

    def __init__(self, models) -> None:
        a = lambda n: np.array([getattr(m, n) for m in models], dtype=float)    # noqa: E731
        self.r, self.t1, self.t2, self.t3, self.dt = a('r'), a('t1'), a('t2'), a('t3'), a('dt')
        self.vmin, self.vmax = a('vmin'), a('vmax')
        self.t2_t3 = self.t2 / self.t3

    def output(self, x, inputs):
        valve = np.minimum(np.maximum(x[0], self.vmin), self.vmax)
        return x[1] + self.t2_t3 * (valve - x[1]) - self.dt * inputs.speed

    def derivatives(self, x, inputs):
        f = ((inputs.pref - inputs.speed) / self.r - x[0]) / self.t1
        hold = ((x[0] >= self.vmax) & (f > 0.0)) | ((x[0] <= self.vmin) & (f < 0.0))
        valve = np.minimum(np.maximum(x[0], self.vmin), self.vmax)
        return np.stack([np.where(hold, 0.0, f), (valve - x[1]) / self.t3])

    def project(self, x):
        x = np.array(x, dtype=float, copy=True)
        x[0] = np.minimum(np.maximum(x[0], self.vmin), self.vmax)
        return x


def batch_model(models: list):
    """The batched model of a group: a fused bank for SEXS (TE > 0) and TGOV1, else the
    library's model with stacked parameters (``stack_models``)."""
    name = type(models[0]).__name__
    if name == 'Sexs' and all(m.te > 0.0 for m in models):
        return _SexsBank(models)
    if name == 'Tgov1':
        return _Tgov1Bank(models)
    return stack_models(models)


@dataclass
class _Group:
    """Machines (indices into the GENROU list) sharing one stacked control model."""

    kind: str
    model: Any
    members: np.ndarray          # GENROU positions
    machines: np.ndarray         # machine positions (0-based, case order)
    x0: np.ndarray               # (n_states, n)
    ref: np.ndarray              # vref (exciter) / pref (governor) / ics (stabilizer)
    pss_ics: np.ndarray | None = None
    sl: Any = None


class _Machines:
    """The machine models of a StandardMultimachineCase and their equilibrium."""

    def __init__(self, case: StandardMultimachineCase) -> None:
        pc = case.psse
        self.sbase = sb = pc.sbase
        gens = [g for g in pc.generators if g.stat == 1]
        if len(gens) != case.n_gen:
            raise CaseError(f'{case.source}: {len(gens)} in-service generators but {case.n_gen} '
                            'case machines')
        op = operating_conditions(case)
        self.op = op
        idx = case.bus_index
        self.n = n = case.n_gen
        self.mbase = np.array([g.mbase for g in gens])
        self.genrou: list[Genrou] = []
        self.ir: list[int] = []            # machine positions of the GENROU machines
        self.ic: list[int] = []            # machine positions of the GENCLS machines
        self.gencls_e = []                 # complex E' (MBASE voltage), constant magnitude
        self.gencls_h, self.gencls_d, self.gencls_pm = [], [], []
        zs = np.zeros(n, dtype=complex)
        x_r, efd0, pm0 = [], [], []
        self.v0 = np.array([op.V[idx[g.bus]] for g in case.generators])
        for i, (g, cg) in enumerate(zip(gens, case.generators)):
            if g.i != cg.bus:
                raise CaseError(f'{case.source}: machine {i + 1}: RAW generator at bus {g.i}, case '
                                f'generator at bus {cg.bus}')
            rec = pc.machine_record(g.i, g.id)
            s_m = op.S_gen[i] * sb / g.mbase           # terminal output on MBASE
            v = self.v0[i]
            if isinstance(rec, GenclsRecord):
                z = complex(g.zr, g.zx)
                if z == 0:
                    raise PsseFormatError(g.file or pc.raw_file, g.line, 'ZX',
                                          f'GENCLS machine at bus {g.i} ID {g.id!r}: ZSORCE = 0; '
                                          f'a source impedance is required')
                cur = np.conj(s_m / v)
                e = v + z * cur
                self.ic.append(i)
                self.gencls_e.append(e)
                self.gencls_h.append(rec.h)
                self.gencls_d.append(rec.d)
                self.gencls_pm.append((e * np.conj(cur)).real)
                if rec.h <= 0:
                    raise PsseFormatError(rec.file, rec.line, 'H', f'GENCLS at bus {g.i} ID '
                                          f'{g.id!r}: H = {rec.h}; H > 0 is required (no '
                                          f'infinite bus in the standard-model plant)')
                zs[i] = z
                continue
            gen = Genrou.from_record(rec, ra=g.zr, omega_b=case.omega_b)
            if abs(g.zx - gen.xd_pp) > 1e-6 * max(1.0, gen.xd_pp):
                raise PsseFormatError(g.file or pc.raw_file, g.line, 'ZX',
                                      f"generator at bus {g.i} ID {g.id!r}: ZSORCE ZX = {g.zx} "
                                      f"differs from X''d = {gen.xd_pp} of its GENROU record "
                                      f"(line {rec.line}); PSS/E's Norton source of a GENROU is "
                                      f"ZR + j X''d, ZX = X''d is required")
            gi = gen.initialize(v, s_m.real, s_m.imag)
            self.genrou.append(gen)
            self.ir.append(i)
            x_r.append(gi.x)
            efd0.append(gi.efd)
            pm0.append(gi.pm)
            zs[i] = gen.source_impedance
        self.zs = zs
        #: Norton admittance on SBASE at each machine bus; source current factor MBASE/SBASE
        self.y_sys = (1.0 / zs) * self.mbase / sb
        self.ir_a, self.ic_a = np.array(self.ir, dtype=int), np.array(self.ic, dtype=int)
        self.nr, self.nc = len(self.ir), len(self.ic)
        self.gr = _GenrouBank(self.genrou) if self.genrou else None
        self.x_r0 = np.array(x_r).T if x_r else np.zeros((6, 0))
        self.efd0 = np.array(efd0)
        self.pm0 = np.array(pm0)
        self.gencls_e = np.array(self.gencls_e, dtype=complex)
        self.gencls_mag = np.abs(self.gencls_e)
        self.gencls_h = np.array(self.gencls_h)
        self.gencls_d = np.array(self.gencls_d)
        self.gencls_pm = np.array(self.gencls_pm)
        self.x_c0 = np.vstack([np.zeros(self.nc), np.angle(self.gencls_e)]) if self.nc else \
            np.zeros((2, 0))
        self.y_src_r = (1.0 / zs[self.ir_a]) * self.mbase[self.ir_a] / sb
        self.y_src_c = (1.0 / zs[self.ic_a]) * self.mbase[self.ic_a] / sb
        self._controls(case, gens)

    def _controls(self, case, gens) -> None:
        pc = case.psse
        pos_r = {m: k for k, m in enumerate(self.ir)}
        pos_c = {m: k for k, m in enumerate(self.ic)}
        # 'governor_c': governors of GENCLS machines (members index the GENCLS machines)
        by_kind: dict[str, dict[tuple, list]] = {'stabilizer': {}, 'exciter': {}, 'governor': {},
                                                 'governor_c': {}}
        v0 = self.v0
        has_exc = set()
        for i, g in enumerate(gens):
            ctl = pc.controls_of(g.i, g.id)
            for kind, rec in ctl.items():
                model = MODELS[rec.model].from_cons(rec.cons, bus=rec.bus, id=rec.id,
                                                    file=rec.file, line=rec.line)
                if i not in pos_r and kind == 'governor':
                    kc = pos_c[i]
                    gi = model.initialize(self.gencls_pm[kc])
                    by_kind['governor_c'].setdefault(_group_key(model), []).append(
                        (model, kc, i, gi.x, gi.pref, None))
                    continue
                if i not in pos_r:
                    raise ModelDataError(model.record, 'ID', f'a {kind} on a GENCLS machine; the '
                                         f'standard-model plant runs exciters and stabilizers on '
                                         f'GENROU machines (a GENCLS E\' is constant), governors '
                                         f'on both')
                k = pos_r[i]
                vt0 = abs(v0[i])
                if kind == 'exciter':
                    ei = model.initialize(self.efd0[k], vt0, vt0) if hasattr(model, 'vr_limits') \
                        else model.initialize(self.efd0[k], vt0)
                    item = (ei.model, k, i, ei.x, ei.vref, None)
                    has_exc.add(k)
                elif kind == 'governor':
                    gi = model.initialize(self.pm0[k])
                    item = (model, k, i, gi.x, gi.pref, None)
                else:
                    ics, ib = rec.icons
                    if ics not in PSS_INPUTS:
                        raise ModelDataError(model.record, 'ICS',
                                             f'IEEEST input signal code ICS = {ics} is not fed by '
                                             f'this plant; ICS in {sorted(PSS_INPUTS)} '
                                             f'({", ".join(PSS_INPUTS.values())}) is supported')
                    if ib not in (0, g.i):
                        raise ModelDataError(model.record, 'IB', f'IEEEST remote bus IB = {ib}; '
                                             f'only the machine\'s own bus (IB = 0) is supported')
                    s_m = self.op.S_gen[i] * self.sbase / g.mbase
                    u0 = {1: 0.0, 3: s_m.real, 4: 0.0, 5: vt0}[ics]
                    item = (model, k, i, model.initialize(u0).x, 0.0, ics)
                by_kind[kind].setdefault(_group_key(item[0]), []).append(item)
        self.has_exciter = np.zeros(self.nr, dtype=bool)
        self.has_exciter[list(has_exc)] = True
        self.groups: dict[str, list[_Group]] = {}
        for kind, groups in by_kind.items():
            out = []
            for items in groups.values():
                models = [it[0] for it in items]
                g = _Group(kind, batch_model(models), np.array([it[1] for it in items]),
                           np.array([it[2] for it in items]),
                           np.array([it[3] for it in items]).T,
                           np.array([it[4] for it in items], dtype=float),
                           None if kind != 'stabilizer' else np.array([it[5] for it in items]))
                g.singles = models
                out.append(g)
            self.groups[kind] = out
        self.all_groups = [g for kind in ('stabilizer', 'exciter', 'governor', 'governor_c')
                           for g in self.groups[kind]]
        # state layout: GENROU (6, nr) | GENCLS (2, nc) | groups
        a = 6 * self.nr
        self.sl_r = slice(0, a)
        self.sl_c = slice(a, a + 2 * self.nc)
        a += 2 * self.nc
        for g in self.all_groups:
            n = g.x0.size
            g.sl = slice(a, a + n)
            a += n
        self.n_states = a
        x0 = np.zeros(a)
        x0[self.sl_r] = self.x_r0.ravel()
        x0[self.sl_c] = self.x_c0.ravel()
        for g in self.all_groups:
            x0[g.sl] = g.x0.ravel()
        self.x0 = x0


def _control_time_constants(model) -> list[float]:
    """The nonzero time constants (s) of a control model's dynamic blocks."""
    names = {'Sexs': ('tb', 'te'), 'Ieeex1': ('tr', 'ta', 'tb', 'te', 'tf1'),
             'Exdc2': ('tr', 'ta', 'tb', 'te', 'tf1'), 'Tgov1': ('t1', 't3'),
             'Ieeest': ('t2', 't4', 't6')}.get(type(model).__name__, ())
    out = [float(getattr(model, n)) for n in names if getattr(model, n) > 0]
    if type(model).__name__ == 'Ieeest':
        out += [float(a) for a in (model.a1, model.a2 ** 0.5, model.a3, model.a4 ** 0.5) if a > 0]
    return out


def auto_substeps(mach: '_Machines', h_s: float) -> int:
    """RK4 steps per control interval so that the step is at most the fastest time constant of
    the plant (GENROU's short-circuit subtransient T''d = T''do X''d/X'd, T''q likewise; the
    exciter, governor and stabilizer lags). |h lambda| <= 1 keeps RK4 well inside its stability
    region (2.78 on the real axis) and its step-halving error small (docs/standard-models.md)."""
    taus = [mach.gr.tau_min] if mach.gr is not None else []
    for g in mach.all_groups:
        for model in g.singles:
            taus += _control_time_constants(model)
    tau = min(taus) if taus else h_s
    return max(1, math.ceil(h_s / tau - 1e-9))


class _GenrouBank:
    """GENROU's equations (tcsc_sim.plants.standard.genrou) fused over the machines, with the
    intermediate quantities of the network interface reused: the same algebra as
    ``Genrou.derivatives`` term for term (checked against it in test_standard_plant.py)."""

    def __init__(self, gens: list[Genrou]) -> None:
        a = lambda f: np.array([f(g) for g in gens], dtype=float)      # noqa: E731
        c = lambda k: np.array([g._c[k] for g in gens])                # noqa: E731
        self.k3d, self.k4d, self.k3q, self.k4q = c('k3d'), c('k4d'), c('k3q'), c('k4q')
        self.k1d, self.k1q, self.gqd = c('k1d'), c('k1q'), c('gqd')
        self.inv_zs = 1.0 / c('zs')
        self.xd_xdp = a(lambda g: g.xd - g.xd_p)
        self.xdp_xl = a(lambda g: g.xd_p - g.xl)
        self.xq_xqp = a(lambda g: g.xq - g.xq_p)
        self.xqp_xl = a(lambda g: g.xq_p - g.xl)
        self.inv_tdo_p = a(lambda g: 1.0 / g.tdo_p)
        self.inv_tqo_p = a(lambda g: 1.0 / g.tqo_p)
        self.inv_tdo_pp = a(lambda g: 1.0 / g.tdo_pp)
        self.inv_tqo_pp = a(lambda g: 1.0 / g.tqo_pp)
        self.inv_2h = a(lambda g: 0.5 / g.h)
        self.d = a(lambda g: g.d)
        self.has_d = bool(np.any(self.d))
        self.omega_b = a(lambda g: g.omega_b)
        self.sat = _VecSaturation([g.saturation for g in gens])
        #: the fastest time constant of the machines (short-circuit subtransient, s)
        self.tau_min = float(min(min(g.tdo_pp * g.xd_pp / g.xd_p, g.tqo_pp * g.xd_pp / g.xq_p)
                                 for g in gens))

    def flux(self, xr):
        return self.k3d * xr[0] + self.k4d * xr[2], self.k3q * xr[1] + self.k4q * xr[3]

    def rhs(self, xr, psi_d, e_d, rot, e2, v, efd, pm, out) -> None:
        """Write dx/dt of the (6, n) states into ``out`` (6, n)."""
        eqp, edp, psikd, psikq, dw = xr[0], xr[1], xr[2], xr[3], xr[4]
        i_dq = (e2 - v) * self.inv_zs * np.conj(rot)
        i_d, i_q = i_dq.real, i_dq.imag
        if self.sat.active:
            se = self.sat(np.sqrt(psi_d * psi_d + e_d * e_d))
            sat_d, sat_q = se * psi_d, se * self.gqd * e_d
        else:
            sat_d = sat_q = 0.0
        fd = eqp - psikd - self.xdp_xl * i_d
        fq = edp - psikq + self.xqp_xl * i_q
        out[0] = (efd - (eqp + self.xd_xdp * i_d + self.k1d * fd + sat_d)) * self.inv_tdo_p
        out[1] = -(edp - self.xq_xqp * i_q + self.k1q * fq + sat_q) * self.inv_tqo_p
        out[2] = fd * self.inv_tdo_pp
        out[3] = fq * self.inv_tqo_pp
        te = psi_d * i_q + e_d * i_d
        tm = (pm - self.d * dw) / (1.0 + dw) if self.has_d else pm / (1.0 + dw)
        out[4] = (tm - te) * self.inv_2h
        out[5] = self.omega_b * dw


# ------------------------------------------------------------------------------ the simulator

class StandardMultimachineSimulator:
    """Step API (tcsc_sim.simulator.Simulator) of a StandardMultimachineCase.

    Options: ``substeps`` (RK4 steps per control interval; default None: the fewest steps with
    h <= the fastest time constant of the models, ``auto_substeps``: one step per cycle on
    Kundur with SEXS + TGOV1, three on ieee39), ``method`` ('rk4' only).
    """

    def __init__(self, case: StandardMultimachineCase, scenario: Scenario | None = None, *,
                 h_s: float = 1 / 60, substeps: int | None = None, method: str = 'rk4') -> None:
        if not (isinstance(h_s, (int, float)) and math.isfinite(h_s) and h_s > 0):
            raise ValueError(f'h_s must be a positive number of seconds, got {h_s!r}')
        if substeps is None:
            substeps = auto_substeps(case.machine_models(), h_s)
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f'substeps must be an integer >= 1, got {substeps!r}')
        if method != 'rk4':
            raise ValueError(f"method: the standard-model plant integrates with 'rk4' (fixed "
                             f"step, project after each step), got {method!r}")
        self.case = case
        self.scenario = scenario if scenario is not None else Scenario()
        self.h_s = float(h_s)
        self.substeps = int(substeps)
        self.mach = m = case.machine_models()
        self.n_tcsc = len(case.tcscs)
        self.u_min, self.u_max = case.u_min, case.u_max
        self.machine_ids = case.machine_ids
        self.ref = case.reference
        self.others = [i for i in range(case.n_gen) if i != self.ref]
        self.omega_b = case.omega_b
        self._validate_scenario()
        timeline = self.scenario.topology_timeline()
        self._topo_initial = self._topo_key(timeline[0][1])
        #: (t, topology key) from t = 0, for tcsc_sim.plants.timeline
        self._timeline = [(0.0, self._topo_initial),
                          *((t, self._topo_key(topo)) for t, topo in timeline[1:])]
        #: initial rotor-angle offsets (rad, per machine) added at reset (round-off ensembles)
        self.angle_offset_rad = np.zeros(case.n_gen)
        self._Z: dict[tuple, tuple] = {}
        self._ybase: dict[tuple, np.ndarray] = {}
        idx = case.bus_index
        self._gen_rows = np.array([idx[g.bus] for g in case.generators])
        self._tcsc_rows = [(idx[t.line[0]], idx[t.line[1]]) for t in case.tcscs]
        self._tcsc_y = [complex(line_admittance_of(case, t.line + (t.ckt,))) for t in case.tcscs]
        region = case.stability_region
        self._angle_bounds = None if region.rel_angle_deg is None else \
            (math.radians(region.rel_angle_deg[0]), math.radians(region.rel_angle_deg[1]))
        self._speed_bounds = region.speed_pu
        self._needs_inputs_to_project = any(getattr(g.model, 'LIMITS_TIMES_VT', False)
                                            for g in m.groups['exciter'])
        self.reset()

    # ------------------------------------------------------------------ scenario and topology
    def _validate_scenario(self) -> None:
        case = self.case
        buses = set(case.bus_numbers)
        for ev in self.scenario.events:
            if isinstance(ev, (VoltageModulation, MechanicalPowerModulation, ParameterOverride)):
                raise ScenarioError(f'{type(ev).__name__} is not supported by the standard-model '
                                    'plant (faults and line trips are)')
            if isinstance(ev, Fault) and ev.bus not in buses:
                raise ScenarioError(f'fault bus {ev.bus} is not a bus of {case.name}; buses: '
                                    f'{sorted(buses)}')
        self.scenario.check_line_trips(case, 'standard-model plant')

    def _topo_key(self, topo: Topology) -> tuple:
        out: set[tuple[int, int, str]] = set()
        for key in topo.lines_out:
            out.update(self.case.circuit_keys(key))
        return tuple(sorted(topo.faulted)), tuple(sorted(out))

    def topology(self, t: float) -> tuple:
        """The topology key in force at time ``t`` (a switching at exactly ``t`` counts)."""
        return config_at(self._timeline, t)

    def _network(self, topo, u: np.ndarray) -> tuple:
        """(Z_G, Z_T) of a topology and held u: machine-bus and TCSC-bus voltages per unit of
        the machines' Norton currents (SBASE), cached."""
        key = (topo, tuple(u.tolist()))
        val = self._Z.get(key)
        if val is not None:
            return val
        if len(self._Z) > 256:
            self._Z.clear()
        Y0 = self._ybase.get(topo)
        case = self.case
        if Y0 is None:
            faulted, out = topo
            Y0 = build_ybus(case, out_of_service=out, shunts=self.mach.op.load_admittance)
            Y0[self._gen_rows, self._gen_rows] += self.mach.y_sys
            self._ybase[topo] = Y0
        Y = Y0.copy()
        for k, (a, b) in enumerate(self._tcsc_rows):
            if u[k]:
                ju = 1j * u[k]
                Y[a, a] += ju
                Y[b, b] += ju
                Y[a, b] -= ju
                Y[b, a] -= ju
        faulted = {case.bus_index[b] for b in topo[0]}
        keep = np.array([i for i in range(Y.shape[0]) if i not in faulted])
        pos = {b: k for k, b in enumerate(keep.tolist())}
        n = case.n_gen
        rhs = np.zeros((keep.size, n), dtype=complex)
        live = [i for i, r in enumerate(self._gen_rows) if r in pos]
        for i in live:
            rhs[pos[self._gen_rows[i]], i] = 1.0
        X = np.linalg.solve(Y[np.ix_(keep, keep)], rhs)
        full = np.zeros((Y.shape[0], n), dtype=complex)
        full[keep] = X
        ZG = full[self._gen_rows]
        ZT = full[[r for pair in self._tcsc_rows for r in pair]] if self._tcsc_rows else \
            np.zeros((0, n), dtype=complex)
        val = (ZG, ZT)
        self._Z[key] = val
        return val

    # ------------------------------------------------------------------ the equations
    def _algebra(self, x: np.ndarray, ZG: np.ndarray):
        """Norton currents and machine-bus voltages (SBASE) of the state x."""
        m = self.mach
        xr = x[m.sl_r].reshape(6, m.nr)
        if m.nc == 0:
            psi_d, e_d = m.gr.flux(xr)
            d = xr[5]
            rot = np.sin(d) - 1j * np.cos(d)
            e2 = (e_d + 1j * psi_d) * rot
            I = e2 * m.y_src_r
            self._inter = (psi_d, e_d, rot, e2)
            return xr, I, ZG @ I
        I = np.empty(m.n, dtype=complex)
        if m.nr:
            psi_d, e_d = m.gr.flux(xr)
            d = xr[5]
            rot = np.sin(d) - 1j * np.cos(d)
            e2 = (e_d + 1j * psi_d) * rot
            I[m.ir_a] = e2 * m.y_src_r
            self._inter = (psi_d, e_d, rot, e2)
        xc = x[m.sl_c].reshape(2, m.nc)
        I[m.ic_a] = m.gencls_mag * np.exp(1j * xc[1]) * m.y_src_c
        V = ZG @ I
        return xr, I, V

    def _controls_out(self, x, xr, I, V):
        """EFD, PMECH (MBASE) of the GENROU machines, PMECH of the GENCLS machines and the
        control inputs."""
        m = self.mach
        efd = m.efd0.copy()
        pm = m.pm0.copy()
        vmag = np.abs(V)
        vss = np.zeros(m.nr)
        inputs = {}
        pm_c = m.gencls_pm
        if m.groups['governor_c']:
            pm_c = pm_c.copy()
            dw_c = x[m.sl_c].reshape(2, m.nc)[0]
            for g in m.groups['governor_c']:
                xg = x[g.sl].reshape(g.x0.shape)
                inp = GovernorInputs(dw_c[g.members], g.ref)
                inputs[id(g)] = inp
                pm_c[g.members] = g.model.output(xg, inp)
        if m.groups['stabilizer']:
            vr = V[m.ir_a]
            pe_m = (vr * np.conj(I[m.ir_a] - m.y_sys[m.ir_a] * vr)).real * m.sbase / m.mbase[m.ir_a]
        speed = xr[4]
        for g in m.groups.get('governor', ()):
            xg = x[g.sl].reshape(g.x0.shape)
            inp = GovernorInputs(speed[g.members], g.ref)
            inputs[id(g)] = inp
            pm[g.members] = g.model.output(xg, inp)
        for g in m.groups.get('stabilizer', ()):
            xg = x[g.sl].reshape(g.x0.shape)
            k = g.members
            sig = np.select([g.pss_ics == 1, g.pss_ics == 3, g.pss_ics == 4],
                            [speed[k], pe_m[k], pm[k] - pe_m[k]], vmag[g.machines])
            inp = PssInputs(sig, vmag[g.machines])
            inputs[id(g)] = inp
            vss[k] = g.model.output(xg, inp)
        for g in m.groups.get('exciter', ()):
            xg = x[g.sl].reshape(g.x0.shape)
            vt = vmag[g.machines]
            inp = ExciterInputs(vt, g.ref, vss[g.members], vt)
            inputs[id(g)] = inp
            efd[g.members] = g.model.output(xg, inp)
        return efd, pm, pm_c, inputs

    def _rhs(self, x: np.ndarray, ZG: np.ndarray) -> np.ndarray:
        m = self.mach
        xr, I, V = self._algebra(x, ZG)
        dx = np.empty_like(x)
        efd, pm, pm_c, inputs = self._controls_out(x, xr, I, V)
        if m.nr:
            psi_d, e_d, rot, e2 = self._inter
            m.gr.rhs(xr, psi_d, e_d, rot, e2, V if m.nc == 0 else V[m.ir_a], efd, pm,
                     dx[m.sl_r].reshape(6, m.nr))
        if m.nc:
            xc = x[m.sl_c].reshape(2, m.nc)
            pe = (m.gencls_mag * np.exp(1j * xc[1]) * np.conj(
                (m.gencls_mag * np.exp(1j * xc[1]) - V[m.ic_a]) / m.zs[m.ic_a])).real
            dw = xc[0]
            dx[m.sl_c] = np.concatenate([((pm_c - m.gencls_d * dw) / (1.0 + dw) - pe)
                                         / (2.0 * m.gencls_h), self.omega_b * dw])
        for g in m.all_groups:
            xg = x[g.sl].reshape(g.x0.shape)
            dx[g.sl] = g.model.derivatives(xg, inputs[id(g)]).ravel()
        return dx

    def derivatives(self, x=None, u=None, topo=None) -> np.ndarray:
        """dx/dt of the whole plant at state x (default: the current state), command u and
        topology (default: the initial)."""
        x = self._x if x is None else np.asarray(x, float)
        u = np.zeros(self.n_tcsc) if u is None else np.asarray(u, float)
        return self._rhs(x, self._network(self._topo_initial if topo is None else topo, u)[0])

    def _project(self, x: np.ndarray, ZG: np.ndarray) -> np.ndarray:
        m = self.mach
        if not m.all_groups:
            return x
        inputs = None
        if self._needs_inputs_to_project:
            xr, I, V = self._algebra(x, ZG)
            inputs = self._controls_out(x, xr, I, V)[3]
        for g in m.all_groups:
            xg = x[g.sl].reshape(g.x0.shape)
            if getattr(g.model, 'LIMITS_TIMES_VT', False):
                xp = g.model.project(xg, inputs[id(g)])
            else:
                xp = g.model.project(xg)
            x[g.sl] = np.asarray(xp).ravel()
        return x

    def _integrate(self, topo, u, t0: float, t1: float) -> None:
        n = max(1, math.ceil(self.substeps * (t1 - t0) / self.h_s - 1e-6))
        h = (t1 - t0) / n
        ZG = self._network(topo, u)[0]
        x = self._x
        f = self._rhs
        for _ in range(n):
            k1 = f(x, ZG)
            k2 = f(x + 0.5 * h * k1, ZG)
            k3 = f(x + 0.5 * h * k2, ZG)
            k4 = f(x + h * k3, ZG)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            x = self._project(x, ZG)
        self._x = x

    # ------------------------------------------------------------------ API
    def reset(self) -> Sample:
        self.k = 0
        self.t_s = 0.0
        self.clamped_commands = 0
        self._x = self.mach.x0.copy()
        offsets = np.asarray(self.angle_offset_rad, dtype=float).reshape(-1)
        if offsets.size != self.case.n_gen:
            raise ValueError(f'angle_offset_rad: one offset per machine ({self.case.n_gen}), got '
                             f'{offsets.size}')
        if np.any(offsets):
            self._set_angles(self._x, self.angles(self._x) + offsets)
        self._u = np.zeros(self.n_tcsc)
        self._topo = self._topo_initial
        self.lost_synchronism_at_s: float | None = None
        d = self.angles()
        self._rel0 = [d[i] - d[self.ref] for i in self.others]
        return self._sample()

    def step(self, u) -> Sample:
        u = np.asarray(u, dtype=float).reshape(self.n_tcsc)
        if not np.all(np.isfinite(u)):
            raise ValueError(f'TCSC command must be finite, got {u.tolist()}')
        uc = np.clip(u, self.u_min, self.u_max)
        if not np.array_equal(uc, u):
            self.clamped_commands += 1
        t_a = self.k * self.h_s
        t_b = (self.k + 1) * self.h_s
        self._topo, _ = integrate_interval(
            self._timeline, t_a, t_b, lambda topo, t0, t1: self._integrate(topo, uc, t0, t1))
        self._u = uc
        self.k += 1
        self.t_s = t_b
        return self._sample()

    # ------------------------------------------------------------------ outputs
    @property
    def state(self) -> np.ndarray:
        """The full state vector (layout: GENROU (6, nr) rows E'q, E'd, psi_kd, psi_kq, speed,
        delta; GENCLS (2, nc) rows speed, delta; then the control groups)."""
        return self._x.copy()

    def angles(self, x=None) -> np.ndarray:
        """Absolute rotor angles (rad) in machine order."""
        m = self.mach
        x = self._x if x is None else x
        d = np.empty(m.n)
        d[m.ir_a] = x[m.sl_r].reshape(6, m.nr)[5]
        d[m.ic_a] = x[m.sl_c].reshape(2, m.nc)[1]
        return d

    def _set_angles(self, x: np.ndarray, d: np.ndarray) -> None:
        """Write absolute rotor angles ``d`` (machine order) into the state vector ``x``."""
        m = self.mach
        xr = x[m.sl_r].reshape(6, m.nr)
        xr[5] = d[m.ir_a]
        x[m.sl_r] = xr.ravel()
        xc = x[m.sl_c].reshape(2, m.nc)
        xc[1] = d[m.ic_a]
        x[m.sl_c] = xc.ravel()

    def speeds(self, x=None) -> np.ndarray:
        """Per-unit speed deviations Δω in machine order."""
        m = self.mach
        x = self._x if x is None else x
        w = np.empty(m.n)
        w[m.ir_a] = x[m.sl_r].reshape(6, m.nr)[4]
        w[m.ic_a] = x[m.sl_c].reshape(2, m.nc)[0]
        return w

    def _sample(self) -> Sample:
        m = self.mach
        ZG, ZT = self._network(self._topo, self._u)
        x = self._x
        xr, I, V = self._algebra(x, ZG)
        efd, pm, pm_c, _ = self._controls_out(x, xr, I, V)
        d = self.angles()
        dref = d[self.ref]
        rel = np.array([d[i] - dref for i in self.others])
        pe = (V * np.conj(I - m.y_sys * V)).real
        VT = ZT @ I
        extra: dict[str, float] = {}
        rows = []
        for k in range(self.n_tcsc):
            vf, vt = complex(VT[2 * k]), complex(VT[2 * k + 1])
            af, at = abs(vf), abs(vt)
            rows.append((af, _wrap(cmath.phase(vf) - dref) if af > 0 else 0.0,
                         at, _wrap(cmath.phase(vt) - dref) if at > 0 else 0.0))
            s = vf * ((vf - vt) * (self._tcsc_y[k] + 1j * self._u[k])).conjugate()
            extra[f'tcsc{k + 1}_p_pu'] = s.real
            extra[f'tcsc{k + 1}_q_pu'] = s.imag
        for j, i in enumerate(m.ir):
            extra[f'efd_pu_{i + 1}'] = float(efd[j])
            extra[f'pm_pu_{i + 1}'] = float(pm[j])
        for j in (g for grp in m.groups['governor_c'] for g in grp.members):
            extra[f'pm_pu_{m.ic[j] + 1}'] = float(pm_c[j])
        for i in range(m.n):
            extra[f'vt_pu_{i + 1}'] = float(abs(V[i]))
        speeds = 1.0 + self.speeds()
        lost = self._check_region(rel, speeds)
        return Sample(k=self.k, t_s=self.t_s, rel_angles_rad=rel, speeds_pu=speeds,
                      tcsc_phasors=np.array(rows, dtype=float).reshape(self.n_tcsc, 4),
                      u_pu=self._u.copy(), electrical_power_pu=pe, lost_synchronism=lost,
                      fault_on=bool(self._topo[0]), extra=extra)

    def _check_region(self, rel: np.ndarray, speeds: np.ndarray) -> bool:
        if self.lost_synchronism_at_s is not None:
            return True
        lo_w, hi_w = self._speed_bounds
        wref = speeds[self.ref]
        bad = False
        for n, i in enumerate(self.others):
            r = rel[n]
            w = 1.0 + speeds[i] - wref
            if not (lo_w <= w <= hi_w) or not math.isfinite(r):
                bad = True
            elif self._angle_bounds is not None:
                bad = not (self._angle_bounds[0] <= r <= self._angle_bounds[1])
            else:
                bad = abs(r - self._rel0[n]) > math.pi
            if bad:
                break
        if bad:
            self.lost_synchronism_at_s = self.t_s
        return bad


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi
