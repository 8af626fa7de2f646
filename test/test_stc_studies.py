"""Chapter 5 studies on the detailed plants: the outcomes asserted from computed trajectories.

Where the dissertation's outcome does not reproduce on this plant the test asserts what does
happen (see docs/issue7.md): 5.9.1's linear model does not fail at 8 cycles; 5.9.2 needs retuned
parameter bounds (the published ones lose synchronism).
"""
import json

import pytest

from tcsc_control.study import chapter5 as c5
from tcsc_control.study.cli import main as cli_main

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def ref():
    return c5.smib_post_fault_reference()


def test_591_linear_and_bilinear_fixed_models(ref):
    res = c5.study_591(scan=False)
    cases = res['cases']
    for n in (7, 8):
        assert cases[f'none_{n}c']['lost_synchronism']
        for m in ('linear', 'bilinear'):
            assert cases[f'{m}_{n}c']['stable'], (m, n)
            assert cases[f'{m}_{n}c']['settling_s'] < 4.0
        # the bilinear model holds the first swing lower than the linear one
        assert cases[f'bilinear_{n}c']['peak_angle_deg'] < cases[f'linear_{n}c']['peak_angle_deg']
    lin = res['models']['linear']
    assert all(abs(complex(*p)) < 1 for p in lin['poles'])          # identified model is stable
    assert lin['theta'][2] < 0                                        # more compensation -> smaller angle
    assert res['models']['bilinear']['rms_rad'] < lin['rms_rad']      # bilinear terms fit better


def test_592_armature_current_stc(ref):
    cases = c5.study_592(ref=ref)['cases']
    assert cases['none']['lost_synchronism']
    stc = cases['stc']
    assert stc['stable'] and stc['settling_s'] < 4.0
    assert stc['b1_c1_in_bounds'] and stc['rejected_inputs'] == 0
    assert stc['trace_q_final'] < stc['trace_q_initial'] / 3        # text: trace Q falls from 12 to < 4
    assert abs(stc['final_u']) < 0.1                                  # small steady TCSC offset
    # the published bounds let the estimates pick dIt/du > 0 and the loop loses synchronism
    assert cases['stc_published']['lost_synchronism']


def test_593_rotor_speed_stc_with_and_without_delays(ref):
    cases = c5.study_593(ref=ref)['cases']
    assert cases['none']['lost_synchronism']
    assert cases['stc']['stable'] and cases['stc']['settling_s'] < 7.0
    assert cases['stc_delayed']['stable']
    assert cases['stc_delayed']['settling_s'] > cases['stc']['settling_s']   # "slightly worse"
    assert abs(cases['stc']['final_speed_offset_pu']) < 1e-4
    # Algorithm 5.2 (CDFP, N = 2) and Appendix E Newton give the Remark 5.2 global solution here
    for alt in ('stc_ngpc', 'stc_newton'):
        assert cases[alt]['control_energy'] == pytest.approx(cases['stc']['control_energy'], rel=1e-4)


def test_594_four_machine_stc():
    cases = c5.study_594(buses=(4,), lower_orders=())['cases']
    assert cases['none']['lost_synchronism']
    stc = cases['stc']
    assert stc['stable']
    assert max(stc['settling_per_machine_s']) < 12.0                  # text: about 10 s
    assert stc['stc_step_ms_median'] < 5.0


def test_cli_json_and_figures(tmp_path, capsys):
    rc = cli_main(['chapter5', '--study', '5.9.2', '--json', '--out', str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out['studies']) == {'5.9.2'}
    assert {'none', 'stc', 'stc_published'} <= set(out['studies']['5.9.2'])
    for m in out['studies']['5.9.2'].values():
        assert {'stable', 'settling_s', 'control_energy'} <= set(m)
    assert any(p.endswith('_parameters.png') for p in out['figures'])
    assert all((tmp_path / p.split('/')[-1]).exists() for p in out['figures'])
