"""The standard-model multimachine plant (``dynamics: full``; tcsc_sim.plants.standard_multimachine).

* initialization residuals (< 1e-8) on kundur_two_area, ieee39 and Kundur with exciters, governors
  and a stabilizer; at rest for 10 s (drift < 1e-8);
* a Kundur fault on the classical and on the full plant (both physical; first-swing peaks printed
  by ``python test/test_standard_plant.py``);
* trajectories against an independent integration of the same equations (scipy DOP853 on a
  3-bus, 3-machine grid written here as RAW/DYR text, with its own network, power flow and
  per-machine library models) within 1e-6 rad;
* the batched GENROU equations and the stacked control models against the library's per-machine
  ``derivatives``;
* DYR reading of the control models, bad data and set points beyond limits (errors naming file,
  line, record, field; CLI exit code 2), the ``dynamics`` default and ``--dynamics``;
* the Chapter 4 coordinated controller on the full plant (slow).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from tcsc_sim.case import CaseError, load_case
from tcsc_sim.events import Scenario
from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase
from tcsc_sim.plants.standard import (ExciterInputs, GenrouInputs, GovernorInputs, ModelDataError,
                                      ModelInitError, PssInputs)
from tcsc_sim.plants.standard_multimachine import (StandardMultimachineCase, _GenrouBank,
                                                   stack_models)
from tcsc_sim.psse import builtin_path, parse_case
from tcsc_sim.psse.errors import PsseConsistencyError, PsseFormatError
from tcsc_sim.simulator import run_closed_loop

KUNDUR_CONTROLS = ''.join(f"{b} 'SEXS' 1 0.1 10 100 0.05 0 5 /\n"
                          f"{b} 'TGOV1' 1 0.05 0.5 1 0 2.1 7 0 /\n" for b in (1, 2, 3, 4))
KUNDUR_PSS = "1 'IEEEST' 1 1 0 0 0 0 0 0 0 0.15 0.05 0.15 0.05 1 1 5 0.1 -0.1 0 0 /\n"
KUNDUR_DC = ("1 'IEEEX1' 1 0.02 400 0.02 0 0 7.3 -7.3 1 0.8 0.03 1 0 2.47 0.035 4.5 0.47 /\n"
             "2 'EXDC2' 1 0.02 400 0.02 0 0 7.3 -7.3 0 0.8 0.03 1 0 2.47 0.035 4.5 0.47 /\n"
             "3 'SEXS' 1 0.1 10 100 0.05 0 5 /\n4 'SEXS' 1 0.1 10 100 0 0 5 /\n"
             + ''.join(f"{b} 'TGOV1' 1 0.05 0.5 1 0 2.1 7 0 /\n" for b in (1, 2, 3, 4)))


def kundur_full(tmp_path, extra: str = '', name: str = 'kfull', **keys) -> str:
    """A case YAML: bundled Kundur (TCSCs) with its DYR plus ``extra`` records, dynamics full."""
    dyr = open(builtin_path('kundur_two_area', 'dyr'), encoding='utf-8').read() + extra
    dp = tmp_path / f'{name}.dyr'
    dp.write_text(dyr)
    path = tmp_path / f'{name}.yaml'
    data = {'base_case': 'kundur_two_area',
            'psse': {'raw': builtin_path('kundur_two_area', 'raw'), 'dyr': str(dp)},
            'dynamics': 'full', 'name': name}
    data.update(keys)
    path.write_text(yaml.safe_dump(data))
    return str(path)


def builtin_full(tmp_path, name: str) -> str:
    path = tmp_path / f'{name}_full.yaml'
    path.write_text(yaml.safe_dump({'base_case': name, 'dynamics': 'full', 'name': name}))
    return str(path)


# ------------------------------------------------------------------------------ initialization

@pytest.mark.parametrize('which', ['kundur', 'ieee39', 'kundur_controls', 'kundur_pss_dc'])
def test_initialization_residuals(which, tmp_path):
    path = {'kundur': lambda: builtin_full(tmp_path, 'kundur_two_area'),
            'ieee39': lambda: builtin_full(tmp_path, 'ieee39'),
            'kundur_controls': lambda: kundur_full(tmp_path, KUNDUR_CONTROLS + KUNDUR_PSS),
            'kundur_pss_dc': lambda: kundur_full(tmp_path, KUNDUR_DC + KUNDUR_PSS)}[which]()
    case = load_case(path)
    assert isinstance(case, StandardMultimachineCase)
    sim = case.make_simulator()
    r = np.abs(sim.derivatives()).max()
    assert r < 1e-8, r
    # the network at the initial state reproduces the power-flow voltages of the machine buses
    s = sim.reset()
    vt = np.array([s.extra[f'vt_pu_{i + 1}'] for i in range(case.n_gen)])
    assert np.allclose(vt, np.abs(sim.mach.v0), atol=1e-10)
    if which == 'kundur_pss_dc':       # IEEEX1 with KE = 0 -> PSS/E's effective KE (EXDC2 here)
        groups = sim.mach.groups['exciter']
        assert any(getattr(g.model, 'ke_effective', None) is not None for g in groups)


def test_at_rest_for_10_s(tmp_path):
    sim = load_case(kundur_full(tmp_path, KUNDUR_CONTROLS + KUNDUR_PSS)).make_simulator()
    x0 = sim.state
    for _ in range(600):
        s = sim.step(np.zeros(sim.n_tcsc))
    assert np.abs(sim.state - x0).max() < 1e-8
    assert not s.lost_synchronism


def test_existing_cases_stay_classical():
    for name in ('kundur_two_area', 'ieee39', 'four_machine'):
        assert type(load_case(name)) is ClassicalMultimachineCase


def test_dynamics_default_and_choice(tmp_path):
    # a user psse: case with GENROU records: full by default; classical when asked
    for ext in ('raw', 'dyr'):
        (tmp_path / f'k.{ext}').write_text(open(builtin_path('kundur_two_area', ext)).read())
    p = tmp_path / 'k.yaml'
    p.write_text(yaml.safe_dump({'psse': {'raw': 'k.raw', 'dyr': 'k.dyr'}}))
    assert isinstance(load_case(str(p)), StandardMultimachineCase)
    p.write_text(yaml.safe_dump({'psse': {'raw': 'k.raw', 'dyr': 'k.dyr'}, 'dynamics': 'classical'}))
    assert type(load_case(str(p))) is ClassicalMultimachineCase
    p.write_text(yaml.safe_dump({'psse': {'raw': 'k.raw', 'dyr': 'k.dyr'}, 'dynamics': 'fast'}))
    with pytest.raises(CaseError, match='dynamics must be one of'):
        load_case(str(p))
    p.write_text(yaml.safe_dump({'base_case': 'four_machine', 'dynamics': 'full'}))
    with pytest.raises(CaseError, match='no psse: data'):
        load_case(str(p))
    # a GENCLS-only DYR is classical by default
    gencls = ''.join(f"{b} 'GENCLS' 1 6.5 0.0 /\n" for b in (1, 2, 3, 4))
    (tmp_path / 'c.dyr').write_text(gencls)
    p.write_text(yaml.safe_dump({'psse': {'raw': 'k.raw', 'dyr': 'c.dyr'}}))
    assert type(load_case(str(p))) is ClassicalMultimachineCase


# ------------------------------------------------------------------------------ batching

def test_batched_models_equal_the_library(tmp_path):
    sim = load_case(kundur_full(tmp_path, KUNDUR_DC + KUNDUR_PSS)).make_simulator()
    rng = np.random.default_rng(3)
    m = sim.mach
    bank = _GenrouBank(m.genrou)
    xr = m.x_r0 * (1 + 0.05 * rng.standard_normal(m.x_r0.shape)) + 0.01 * rng.standard_normal(
        m.x_r0.shape)
    v = m.v0 * (1 + 0.05 * rng.standard_normal(m.nr))
    efd, pm = m.efd0 * 1.1, m.pm0 * 0.9
    out = np.empty_like(xr)
    psi_d, e_d = bank.flux(xr)
    rot = np.sin(xr[5]) - 1j * np.cos(xr[5])
    bank.rhs(xr, psi_d, e_d, rot, (e_d + 1j * psi_d) * rot, v, efd, pm, out)
    for k, g in enumerate(m.genrou):
        ref = g.derivatives(xr[:, k], GenrouInputs(v[k], efd[k], pm[k]))
        assert np.allclose(out[:, k], ref, rtol=1e-13, atol=1e-13)
    for grp in m.all_groups:
        x = grp.x0 * (1 + 0.1 * rng.standard_normal(grp.x0.shape))
        n = x.shape[1]
        if grp.kind == 'exciter':
            inp = ExciterInputs(np.full(n, 0.97), grp.ref, np.full(n, 0.01), np.full(n, 0.97))
            one = lambda j: ExciterInputs(0.97, grp.ref[j], 0.01, 0.97)       # noqa: E731
        elif grp.kind == 'governor':
            inp = GovernorInputs(np.full(n, 0.003), grp.ref)
            one = lambda j: GovernorInputs(0.003, grp.ref[j])                 # noqa: E731
        else:
            inp = PssInputs(np.full(n, 0.002), np.full(n, 1.0))
            one = lambda j: PssInputs(0.002, 1.0)                             # noqa: E731
        d = grp.model.derivatives(x, inp)
        for j, single in enumerate(grp.singles):
            assert np.allclose(d[:, j], single.derivatives(x[:, j], one(j)), rtol=1e-14,
                               atol=1e-14)
    assert stack_models(m.genrou[:1]) is m.genrou[0]


def test_stacked_parameters_differing_between_machines():
    """stack_models with parameters that differ per machine (the _Param arrays) equals the
    column-wise library evaluation, limits active in some columns."""
    from tcsc_sim.plants.standard import MODELS

    rng = np.random.default_rng(5)
    dc = [MODELS['IEEEX1'].from_cons([0.02, ka, ta, 0, 0, 7.3, -7.3, 1, 0.8, 0.03, 1, 0, 2.47,
                                      0.035, 4.5, 0.47]) for ka, ta in ((400, 0.02), (50, 0.05),
                                                                          (200, 0.03))]
    pss = [MODELS['IEEEST'].from_cons([a1, 0, 0, 0, 0, 0, 0.15, 0.05, 0.15, 0.05, 1, 1, ks, 0.1,
                                       -0.1, 0, 0]) for a1, ks in ((0.1, 5), (0.2, 2))]
    for models, n_x in ((dc, 5), (pss, 7)):
        st = stack_models(models)
        x = rng.standard_normal((n_x, len(models)))
        if n_x == 5:
            x[2] = [7.3, -7.3, 1.0]         # VR on its limits in two columns
            inp = ExciterInputs(np.full(3, 1.0), np.array([1.2, 0.9, 1.0]), 0.0, np.full(3, 1.0))
            cols = [ExciterInputs(1.0, v, 0.0, 1.0) for v in (1.2, 0.9, 1.0)]
        else:
            inp = PssInputs(np.array([0.01, -0.02]), np.full(2, 1.0))
            cols = [PssInputs(0.01, 1.0), PssInputs(-0.02, 1.0)]
        d = st.derivatives(x, inp)
        for j, mdl in enumerate(models):
            assert np.allclose(d[:, j], mdl.derivatives(x[:, j], cols[j]), rtol=1e-14, atol=1e-14)
        if n_x == 7:
            y = st.output(x, inp)
            assert np.allclose(y, [mdl.output(x[:, j], cols[j]) for j, mdl in enumerate(models)])


# ------------------------------------------------------------------------------ a Kundur fault

FAULT = dict(fault_bus=8, fault_cycles=6, fault_at_s=0.5, trip_line='8-9:2')


def kundur_fault_runs(tmp_path, duration_s: float = 5.0):
    sc = Scenario.from_options(duration_s=duration_s, **FAULT)
    out = {}
    for label, case in (('classical', load_case('kundur_two_area')),
                        ('GENROU', load_case(builtin_full(tmp_path, 'kundur_two_area'))),
                        ('GENROU+SEXS+TGOV1', load_case(kundur_full(tmp_path, KUNDUR_CONTROLS)))):
        sim = case.make_simulator(sc)
        tr = run_closed_loop(sim, None)
        tr.samples_extra = [sim._sample().extra] if label != 'classical' else []
        out[label] = tr
    return out


def test_kundur_fault_classical_and_full_are_physical(tmp_path):
    runs = kundur_fault_runs(tmp_path)
    for label, tr in runs.items():
        rel = np.degrees(tr.rel_angles_rad)          # machines 1, 2, 4 against G3 (reference)
        t = np.asarray(tr.t_s)
        assert tr.stable, label
        pre = rel[t <= 0.5][-1]
        first = rel[(t > 0.5) & (t < 1.5)]
        # G1, G2 (area 1, exporting) swing forward against G3 after the tie fault, then return
        assert np.all(first.max(axis=0)[:2] > pre[:2] + 5.0), (label, first.max(axis=0), pre)
        assert np.all(first.max(axis=0)[:2] < pre[:2] + 60.0), label
        assert np.all(np.abs(np.asarray(tr.speeds_pu) - 1.0) < 0.02), label
    # terminal voltages back near their set points after clearing (G1: 1.03 p.u.); a fast
    # high-gain exciter without a PSS adds no inter-area damping (Kundur Example 12.6), so the
    # swing is not asserted to decay faster with it
    for label in ('GENROU', 'GENROU+SEXS+TGOV1'):
        assert abs(runs[label].samples_extra[-1]['vt_pu_1'] - 1.03) < 0.03, label


def test_round_off_members_shift_the_initial_angles(tmp_path):
    """The round-off ensemble's angle members (routines.ensemble.Member.apply) start the plant
    from offset rotor angles, as on the classical plant; a wrong number of offsets is refused."""
    from tcsc_sim.routines.ensemble import ROUND_OFF

    sim = load_case(kundur_full(tmp_path, KUNDUR_CONTROLS)).make_simulator()
    nominal = np.asarray(sim.reset().rel_angles_rad)
    member = next(m for m in ROUND_OFF if m.angle_offset_rad > 0.0)
    member.apply(sim)
    shifted = np.asarray(sim.reset().rel_angles_rad)
    off = member.offsets(4)
    expected = nominal + np.array([off[i] - off[sim.ref] for i in sim.others])
    assert np.allclose(shifted, expected, rtol=0.0, atol=1e-15)
    assert np.any(shifted != nominal)
    s = sim.step(np.zeros(sim.n_tcsc))              # runs from there, still near equilibrium
    assert np.allclose(s.rel_angles_rad, expected, atol=1e-7)
    sim.angle_offset_rad = np.zeros(3)
    with pytest.raises(ValueError, match='one offset per machine'):
        sim.reset()


def test_step_halving_error_kundur_fault(tmp_path):
    case = load_case(kundur_full(tmp_path, KUNDUR_CONTROLS))
    sc = Scenario.from_options(duration_s=3.0, **FAULT)
    a = run_closed_loop(case.make_simulator(sc), None).rel_angles_rad
    sim2 = case.make_simulator(sc)
    b = run_closed_loop(case.make_simulator(sc, substeps=2 * sim2.substeps), None).rel_angles_rad
    assert np.abs(a - b).max() < 1e-5


# ------------------------------------------------------------------------------ independent check

RAW3 = """0, 100.0, 33, 0, 0, 60.0 / three buses
THREE-BUS TEST GRID
STANDARD-MODEL PLANT CHECK
1, 'B1', 20.0, 2, 1, 1, 1, 1.02, 0.0
2, 'B2', 20.0, 3, 1, 1, 1, 1.01, 0.0
3, 'B3', 20.0, 2, 1, 1, 1, 1.00, 0.0
0 / END OF BUS DATA, BEGIN LOAD DATA
3, '1', 1, 1, 1, 300.0, 80.0, 0.0, 0.0, 0.0, 0.0, 1, 1, 0
0 / END OF LOAD DATA, BEGIN FIXED SHUNT DATA
0 / END OF FIXED SHUNT DATA, BEGIN GENERATOR DATA
1, '1', 150.0, 0.0, 9999.0, -9999.0, 1.02, 0, 200.0, 0.002, 0.25, 0.0, 0.0, 1.0, 1, 100.0, 9999.0, -9999.0, 1, 1.0
2, '1', 100.0, 0.0, 9999.0, -9999.0, 1.01, 0, 500.0, 0.003, 0.2, 0.0, 0.0, 1.0, 1, 100.0, 9999.0, -9999.0, 1, 1.0
3, '1', 60.0, 0.0, 9999.0, -9999.0, 1.00, 0, 100.0, 0.0, 0.3, 0.0, 0.0, 1.0, 1, 100.0, 9999.0, -9999.0, 1, 1.0
0 / END OF GENERATOR DATA, BEGIN BRANCH DATA
1, 3, '1', 0.01, 0.10, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1, 1, 0.0, 1, 1.0
2, 3, '1', 0.01, 0.12, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1, 1, 0.0, 1, 1.0
2, 3, '2', 0.01, 0.12, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1, 1, 0.0, 1, 1.0
1, 2, '1', 0.02, 0.30, 0.04, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1, 1, 0.0, 1, 1.0
0 / END OF BRANCH DATA, BEGIN TRANSFORMER DATA
0 / END OF TRANSFORMER DATA, BEGIN AREA DATA
0 / END OF AREA DATA, BEGIN TWO-TERMINAL DC DATA
0 / END OF TWO-TERMINAL DC DATA, BEGIN VSC DC LINE DATA
0 / END OF VSC DC LINE DATA, BEGIN IMPEDANCE CORRECTION DATA
0 / END OF IMPEDANCE CORRECTION DATA, BEGIN MULTI-TERMINAL DC DATA
0 / END OF MULTI-TERMINAL DC DATA, BEGIN MULTI-SECTION LINE DATA
0 / END OF MULTI-SECTION LINE DATA, BEGIN ZONE DATA
0 / END OF ZONE DATA, BEGIN INTER-AREA TRANSFER DATA
0 / END OF INTER-AREA TRANSFER DATA, BEGIN OWNER DATA
0 / END OF OWNER DATA, BEGIN FACTS DEVICE DATA
0 / END OF FACTS DEVICE DATA, BEGIN SWITCHED SHUNT DATA
0 / END OF SWITCHED SHUNT DATA, BEGIN GNE DATA
0 / END OF GNE DATA, BEGIN INDUCTION MACHINE DATA
0 / END OF INDUCTION MACHINE DATA
Q
"""
DYR3 = """1 'GENROU' 1 8.0 0.03 0.4 0.05 5.0 0.0 1.8 1.7 0.3 0.55 0.25 0.2 0.0392 0.2227 /
2 'GENROU' 1 6.0 0.04 0.5 0.06 4.0 1.0 1.6 1.5 0.32 0.5 0.2 0.15 0.05 0.3 /
3 'GENCLS' 1 3.0 0.5 /
1 'SEXS' 1 0.2 5 20 0.1 0 8 /
1 'TGOV1' 1 0.05 0.5 2 0 2.1 7 0 /
1 'IEEEST' 1 1 0 0 0 0 0 0 0 0.2 0.05 0 0 2 2 2 0.2 -0.2 0 0 /
2 'IEEEX1' 1 0.02 50 0.05 0 0 10 -10 1 0.8 0.03 1 0 2.47 0.035 4.5 0.47 /
2 'TGOV1' 1 0.05 0.4 2 0 1.5 6 0 /
"""


def _three_bus_case(tmp_path):
    (tmp_path / 'g3.raw').write_text(RAW3)
    (tmp_path / 'g3.dyr').write_text(DYR3)
    p = tmp_path / 'g3.yaml'
    p.write_text(yaml.safe_dump({'psse': {'raw': 'g3.raw', 'dyr': 'g3.dyr'}, 'name': 'g3'}))
    return load_case(str(p))


class IndependentThreeBus:
    """The 3-bus grid from the RAW/DYR numbers above: own Ybus, own power flow (scipy root),
    loads as admittances at that flow, per-machine library models, full network solve per
    evaluation, scipy DOP853."""

    def __init__(self):
        from scipy.optimize import root

        from tcsc_sim.plants.standard import MODELS, Genrou

        sb, wb = 100.0, 2 * math.pi * 60.0
        self.lines = [(1, 3, '1', 0.01, 0.10, 0.02), (2, 3, '1', 0.01, 0.12, 0.02),
                      (2, 3, '2', 0.01, 0.12, 0.02), (1, 2, '1', 0.02, 0.30, 0.04)]
        Y = self.ybus(())
        vs = np.array([1.02, 1.01, 1.00])
        pg = np.array([150.0, 0.0, 60.0]) / sb
        sl = np.array([0, 0, complex(300.0, 80.0)]) / sb

        def resid(th):
            V = vs * np.exp(1j * np.array([th[0], 0.0, th[1]]))
            S = V * np.conj(Y @ V)
            return [S[0].real - pg[0], S[2].real - (pg[2] - sl[2].real)]
        th = root(resid, [0.0, 0.0], tol=1e-14).x
        V = vs * np.exp(1j * np.array([th[0], 0.0, th[1]]))
        S = V * np.conj(Y @ V) + sl                 # generator outputs
        self.yload = np.conj(sl) / np.abs(V) ** 2
        mb = np.array([200.0, 500.0, 100.0])
        zr = np.array([0.002, 0.003, 0.0])
        zx = np.array([0.25, 0.2, 0.3])
        self.zs = zr + 1j * zx
        self.mb, self.sb, self.wb = mb, sb, wb
        g1 = Genrou.from_cons([8.0, 0.03, 0.4, 0.05, 5.0, 0.0, 1.8, 1.7, 0.3, 0.55, 0.25, 0.2,
                               0.0392, 0.2227], ra=0.002, omega_b=wb)
        g2 = Genrou.from_cons([6.0, 0.04, 0.5, 0.06, 4.0, 1.0, 1.6, 1.5, 0.32, 0.5, 0.2, 0.15,
                               0.05, 0.3], ra=0.003, omega_b=wb)
        self.gens = [g1, g2]
        sm = S * sb / mb
        i1, i2 = g1.initialize(V[0], sm[0].real, sm[0].imag), g2.initialize(V[1], sm[1].real,
                                                                            sm[1].imag)
        self.sexs = MODELS['SEXS'].from_cons([0.2, 5, 20, 0.1, 0, 8])
        e1 = self.sexs.initialize(i1.efd, abs(V[0]))
        ex2 = MODELS['IEEEX1'].from_cons([0.02, 50, 0.05, 0, 0, 10, -10, 1, 0.8, 0.03, 1, 0, 2.47,
                                          0.035, 4.5, 0.47])
        e2 = ex2.initialize(i2.efd, abs(V[1]))
        self.ex2 = e2.model
        self.gov1 = MODELS['TGOV1'].from_cons([0.05, 0.5, 2, 0, 2.1, 7, 0])
        self.gov2 = MODELS['TGOV1'].from_cons([0.05, 0.4, 2, 0, 1.5, 6, 0])
        self.pss = MODELS['IEEEST'].from_cons([0, 0, 0, 0, 0, 0, 0.2, 0.05, 0, 0, 2, 2, 2, 0.2,
                                               -0.2, 0, 0])
        p1 = self.gov1.initialize(i1.pm)
        p2 = self.gov2.initialize(i2.pm)
        cur3 = np.conj(sm[2] / V[2])
        self.e3 = V[2] + self.zs[2] * cur3
        self.pm3, self.h3, self.d3 = (self.e3 * np.conj(cur3)).real, 3.0, 0.5
        self.vref1, self.vref2, self.pref1, self.pref2 = e1.vref, e2.vref, p1.pref, p2.pref
        self.x0 = np.concatenate([i1.x, i2.x, [0.0, np.angle(self.e3)], e1.x, e2.x, p1.x, p2.x,
                                  self.pss.initialize(0.0).x])

    def ybus(self, out, faulted=()):
        Y = np.zeros((3, 3), complex)
        for a, b, ckt, r, x, bc in self.lines:
            if (min(a, b), max(a, b), ckt) in out:
                continue
            y = 1 / complex(r, x)
            i, j = a - 1, b - 1
            Y[i, i] += y + 0.5j * bc
            Y[j, j] += y + 0.5j * bc
            Y[i, j] -= y
            Y[j, i] -= y
        return Y

    def network(self, out, faulted):
        Y = self.ybus(out) + np.diag(self.yload) + np.diag(1 / (self.zs * self.sb / self.mb))
        keep = [i for i in range(3) if i + 1 not in faulted]
        return Y, keep

    def rhs(self, t, x, net):
        Y, keep = net
        g1, g2 = self.gens
        x1, x2, xc = x[0:6], x[6:12], x[12:14]
        xe1, xe2, xg1, xg2, xp = x[14:16], x[16:21], x[21:23], x[23:25], x[25:32]
        e1 = g1.subtransient_voltage(x1)
        e2 = g2.subtransient_voltage(x2)
        e3 = abs(self.e3) * np.exp(1j * xc[1])
        E = np.array([e1, e2, e3])
        I = E / self.zs * self.mb / self.sb
        V = np.zeros(3, complex)
        V[keep] = np.linalg.solve(Y[np.ix_(keep, keep)], I[keep])
        speed1, speed2 = x1[4], x2[4]
        pin = PssInputs(speed1, abs(V[0]))
        vss = self.pss.output(xp, pin)
        ei1 = ExciterInputs(abs(V[0]), self.vref1, vss, abs(V[0]))
        ei2 = ExciterInputs(abs(V[1]), self.vref2, 0.0, abs(V[1]))
        gi1, gi2 = GovernorInputs(speed1, self.pref1), GovernorInputs(speed2, self.pref2)
        d1 = g1.derivatives(x1, GenrouInputs(V[0], self.sexs.output(xe1, ei1),
                                             self.gov1.output(xg1, gi1)))
        d2 = g2.derivatives(x2, GenrouInputs(V[1], self.ex2.output(xe2, ei2),
                                             self.gov2.output(xg2, gi2)))
        i3 = (e3 - V[2]) / self.zs[2]
        pe3 = (e3 * np.conj(i3)).real
        dw = xc[0]
        dc = [((self.pm3 - self.d3 * dw) / (1 + dw) - pe3) / (2 * self.h3), self.wb * dw]
        return np.concatenate([d1, d2, dc, self.sexs.derivatives(xe1, ei1),
                               self.ex2.derivatives(xe2, ei2), self.gov1.derivatives(xg1, gi1),
                               self.gov2.derivatives(xg2, gi2), self.pss.derivatives(xp, pin)])

    def run(self, segments, t_eval):
        from scipy.integrate import solve_ivp

        x = self.x0
        out = []
        for (t0, t1, lines_out, faulted) in segments:
            net = self.network(lines_out, faulted)
            te = [t for t in t_eval if t0 - 1e-12 <= t < t1 - 1e-12] + ([t1] if t1 == t_eval[-1]
                                                                        else [])
            sol = solve_ivp(self.rhs, (t0, t1), x, method='DOP853', rtol=1e-11, atol=1e-12,
                            t_eval=te, args=(net,))
            out.append(sol.y)
            x = sol.y[:, -1] if sol.t[-1] == t1 else solve_ivp(
                self.rhs, (sol.t[-1], t1), sol.y[:, -1], method='DOP853', rtol=1e-11,
                atol=1e-12, args=(net,)).y[:, -1]
        return np.concatenate(out, axis=1)


def test_trajectories_agree_with_independent_integration(tmp_path):
    case = _three_bus_case(tmp_path)
    assert isinstance(case, StandardMultimachineCase)
    assert [g.bus for g in case.generators] == [1, 2, 3] and case.reference == 1
    h = 1 / 60
    # fault at bus 3 at 0.2 s for 4 cycles, circuit 2-3:2 opened at clearing; 2 s
    sc = Scenario.from_options(fault_bus=3, fault_cycles=4, fault_at_s=0.2, trip_line='2-3:2',
                               duration_s=2.0)
    sim = case.make_simulator(sc, h_s=h, substeps=16)
    assert np.abs(sim.derivatives()).max() < 1e-8
    tr = run_closed_loop(sim, None)
    ind = IndependentThreeBus()
    assert np.abs(ind.rhs(0.0, ind.x0, ind.network((), ()))).max() < 1e-8
    t = np.asarray(tr.t_s)
    tc = 0.2 + 4 / 60
    y = ind.run([(0.0, 0.2, (), ()), (0.2, tc, (), (3,)), (tc, t[-1], ((2, 3, '2'),), ())], list(t))
    d1, d2, d3 = y[5], y[11], y[13]
    ref = np.stack([d1 - d2, d3 - d2], axis=1)
    err = np.abs(np.asarray(tr.rel_angles_rad) - ref).max()
    swing = np.ptp(np.degrees(ref[:, 0]))
    assert swing > 3.0, swing             # a real swing, not a trajectory at rest
    assert err < 1e-6, err
    # no limit was hit (SEXS EFD in (0, 8), IEEEST output inside +-0.2): a clean comparison
    assert np.all((y[15] > 0) & (y[15] < 8))


# ------------------------------------------------------------------------------ data errors

def _kundur_texts():
    return (open(builtin_path('kundur_two_area', 'raw')).read(),
            open(builtin_path('kundur_two_area', 'dyr')).read())


@pytest.mark.parametrize('bad, exc, field, line', [
    ("1 'SEXS' 1 0.1 0 100 0.05 0 5 /\n", ModelDataError, 'TB', 5),
    ("1 'SEXS' 1 0.1 10 100 0.05 5 0 /\n", ModelDataError, 'EMIN', 5),
    ("1 'TGOV1' 1 0.05 0.0 1 0 2.1 7 0 /\n", ModelDataError, 'T1', 5),
    ("1 'IEEEX1' 1 0.02 400 0.02 0 0 7.3 -7.3 1 0 0.03 1 0 2.47 0.035 4.5 0.47 /\n",
     ModelDataError, 'TE', 5),
    ("1 'EXDC2' 1 0.02 400 0.02 0 0 7.3 -7.3 1 0.8 0.03 1 0 2.47 0.5 4.5 0.47 /\n",
     ModelDataError, 'SE(E2)', 5),
    ("1 'IEEEST' 1 9 0 0 0 0 0 0 0 0.15 0.05 0.15 0.05 1 1 5 0.1 -0.1 0 0 /\n", PsseFormatError,
     'ICS', 5),
    ("1 'SEXS' 1 0.1 10 100 0.05 0 5 /\n1 'SEXS' 1 0.1 10 100 0.05 0 5 /\n", PsseFormatError,
     'ID', 6),
    ("1 'SEXS' 2 0.1 10 100 0.05 0 5 /\n", PsseConsistencyError, 'ID', 5),
    ("1 'SEXS' 1 0.1 10 100 0.05 0 /\n", PsseFormatError, 'EMAX', 5),
])
def test_bad_control_records(bad, exc, field, line):
    raw, dyr = _kundur_texts()
    with pytest.raises(exc) as info:
        parse_case(raw, dyr + bad, dyr_file='k.dyr')
    assert info.value.field == field and info.value.line == line
    assert str(info.value).startswith(f'k.dyr:{line}: field {field}')


def test_set_point_beyond_a_limit_names_it(tmp_path):
    # TGOV1 VMAX 0.5 < PMECH0 = 0.78 of G1: ModelInitError naming VMAX, at load time
    with pytest.raises(ModelInitError) as info:
        load_case(kundur_full(tmp_path, "1 'TGOV1' 1 0.05 0.5 0.5 0 2.1 7 0 /\n"))
    assert info.value.field == 'VMAX' and 'violates VMAX' in str(info.value)
    with pytest.raises(ModelInitError) as info:
        load_case(kundur_full(tmp_path, "1 'SEXS' 1 0.1 10 100 0.05 0 1.5 /\n", name='k2'))
    assert info.value.field == 'EMAX'
    # an IEEEST input this plant does not feed: an error in full, ignored in classical
    pss = "1 'IEEEST' 1 2 0 0 0 0 0 0 0 0.15 0.05 0.15 0.05 1 1 5 0.1 -0.1 0 0 /\n"
    with pytest.raises(ModelDataError, match='ICS'):
        load_case(kundur_full(tmp_path, pss, name='k3'))
    assert type(load_case(kundur_full(tmp_path, pss, name='k4', dynamics='classical'))) \
        is ClassicalMultimachineCase


def test_cli_dynamics_and_bad_data_exit_2(tmp_path, capsys):
    from tcsc_control.study.cli import main

    raw, dyr = _kundur_texts()
    rp, dp = tmp_path / 'k.raw', tmp_path / 'k.dyr'
    rp.write_text(raw)
    dp.write_text(dyr + "1 'SEXS' 1 0.1 0 100 0.05 0 5 /\n")
    assert main(['simulate', '--raw', str(rp), '--dyr', str(dp), '--duration', '0.1']) == 2
    err = capsys.readouterr().err
    assert f'{dp}:5: field TB: SEXS at bus 1' in err
    assert main(['simulate', '--case', 'four_machine', '--dynamics', 'full',
                 '--duration', '0.1']) == 2
    assert 'no psse: data' in capsys.readouterr().err
    assert main(['simulate', '--case', 'kundur_two_area', '--dynamics', 'full', '--duration',
                 '0.2', '--json']) == 0
    assert '"stable": true' in capsys.readouterr().out


@pytest.mark.slow
def test_coordinated_controller_on_the_full_plant(tmp_path, capsys):
    import json

    from tcsc_control.study.cli import main

    base = ['simulate', '--case', 'kundur_two_area', '--dynamics', 'full', '--fault-bus', '8',
            '--fault-cycles', '6', '--trip-line', '8-9:2', '--duration', '5', '--json']
    assert main(base + ['--controller', 'coordinated']) == 0
    ctrl = json.loads(capsys.readouterr().out)
    assert main(base) == 0
    none = json.loads(capsys.readouterr().out)
    assert ctrl['stable'] and none['stable']
    # the coordinated controller (designed on the classical model) reduces the first swing
    assert max(ctrl['rel_angle_deg']['max'][:2]) < max(none['rel_angle_deg']['max'][:2])


if __name__ == '__main__':      # first-swing peaks of the Kundur fault, classical vs full
    import tempfile
    from pathlib import Path

    runs = kundur_fault_runs(Path(tempfile.mkdtemp()))
    print('Kundur, 6-cycle fault at bus 8 at 0.5 s, 8-9:2 opened; rel. angles to G3 (deg)')
    print(f'{"plant":<20} {"pre G1":>8} {"peak G1":>8} {"peak G2":>8} {"min G4":>8} {"final G1":>9}')
    for label, tr in runs.items():
        rel = np.degrees(tr.rel_angles_rad)
        t = np.asarray(tr.t_s)
        first = rel[(t > 0.5) & (t < 1.5)]
        print(f'{label:<20} {rel[0, 0]:8.2f} {first[:, 0].max():8.2f} {first[:, 1].max():8.2f} '
              f'{first[:, 2].min():8.2f} {rel[-1, 0]:9.2f}')
