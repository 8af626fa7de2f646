"""System-base conversion conventions (tcsc_sim.psse.convert)."""
from __future__ import annotations

import cmath
import csv
import dataclasses
import math
import os

import numpy as np
import pytest

from tcsc_sim.psse import PsseFormatError, builtin_path, parse_case, parse_raw, read_case
from tcsc_sim.psse.convert import (branch_pu, classical_case, damping_system, h_system,
                                   impedance_system, inertia_m, load_pu, machines,
                                   reference_machine, shunt_pu, transformer_pu, winding_ratio)

from test_psse_raw import raw33

DATA = os.path.join(os.path.dirname(__file__), 'data', 'psse')


def test_machine_base_to_system_base():
    assert h_system(6.5, 900.0, 100.0) == pytest.approx(58.5, abs=1e-12)
    assert inertia_m(6.5, 900.0, 100.0) == pytest.approx(117.0, abs=1e-12)
    assert damping_system(2.0, 50.0, 100.0) == pytest.approx(1.0, abs=1e-12)
    assert impedance_system(0.3, 900.0, 100.0) == pytest.approx(0.3 / 9, abs=1e-15)
    assert impedance_system(0.01 + 0.3j, 200.0, 100.0) == pytest.approx(0.005 + 0.15j)


GENS = ["1,'1',100.0,20.0,999.0,-999.0,1.02,0,200.0,0.004,0.3",
        "3,'1',60.0,5.0,99.0,-99.0,1.01,0,50.0,0.0,0.25",
        "3,'2',0.0,0.0,99.0,-99.0,1.01,0,50.0,0.0,0.25,0,0,1,0"]          # out of service


def test_gencls_and_genrou_to_classical():
    case = parse_case(raw33(gens=GENS), "1 'GENCLS' 1 5.0 1.0 /\n3 'GENROU' 1 8.0 0.03 0.4 0.05 "
                                        "4.0 2.0 1.8 1.7 0.3 0.55 0.25 0.2 0 0 /\n")
    m1, m2 = machines(case)                  # in-service generators, numbered in RAW order
    assert (m1.number, m1.bus, m1.model) == (1, 1, 'GENCLS')
    assert m1.h == pytest.approx(10.0) and m1.M == pytest.approx(20.0)
    assert m1.D == pytest.approx(2.0)
    assert m1.xd_prime == pytest.approx(0.15) and m1.ra == pytest.approx(0.002)   # ZSORCE on MBASE
    assert m1.p_pu == pytest.approx(1.0) and m1.vs == 1.02
    assert (m2.number, m2.bus, m2.model) == (2, 3, 'GENROU')
    assert m2.M == pytest.approx(4.0) and m2.D == pytest.approx(1.0)
    assert m2.xd_prime == pytest.approx(0.6)          # X'd = 0.3 on 50 MVA, not ZX = X''d
    assert reference_machine(case) == 1
    cls = classical_case(case)
    assert [d.model for d in cls.dynamics] == ['GENCLS', 'GENCLS']
    assert cls.generators[1].zx == 0.3
    assert machines(cls) == [dataclasses.replace(m, model='GENCLS') for m in (m1, m2)]


def test_reference_machine_errors():
    two = raw33(buses=["1,'A',230,3", "2,'B',230,3", "3,'C',20,2"])
    with pytest.raises(PsseFormatError, match='2 swing buses'):
        reference_machine(parse_raw(two, 'x'))
    none = raw33(buses=["1,'A',230,2", "2,'B',230", "3,'C',20,2"])
    with pytest.raises(PsseFormatError, match='0 swing buses'):
        reference_machine(parse_raw(none, 'x'))
    nogen = raw33(buses=["1,'A',230,2", "2,'B',230,3", "3,'C',20,2"])
    with pytest.raises(PsseFormatError, match='no in-service generator'):
        reference_machine(parse_raw(nogen, 'x'))
    with pytest.raises(PsseFormatError, match='H = 0'):
        machines(parse_case(raw33(), "1 'GENCLS' 1 0.0 0 /\n3 'GENCLS' 1 3 0 /\n"))


def test_loads_shunts_branches():
    case = parse_raw(raw33(loads=["2,'1',1,1,1,150.0,50.0,10.0,5.0,2.0,-1.0"]), 'x')
    lp = load_pu(case.loads[0], case.sbase)
    assert (lp.p, lp.q, lp.ip, lp.iq, lp.yp, lp.yq) == pytest.approx((1.5, 0.5, 0.1, 0.05, 0.02,
                                                                      -0.01))
    assert shunt_pu(case.shunts[0], 100.0) == pytest.approx(0.3j)
    b = branch_pu(case.branches[1])
    assert (b.ckt, b.r, b.x, b.b, b.in_service) == ('2', 0.01, 0.1, 0.02, True)


def test_winding_ratio_codes():
    assert winding_ratio(1, 1.05, 0.0, 230.0) == 1.05
    assert winding_ratio(2, 241.5, 0.0, 230.0) == pytest.approx(1.05)
    assert winding_ratio(3, 1.05, 220.0, 230.0) == pytest.approx(1.05 * 220 / 230)
    assert winding_ratio(3, 1.05, 0.0, 230.0) == pytest.approx(1.05)


def _two_ideal_transformer_model(t1, t2, shift_deg, z, ym):
    """Independent Y matrix of: bus I -- t1 e^{j shift}:1 -- z -- 1:t2 -- bus J, ym at bus I."""
    a1 = t1 * cmath.exp(1j * math.radians(shift_deg))
    y = np.zeros((2, 2), complex)
    for col, v in enumerate(([1, 0], [0, 1])):
        vi, vj = v
        va, vb = vi / a1, vj / t2
        i = (va - vb) / z
        y[0, col] = i / a1.conjugate() + ym * vi
        y[1, col] = -i / t2
    return y


XF = {
    # (CW, CZ, CM, line 1 extras, line 2, line 3, line 4)
    'cw1 cz1': ("3,2,0,'1',1,1,1,0.001,-0.01", "0.002,0.1", "1.05,0,-10.0", "0.98"),
    'cw2 cz2': ("3,2,0,'1',2,2,1", "0.004,0.3,200.0", "21.0,22.0,30.0", "220.0,230.0"),
    'cw3 cz3 cm2': ("3,2,0,'1',3,3,2,40000.0,0.01", "500000.0,0.3,200.0", "1.02,22.0,0",
                    "0.97,230.0"),
}


@pytest.mark.parametrize('key', sorted(XF))
def test_transformer_conversion(key):
    l1, l2, l3, l4 = XF[key]
    case = parse_raw(raw33(xfmrs=[l1, l2, l3, l4]), 'x')
    tr = case.transformers[0]
    tp = transformer_pu(tr, case)
    kv_i, kv_j = 20.0, 230.0
    if tr.cw == 1:
        t1, t2 = tr.windv1, tr.windv2
    elif tr.cw == 2:
        t1, t2 = tr.windv1 / kv_i, tr.windv2 / kv_j
    else:
        t1, t2 = tr.windv1 * tr.nomv1 / kv_i, tr.windv2 * tr.nomv2 / kv_j
    scale = 100.0 / tr.sbase12 * (tr.nomv1 / kv_i) ** 2 if tr.cz != 1 else 1.0
    if tr.cz == 3:
        rw = tr.r12 / 1e6 / tr.sbase12
        z = complex(rw, math.sqrt(tr.x12 ** 2 - rw ** 2)) * scale
    else:
        z = complex(tr.r12, tr.x12) * scale
    if tr.cm == 1:
        ym = complex(tr.mag1, tr.mag2)
    else:
        gw = tr.mag1 / 1e6 / tr.sbase12
        ym = complex(gw, -math.sqrt(tr.mag2 ** 2 - gw ** 2)) / scale
    assert tp.t1 == pytest.approx(t1, rel=1e-14) and tp.t2 == pytest.approx(t2, rel=1e-14)
    assert tp.tap == pytest.approx(t1 / t2, rel=1e-14) and tp.shift_deg == tr.ang1
    assert tp.z_winding == pytest.approx(z, rel=1e-14)
    assert complex(tp.r, tp.x) == pytest.approx(z * t2 ** 2, rel=1e-14)
    assert tp.ym == pytest.approx(ym, rel=1e-14)
    np.testing.assert_allclose(np.array(tp.admittance_matrix()),
                               _two_ideal_transformer_model(t1, t2, tr.ang1, z, ym), rtol=1e-12)


def test_transformer_conversion_errors():
    case = parse_raw(raw33(xfmrs=["3,2,0,'1',1,3,1", "5e6,0.001,100.0", "1.0", "1.0"]), 'x')
    with pytest.raises(PsseFormatError, match='CZ = 3') as info:
        transformer_pu(case.transformers[0], case)
    assert info.value.field == 'X1-2' and info.value.line == case.transformers[0].line


def test_bundled_kundur_on_system_base():
    case = read_case(builtin_path('kundur_two_area', 'raw'), builtin_path('kundur_two_area', 'dyr'))
    ms = machines(case)
    assert [m.M for m in ms] == pytest.approx([117.0, 117.0, 111.15, 111.15])
    assert [m.xd_prime for m in ms] == pytest.approx([0.3 / 9] * 4)
    assert [m.D for m in ms] == [0.0] * 4
    assert reference_machine(case) == 3
    for tr in case.transformers:               # MATPOWER case11kundur: x = 0.15 * 100 / 900
        tp = transformer_pu(tr, case)
        assert (tp.r, tp.x, tp.tap) == pytest.approx((0.0, 0.15 / 9, 1.0), abs=1e-12)
    assert [load_pu(ld, 100.0).p for ld in case.loads] == pytest.approx([9.67, 17.67])
    assert [shunt_pu(s, 100.0) for s in case.shunts] == pytest.approx([2j, 3.5j])


def test_bundled_ieee39_classical_data():
    case = read_case(builtin_path('ieee39', 'raw'), builtin_path('ieee39', 'dyr'))
    ms = machines(case)
    # Athay et al. (1979) inertias and transient reactances on 100 MVA, via PES TR-18 bases
    by_bus = {m.bus: (m.h, m.xd_prime) for m in ms}
    assert by_bus[39] == pytest.approx((500.0, 0.006))
    assert by_bus[30] == pytest.approx((42.0, 0.031))
    assert by_bus[31] == pytest.approx((30.3, 0.0697))
    assert reference_machine(case) == 2 and ms[1].bus == 31
    tps = {(t.i, t.j): transformer_pu(t, case) for t in case.transformers}
    assert tps[(6, 31)].tap == 1.07 and tps[(6, 31)].x == 0.025


def test_ieee39_solution_file():
    with open(os.path.join(DATA, 'ieee39_matpower_solution.csv')) as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith('#')))
    assert len(rows) == 39
    case = read_case(builtin_path('ieee39', 'raw'))
    for r in rows:                   # the RAW VM/VA are MATPOWER's solved values
        b = case.bus(int(r['bus']))
        assert b.vm == pytest.approx(float(r['vm_pu']), abs=1e-4)
        assert b.va == pytest.approx(float(r['va_deg']), abs=0.01)
