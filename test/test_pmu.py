"""PMU measurement model (tcsc_sim.measurement): placement, frames from the plant state, rate, errors."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tcsc_sim.events import Fault, Scenario
from tcsc_sim.grid.network import full_bus_voltages
from tcsc_sim.measurement import (C37118_LIMITS, PmuErrorModel, PmuFrame, PmuModel, PmuPlacement,
                                  default_placement, tcsc_placement, terminal_placement, tve)
from tcsc_sim.simulator import make_simulator


def _gen3_fault(duration_s=2.0, trip=None):
    return Scenario(events=(Fault.cycles(3, 3.0, trip_line=trip),), duration_s=duration_s)


@pytest.fixture(scope='module')
def case():
    return make_simulator('four_machine').case


def test_default_placement_four_machine(case):
    pl = default_placement(case)
    assert [p.bus for p in pl.pmus] == [1, 2, 3, 4, 7]
    by = {p.bus: p for p in pl.pmus}
    assert by[3].generators == (3,) and by[3].branches == ((3, 7, '1'),)
    assert by[7].generators == () and by[7].branches == ((3, 7, '1'),)
    assert all(by[b].generators == (b,) for b in (1, 2, 4))
    assert [p.bus for p in terminal_placement(case).pmus] == [1, 2, 3, 4]
    assert [p.bus for p in tcsc_placement(case).pmus] == [3, 7]
    allb = {p.bus: p for p in tcsc_placement(case, all_branches=True).pmus}
    assert set(allb[7].branches) == {(3, 7, '1'), (6, 7, '1'), (7, 8, '1')}


def test_placement_from_dict_and_validation(case):
    pl = PmuPlacement.from_dict({'pmus': [{'bus': 7, 'branches': ['7-6', '3-7:1']},
                                          {'bus': 2, 'name': 'g2', 'generators': [2]}]}, case)
    assert pl.pmus[0].branches == ((6, 7, '1'), (3, 7, '1')) and pl.pmus[1].name == 'g2'
    assert PmuPlacement.from_dict(pl.to_dict(), case) == pl
    with pytest.raises(ValueError, match='bus 9'):
        PmuPlacement.from_dict([{'bus': 9}], case)
    with pytest.raises(ValueError, match='not a circuit at bus 2'):
        PmuPlacement.from_dict([{'bus': 2, 'branches': ['3-7']}], case)
    with pytest.raises(ValueError, match='machine 1 is not connected at bus 2'):
        PmuPlacement.from_dict([{'bus': 2, 'generators': [1]}], case)


def test_placement_as_case_data(tmp_path):
    """A case's ``pmus:`` rows are its default placement (what the simulator, the estimator and
    the C37.118 nodes use); bad rows are a CaseError naming the row and field, at load time."""
    import yaml

    from tcsc_sim.case import CaseError, load_case

    def case_with(rows):
        path = tmp_path / 'c.yaml'
        path.write_text(yaml.safe_dump({'base_case': 'four_machine', 'pmus': rows}))
        return load_case(str(path))

    c = case_with([{'bus': 7, 'name': 'tie', 'branches': ['6-7', '3-7:1']}, {'bus': 3, 'generators': [3]}])
    pl = default_placement(c)
    assert pl.names == ('tie', 'pmu3')
    assert pl.pmus[0].branches == ((6, 7, '1'), (3, 7, '1')) and pl.pmus[1].generators == (3,)
    sim = make_simulator(c)
    assert [f.pmu for f in PmuModel(sim).frames(sim.reset())] == ['tie', 'pmu3']
    assert [p.bus for p in default_placement(case_with([])).pmus] == [1, 2, 3, 4, 7]
    for rows, match in (([{'bus': 9}], r'pmus\[0\]\.bus: unknown bus 9'),
                        ([{'bus': 3, 'branches': ['6-7']}], r'pmus\[0\]\.branches\[0\]: circuit 6-7:1 is not at bus 3'),
                        ([{'bus': 3, 'branches': ['3-8']}], r'pmus\[0\]\.branches\[0\].*no line 3-8'),
                        ([{'bus': 2, 'generators': [1]}], r'pmus\[0\]\.generators\[0\]: machine 1 is not connected at bus 2'),
                        ([{'bus': 2, 'meters': []}], r'pmus\[0\]: unknown field'),
                        ([{'bus': 2}, {'bus': 2}], r"pmus\[1\]\.name: 'pmu2' is already")):
        with pytest.raises(CaseError, match=match):
            case_with(rows)


def test_frames_agree_with_the_plant_network():
    """TCSC-bus phasors and electrical powers from the full network equal the plant's PSP values
    (through a fault and under a varying command); the left-limit topology is the plant's."""
    sim = make_simulator('four_machine', _gen3_fault())
    pm = PmuModel(sim)
    rng = np.random.default_rng(3)
    s = sim.reset()
    idx = sim.case.bus_index
    worst = 0.0
    for _ in range(60):
        assert pm.topology_at(s.t_s) == sim._topo
        V = pm.bus_voltages(s)
        d, _ = sim.state
        ph = s.tcsc_phasors[0]
        for j, b in enumerate((3, 7)):
            ref = ph[2 * j] * np.exp(1j * (ph[2 * j + 1] + d[0]))
            worst = max(worst, abs(V[idx[b]] - ref))
        e = sim.E * np.exp(1j * d)
        pe = (e * np.conj(pm.net.generator_currents(e, V))).real
        worst = max(worst, float(np.max(np.abs(pe - s.electrical_power_pu))))
        frames = {f.bus: f for f in pm.frames(s)}
        assert frames[3].current('branch', (3, 7, '1')) is not None
        # bus 3 has circuit 3-7 only and no load: gen-3 current = circuit current (unfaulted)
        if not s.fault_on:
            assert abs(frames[3].current('generator', (3,)) - frames[3].current('branch', (3, 7, '1'))) < 1e-12
        s = sim.step(rng.uniform(-0.4, 0.3, 1))
    assert worst < 1e-12


def test_bus_voltages_match_the_reference_solution():
    sim = make_simulator('four_machine', Scenario(events=(Fault(bus=6, t_s=0.0, duration_s=0.1,
                                                                trip_line=(6, 8)),), duration_s=1.0))
    pm = PmuModel(sim)
    s = sim.reset()
    for k in range(12):
        s = sim.step([-0.3])
        topo = pm.topology_at(s.t_s)
        d, _ = sim.state
        ref, _ = full_bus_voltages(sim.case, d, s.u_pu, faulted_bus=(topo[0][0] if topo[0] else None),
                                   out_of_service=topo[1], op=sim.op)
        assert np.max(np.abs(pm.bus_voltages(s) - ref)) < 1e-12
    # after clearing, circuit 6-8 is out: its metered current is zero
    assert topo == ((), ((6, 8, '1'),))
    pl = PmuPlacement.from_dict([{'bus': 8, 'branches': ['6-8', '7-8', '4-8']}], sim.case)
    f = PmuModel(sim, pl).truth(s)[0]
    assert f.current('branch', (6, 8, '1')) == 0


def test_kcl_at_a_load_bus():
    sim = make_simulator('four_machine', _gen3_fault())
    pl = tcsc_placement(sim.case, all_branches=True)
    pm = PmuModel(sim, pl)
    s = sim.reset()
    for _ in range(3):
        s = sim.step([0.2])
    f7 = [f for f in pm.truth(s) if f.bus == 7][0]
    y7 = sim.op.load_admittance[7]
    total = sum(c.phasor for c in f7.currents) + y7 * f7.voltage
    assert abs(total) < 1e-12


def test_frequency_and_rocof_are_the_derivatives_of_the_bus_angle():
    """f = f0 (1 + θ'/ω_b), ROCOF = f0 θ''/ω_b: compared with central differences of the angle on
    a finely sampled uncontrolled swing after a cleared fault."""
    h = 1e-3
    sim = make_simulator('four_machine', Scenario(events=(Fault(bus=4, t_s=0.0, duration_s=0.05),),
                                                  duration_s=1.0), h_s=h)
    pm = PmuModel(sim)
    s = sim.reset()
    rows = []
    for _ in range(400):
        s = sim.step([0.0])
        rows.append({f.bus: f for f in pm.frames(s)})
    f0, wb = 60.0, sim.omega_b
    for bus in (2, 7):
        th = np.unwrap([r[bus].v_angle_rad for r in rows])
        freq = np.array([r[bus].freq_hz for r in rows])
        rocof = np.array([r[bus].rocof_hz_s for r in rows])
        sl = slice(150, 390)                               # well after clearing (50 ms)
        fd = f0 * (1.0 + np.gradient(th, h) / wb)
        assert np.max(np.abs(fd[sl] - freq[sl])) < 2e-4
        rd = np.gradient(freq, h)
        assert np.max(np.abs(rd[sl] - rocof[sl])) < 2e-2 * max(1.0, np.max(np.abs(rocof[sl])))
        assert np.max(np.abs(freq[sl] - f0)) > 1e-3       # it does swing


def test_reporting_rate_and_timestamps():
    sim = make_simulator('four_machine', _gen3_fault(0.5))
    pm = PmuModel(sim, rate_fps=30)
    assert pm.decimation == 2
    s = sim.reset()
    got = []
    for k in range(8):
        fr = pm.frames(s)
        got.append((s.k, len(fr), fr[0].t_s if fr else None, fr[0].seq if fr else None))
        s = sim.step([0.0])
    assert [g[1] for g in got] == [5, 0] * 4
    assert all(abs(t - k / 60) < 1e-15 and seq == k // 2 for k, n, t, seq in got if n)
    for bad in (50, 61, 0, -10):
        with pytest.raises(ValueError, match='allowed'):
            PmuModel(sim, rate_fps=bad)
    assert PmuModel(sim, rate_fps=10).decimation == 6


def test_g0_plant_refused():
    sim = make_simulator('four_machine', transconductances=False)
    with pytest.raises(ValueError, match='transconductances'):
        PmuModel(sim)


def _frame(v=1.0 + 0.2j, i=0.5 - 0.3j):
    from tcsc_sim.measurement import CurrentPhasor

    return PmuFrame('p', 1, 0.0, 0, abs(v), math.atan2(v.imag, v.real), 60.0, 0.0,
                    (CurrentPhasor('generator', (1,), abs(i), math.atan2(i.imag, i.real)),))


@pytest.mark.parametrize('cls', ['P', 'M'])
def test_error_model_within_the_class_limits(cls):
    lim = C37118_LIMITS[cls]
    em = PmuErrorModel(cls, seed=7)
    f = _frame()
    n = 4000
    tv, cv, fe, rfe = [], [], [], []
    for _ in range(n):
        g = em.apply(f)
        tv.append(tve(g.voltage, f.voltage))
        cv.append(tve(g.currents[0].phasor, f.currents[0].phasor))
        fe.append(g.freq_hz - f.freq_hz)
        rfe.append(g.rocof_hz_s - f.rocof_hz_s)
    tv, cv, fe, rfe = map(np.array, (tv, cv, fe, rfe))
    assert tv.max() <= lim.tve + 1e-15 and cv.max() <= lim.tve + 1e-15
    assert np.max(np.abs(fe)) <= lim.fe_hz + 1e-15 and np.max(np.abs(rfe)) <= lim.rfe_hz_s + 1e-15
    # RMS ≈ sigma_fraction x limit (a truncated Gaussian: slightly below)
    assert 0.30 * lim.tve < np.sqrt(np.mean(tv ** 2)) < 0.34 * lim.tve
    assert 0.30 * lim.fe_hz < np.std(fe) < 0.34 * lim.fe_hz
    assert 0.30 * lim.rfe_hz_s < np.std(rfe) < 0.34 * lim.rfe_hz_s
    assert abs(np.mean(fe)) < 0.01 * lim.fe_hz and abs(np.mean(rfe)) < 0.01 * lim.rfe_hz_s
    # seeded: the same draws again after reset
    em.reset()
    assert em.apply(f) == PmuErrorModel(cls, seed=7).apply(f)
    assert PmuErrorModel(cls, seed=8).apply(f) != PmuErrorModel(cls, seed=7).apply(f)


def test_error_model_worst_case_and_off():
    f = _frame()
    w = PmuErrorModel('M', seed=1, worst_case=True)
    for _ in range(50):
        g = w.apply(f)
        assert abs(tve(g.voltage, f.voltage) - 0.01) < 1e-12
        assert abs(abs(g.freq_hz - 60.0) - 0.01) < 1e-12
        assert abs(abs(g.rocof_hz_s) - 0.2) < 1e-12
    assert PmuErrorModel('none').apply(f) is f
    assert not PmuErrorModel().active
    with pytest.raises(ValueError, match='pmu_class'):
        PmuErrorModel('X')
    assert C37118_LIMITS['P'].rfe_hz_s == 0.4 and C37118_LIMITS['M'].rfe_hz_s == 0.2
    assert C37118_LIMITS['M-steady'].fe_hz == 0.005


def test_frames_with_errors_are_reproducible():
    def run(seed):
        sim = make_simulator('four_machine', _gen3_fault(0.2))
        pm = PmuModel(sim, pmu_class='M', seed=seed)
        s = sim.reset()
        out = []
        for _ in range(5):
            out.extend(pm.frames(s))
            s = sim.step([0.0])
        return out
    assert run(3) == run(3)
    assert run(3) != run(4)


def test_grounded_bus_reports_zero_voltage():
    sim = make_simulator('four_machine', _gen3_fault(0.2))
    pm = PmuModel(sim)
    s = sim.reset()
    s = sim.step([0.0])          # inside the fault
    f3 = [f for f in pm.frames(s) if f.bus == 3][0]
    assert s.fault_on and f3.v_pu == 0.0 and f3.freq_hz == 60.0 and f3.finite()
    assert f3.current('generator', (3,)) != 0


def test_pmus_rows_fuzzed_never_crash():
    """Any ``pmus:`` value (nested lists, mappings, numbers, strings, None) loads or raises a
    CaseError; never another exception (derandomized, so CI explores the developer's examples)."""
    pytest.importorskip('hypothesis')
    from hypothesis import HealthCheck, given, settings, strategies as st

    from importlib.resources import files

    import yaml

    from tcsc_sim.case import CaseError, case_from_dict

    data = yaml.safe_load(files('tcsc_sim.cases').joinpath('four_machine.yaml').read_text())
    scalars = st.one_of(st.none(), st.booleans(), st.integers(-3, 12), st.floats(allow_nan=True),
                        st.sampled_from(['3-7', '3-7:1', '6-7', '7-3:2', 'x', '', 'pmu3', '1']))
    values = st.recursive(scalars, lambda c: st.one_of(
        st.lists(c, max_size=3),
        st.dictionaries(st.sampled_from(['bus', 'name', 'branches', 'generators', 'meters']), c, max_size=4)),
        max_leaves=8)

    @settings(max_examples=200, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow])
    @given(values)
    def check(rows):
        try:
            case = case_from_dict(dict(data, pmus=rows), '<fuzz>')
        except CaseError:
            return
        pl = default_placement(case)
        assert all(p.bus in case.bus_numbers for p in pl.pmus)

    check()
