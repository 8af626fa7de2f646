"""Governors on GENCLS machines in the standard-model plant (PSS/E runs TGOV1 on a GENCLS; ANDES's
npcc_full.dyr has two): PMECH of the classical machine is the governor's output, E' stays
constant. Checked against the independent 3-bus integration of test_standard_plant.py with a
TGOV1 added on its GENCLS machine."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from tcsc_sim.case import load_case
from tcsc_sim.events import Scenario
from tcsc_sim.plants.standard import MODELS, GovernorInputs
from tcsc_sim.psse.errors import PsseFormatError
from tcsc_sim.simulator import run_closed_loop
from test_standard_plant import DYR3, RAW3, IndependentThreeBus

GOV3 = [0.04, 0.3, 1.5, 0.0, 1.0, 4.0, 0.0]          # R T1 VMAX VMIN T2 T3 Dt (MBASE 100)


def _case(tmp_path, extra: str, name: str = 'g3'):
    (tmp_path / 'g3.raw').write_text(RAW3)
    (tmp_path / f'{name}.dyr').write_text(DYR3 + extra)
    p = tmp_path / f'{name}.yaml'
    p.write_text(yaml.safe_dump({'psse': {'raw': 'g3.raw', 'dyr': f'{name}.dyr'}, 'name': name}))
    return load_case(str(p))


class WithGencslGovernor(IndependentThreeBus):
    """The independent 3-bus model with TGOV1 ``GOV3`` driving machine 3's PMECH (its two
    states appended to the state vector)."""

    def __init__(self):
        super().__init__()
        self.gov3 = MODELS['TGOV1'].from_cons(GOV3)
        g = self.gov3.initialize(self.pm3)
        self.pm3_0, self.pref3 = self.pm3, g.pref
        self.x0 = np.concatenate([self.x0, g.x])

    def rhs(self, t, x, net):
        xg3 = x[-2:]
        gi = GovernorInputs(x[12], self.pref3)             # machine 3's speed deviation
        self.pm3 = self.gov3.output(xg3, gi)
        return np.concatenate([super().rhs(t, x[:-2], net), self.gov3.derivatives(xg3, gi)])


@pytest.mark.slow
def test_gencls_governor_agrees_with_independent_integration(tmp_path):
    case = _case(tmp_path, "3 'TGOV1' 1 " + ' '.join(map(str, GOV3)) + ' /\n')
    sc = Scenario.from_options(fault_bus=3, fault_cycles=4, fault_at_s=0.2, trip_line='2-3:2',
                               duration_s=1.0)
    sim = case.make_simulator(sc, h_s=1 / 60, substeps=16)
    assert np.abs(sim.derivatives()).max() < 1e-8                     # at rest initially
    tr = run_closed_loop(sim, None)
    ind = WithGencslGovernor()
    assert np.abs(ind.rhs(0.0, ind.x0, ind.network((), ()))).max() < 1e-8
    t = np.asarray(tr.t_s)
    tc = 0.2 + 4 / 60
    y = ind.run([(0.0, 0.2, (), ()), (0.2, tc, (), (3,)), (tc, t[-1], ((2, 3, '2'),), ())], list(t))
    ref = np.stack([y[5] - y[11], y[13] - y[11]], axis=1)
    assert np.abs(np.asarray(tr.rel_angles_rad) - ref).max() < 1e-6
    # the governor acts: machine 3's PMECH moves by more than 1 % (it is reported as pm_pu_3)
    pm3 = np.asarray(tr.extra['pm_pu_3'])
    assert abs(pm3[0] - ind.pm3_0) < 1e-12
    assert np.ptp(pm3) > 0.01 * abs(ind.pm3_0), np.ptp(pm3)
    # and without it the trajectory differs (the comparison can tell the two apart)
    tr0 = run_closed_loop(_case(tmp_path, '', 'nogov').make_simulator(sc, h_s=1 / 60, substeps=8),
                          None)
    assert np.abs(np.asarray(tr0.rel_angles_rad) - ref).max() > 1e-4


def test_exciter_on_gencls_is_still_refused(tmp_path):
    sexs = "3 'SEXS' 1 0.2 5 20 0.1 0 8 /\n"
    with pytest.raises(PsseFormatError, match=r"g3\.dyr:\d+: field ID: SEXS at bus 3 ID '1': a "
                                              r"exciter on a GENCLS machine"):
        _case(tmp_path, sexs).make_simulator(Scenario(duration_s=1.0))
