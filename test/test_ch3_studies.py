"""Chapter 3 studies (Sec 3.7): qualitative outcomes asserted from computed trajectories.

Each assertion states what the text claims and what happens here (see docs/chapter3-smib.md, the
reproduction table). 'accurate' = RK4 with 1 ms sub-steps (the reference), 'euler' = forward Euler
at the 0.01 s sample.

Round-off: every claim-bearing assertion is made over the ROUND_OFF ensemble of
tcsc_sim.routines.ensemble (nominal, initial angle ±1e-9 rad, fault ±0.1 ms): a boolean claim must hold in
every member, an ordering must hold between the whole spreads with the relative gap
chapter3.MARGIN (2 %). Claims whose verdict changes inside the ensemble are reported as fragile
(``tcsc_study chapter3 --ensemble``, docs/chapter3-smib.md) and not asserted; they are listed in comments
at the place where they used to be asserted.
"""
from __future__ import annotations

import json
import math

import pytest
from scipy.optimize import brentq

from tcsc_control.study import chapter3
from tcsc_control.study.cli import main as study_main
from tcsc_sim.case import load_case
from tcsc_sim.routines.ensemble import NOMINAL, ROUND_OFF, Member, merge_runs, separated, spread

CTLS = ('gpc', 'dfl', 'lqr')
MARGIN = chapter3.MARGIN


@pytest.fixture(scope='module')
def ens():
    """Every study, accurate and forward-Euler plant, all controllers, for each ROUND_OFF member."""
    return chapter3.ensemble_runs(ROUND_OFF, integrators=('accurate', 'euler'))


def col(ens, key, integ, ctl, *metric):
    node = ens['runs']['studies'][key][integ][ctl]
    for m in metric:
        node = node[m]
    return node


def ts(ens, key, integ, ctl, band='1deg'):
    return col(ens, key, integ, ctl, 'settling_s', band)


def every(values, what=''):
    """A boolean claim: holds in every member."""
    assert all(values), f'{what}: {values}'


def below(lower, upper, what=''):
    """An ordering: the whole spread of ``lower`` below that of ``upper`` with the margin."""
    assert separated(lower, upper, MARGIN), f'{what}: {spread(lower)} vs {spread(upper)}'


def pmin(*lists):
    return [min(v) for v in zip(*lists)]


def pmax(*lists):
    return [max(v) for v in zip(*lists)]


def test_cli_json_keys_and_figures(tmp_path, capsys):
    rc = study_main(['chapter3', '--json', '--study', '3.7.1', '--out', str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out['coefficients']) == {'a1', 'a2', 'b1', 'c1', 'd'}
    assert set(out['gpc_variants']['3.7.1']) == {'N2_box', 'N4_box', 'N10_box'}
    for key in ('lqr', 'dfl'):
        assert len(out[key]['K']) == 2
        assert all(len(p) == 2 for p in out[key]['eigenvalues'])
    table = out['studies']['3.7.1']
    assert set(table) == {'accurate', 'euler', 'euler_semi'}
    for integ in table.values():
        assert set(integ) == {'none', 'gpc', 'dfl', 'lqr'}
        for m in integ.values():
            assert {'stable', 'peak_deg', 'settling_s', 'control_energy', 'abs_control_integral',
                    'final_offset_deg', 'time_at_limit_s', 'final_offset_u'} <= set(m)
    pngs = sorted(p.name for p in tmp_path.iterdir())
    assert pngs == ['chapter3_3_7_1_accurate.png', 'chapter3_3_7_1_euler.png',
                    'chapter3_3_7_1_euler_semi.png']
    assert all((tmp_path / p).stat().st_size > 10_000 for p in pngs)


def test_cli_rejects_short_duration(capsys):
    assert study_main(['chapter3', '--duration', '2', '--no-figures']) == 2
    assert 'duration' in capsys.readouterr().err


def test_nominal_member_is_the_default_run():
    """The ``member`` keyword: NOMINAL is the unperturbed run; an angle offset moves the start."""
    case = load_case('smib_classical')
    st = chapter3.studies(case)['3.7.1']
    a = chapter3.simulate(case, st, 'lqr', 'accurate', 1.0)
    b = chapter3.simulate(case, st, 'lqr', 'accurate', 1.0, member=NOMINAL)
    c = chapter3.simulate(case, st, 'lqr', 'accurate', 1.0, member=Member('x', 1e-6))
    assert (a.extra['delta_dev_rad'] == b.extra['delta_dev_rad']).all()
    assert c.extra['delta_dev_rad'][0] == pytest.approx(1e-6, abs=1e-15)


def test_cli_ensemble_json_and_markdown(tmp_path, capsys):
    rc = study_main(['chapter3', '--ensemble', '--json', '--study', '3.7.1', '--duration', '5'])
    assert rc == 0
    raw = json.loads(capsys.readouterr().out)
    assert raw['members'] == [m.name for m in ROUND_OFF] and 'level' in raw['kernel_path']
    leaf = raw['runs']['studies']['3.7.1']['euler_semi']['gpc']['settling_s']['1deg']
    assert isinstance(leaf, list) and len(leaf) == len(ROUND_OFF)
    assert len(raw['runs']['fixed_points']['gpc']['delta_deg']) == len(ROUND_OFF)
    paths = []
    for i in range(2):
        paths.append(tmp_path / f'part{i}.json')
        paths[-1].write_text(json.dumps(raw))
    assert study_main(['results', '--studies', 'chapter3', '--merge', *map(str, paths)]) == 0
    md = capsys.readouterr().out
    assert md.startswith('## Chapter 3') and f'({2 * len(ROUND_OFF)} members)' in md
    assert '3.7.1: GPC damps fastest (into ±1°) (euler_semi)' in md
    assert study_main(['results', '--studies', 'chapter3', '--merge',
                       str(tmp_path / 'missing.json')]) == 2


@pytest.mark.slow
def test_ensemble_markdown_rows(ens):
    """One row per claim, verdicts computed from the raw data only (also after merging)."""
    md = chapter3.ensemble_markdown(ens)
    rows = [line for line in md.splitlines() if line.startswith('| 3.7') or line.startswith('| prime')]
    assert len(rows) == len(chapter3._claims(ens)) > 40
    assert all(r.split(' | ')[2] in ('reproduced', 'not reproduced', '**fragile**') for r in rows)
    merged = merge_runs([ens, ens])
    assert [r['verdict'] for r in chapter3._claims(merged)] == \
        [r['verdict'] for r in chapter3._claims(ens)]
    # claims the text makes and this code does not reproduce, over the whole ensemble
    for claim in ('3.7.4: DFL fails (loses synchronism) (accurate)',
                  'prime mover: LQR stabilizes (accurate)',
                  '3.7.1: LQR has 2 positive control peaks (accurate)'):
        assert f'| {claim} |' in md and md.split(f'| {claim} |')[1].split(' | ')[1] == \
            'not reproduced', claim


@pytest.mark.slow
@pytest.mark.claims
def test_3_7_1_bounded_control(ens):
    for integ in ('accurate', 'euler'):
        c = lambda ctl, *m: col(ens, '3.7.1', integ, ctl, *m)
        every([not v for v in c('none', 'stable')], 'no control loses synchronism')
        every([all(v) for v in zip(*(c(x, 'stable') for x in CTLS))], 'all three stabilize')
        # DFL uses more control than LQR (both integrations).
        below(c('lqr', 'abs_control_integral'), c('dfl', 'abs_control_integral'), integ)
        below(c('lqr', 'control_energy'), c('dfl', 'control_energy'), integ)
        # GPC damps fastest into ±1° ...
        below(ts(ens, '3.7.1', integ, 'gpc'),
              pmin(ts(ens, '3.7.1', integ, 'dfl'), ts(ens, '3.7.1', integ, 'lqr')), integ)
    # ... but NOT into ±0.1°: there it is the slowest (only partly reproduced). Forward Euler:
    # 4.01 s against 3.29 s. (Accurate plant: FRAGILE — GPC 2.87-2.95 s against at most 2.83 s,
    # the order holds in every member but the gap is below the 2 % margin; not asserted.)
    below(pmax(ts(ens, '3.7.1', 'euler', 'dfl', '0.1deg'), ts(ens, '3.7.1', 'euler', 'lqr', '0.1deg')),
          ts(ens, '3.7.1', 'euler', 'gpc', '0.1deg'))
    acc = lambda ctl, *m: col(ens, '3.7.1', 'accurate', ctl, *m)
    # Accurate plant: GPC uses the least control (energy and ∫|u|).
    below(acc('gpc', 'control_energy'), pmin(acc('dfl', 'control_energy'), acc('lqr', 'control_energy')))
    below(acc('gpc', 'abs_control_integral'), acc('lqr', 'abs_control_integral'))
    # Forward-Euler plant: NOT reproduced — the GPC chatters at the Nyquist frequency (its
    # model (3.23) lets u_k act on δ_k+1, the Euler plant only on δ_k+2) and uses the most ∫|u|.
    eu = lambda ctl, *m: col(ens, '3.7.1', 'euler', ctl, *m)
    below(eu('lqr', 'abs_control_integral'), eu('gpc', 'abs_control_integral'))
    every([p > 20 for p in eu('gpc', 'positive_control_peaks')], 'GPC chatters')


def analytic_wrong_be_fixed_points() -> dict[str, tuple[float, float]]:
    """Independent oracle for chapter3.wrong_be_fixed_points: no controller or model code, only the
    case data, the printed DFL gain k1 = 1.0 and the printed (3.23)/(3.24).

    GPC (N = 2, ρ1 = 100, ρ2 = 0, unconstrained): with two free moves the model map
    (u0, u1) -> (δ1, δ2) is onto, so the optimum minimizes ½δ1² + ½δ2² + (ρ1/2)((δ1-δ)² + (δ2-δ1)²)
    over (δ1, δ2): δ2 = ρ1/(1+ρ1) δ1 and δ1 = α δ, α = ρ1(1+ρ1)/(1 + 3ρ1 + ρ1²) = 10100/10301.
    u0 is the move that makes (3.23) reach α δ from (δ, δ): with a1 + a2 = 1,
    u0 = ((α - 1) δ - b1 s - d)/(c1 s), s = sin(δe + δ), b1 with Be' = 0.8 Be.
    At rest u0 equals the command the plant needs: Tm/(E V s) - Be.
    DFL: -k1 δ = E V s (Be - Be')."""
    case = load_case('smib_classical')
    E, V, Be, Tm, de = case.E, case.V, case.Be, case.Tm, case.delta_e_rad
    M, D, wb, h, rho1 = case.M, case.D, case.omega_b, 0.01, 100.0
    Bm = 0.8 * Be
    a0 = 1.0 / h ** 2 + D / (h * M)
    b1, c1, d = -wb * V * E * Bm / M / a0, -wb * V * E / M / a0, wb * Tm / M / a0
    alpha = rho1 * (1 + rho1) / (1 + 3 * rho1 + rho1 ** 2)

    def needed(x):
        return Tm / (E * V * math.sin(de + x)) - Be

    def u0(x):
        s = math.sin(de + x)
        return ((alpha - 1.0) * x - b1 * s - d) / (c1 * s)

    k1 = chapter3.PUBLISHED['dfl_K'][0]
    d_dfl = brentq(lambda x: k1 * x + E * V * math.sin(de + x) * (Be - Bm), -0.5, 0.5, xtol=1e-15)
    d_gpc = brentq(lambda x: u0(x) - needed(x), -0.2, 0.1, xtol=1e-15)
    return {'dfl': (math.degrees(d_dfl), needed(d_dfl)), 'gpc': (math.degrees(d_gpc), needed(d_gpc))}


def test_wrong_be_fixed_points():
    fp = chapter3.wrong_be_fixed_points()
    # regression pin: value produced by this code at commit 2204c10, not an independent result
    assert fp['dfl']['delta_deg'] == pytest.approx(-2.7757, abs=1e-3)
    # regression pin: value produced by this code at commit 2204c10, not an independent result
    assert fp['gpc']['delta_deg'] == pytest.approx(-1.6765, abs=1e-3)
    # regression pin: value produced by this code at commit 2204c10, not an independent result
    assert fp['gpc']['u'] == pytest.approx(0.008539, abs=2e-6)
    # Independent check: the closed-form GPC optimum and the printed DFL gain (no controller code).
    ref = analytic_wrong_be_fixed_points()
    for c in ('dfl', 'gpc'):
        assert fp[c]['delta_deg'] == pytest.approx(ref[c][0], abs=1e-6), c
        assert fp[c]['u'] == pytest.approx(ref[c][1], abs=1e-9), c


@pytest.mark.slow
@pytest.mark.claims
def test_3_7_2_wrong_be(ens):
    fp = analytic_wrong_be_fixed_points()
    for integ in ('accurate', 'euler'):
        c = lambda ctl, *m: col(ens, '3.7.2', integ, ctl, *m)
        every([all(v) for v in zip(*(c(x, 'stable') for x in CTLS))], 'all stabilize')
        # DFL and GPC converge to a wrong equilibrium (offsets in δ and u) — the fixed points
        # computed independently above; LQR to the origin. (Forward Euler: the GPC chatters
        # ±0.03°, so its mean over the last second sits 0.02° off.)
        tol_deg = 0.005 if integ == 'accurate' else 0.03
        for x in ('dfl', 'gpc'):
            every([abs(v - fp[x][0]) <= tol_deg for v in c(x, 'final_offset_deg')], (integ, x))
        every([abs(v - fp['dfl'][1]) <= 1e-4 for v in c('dfl', 'final_offset_u')], integ)
        if integ == 'accurate':
            every([abs(v - fp['gpc'][1]) <= 1e-4 for v in c('gpc', 'final_offset_u')], integ)
        every([abs(v) < 0.01 for v in c('lqr', 'final_offset_deg')], integ)
        every([abs(v) < 1e-4 for v in c('lqr', 'final_offset_u')], integ)
    # LQR damps worse than GPC (accurate plant: later into the ±1° band).
    below(ts(ens, '3.7.2', 'accurate', 'gpc'), ts(ens, '3.7.2', 'accurate', 'lqr'))


@pytest.mark.slow
@pytest.mark.claims
def test_3_7_3_negative_damping(ens):
    acc = lambda ctl, *m: col(ens, '3.7.3', 'accurate', ctl, *m)
    eu = lambda ctl, *m: col(ens, '3.7.3', 'euler', ctl, *m)
    # GPC best (fastest into ±1°, least control) and LQR stabilizes to the origin: accurate plant.
    # (Forward Euler: FRAGILE — the 9-cycle fault ends exactly on a sample, and the member
    # 'fault+0.1ms' faults one more 10 ms sample; then the LQR slips at 4.49 s. Not asserted.)
    every(acc('gpc', 'stable'), 'gpc')
    every(acc('lqr', 'stable'), 'lqr')
    every([abs(v) < 0.01 for v in acc('lqr', 'final_offset_deg')])
    below(ts(ens, '3.7.3', 'accurate', 'gpc'), ts(ens, '3.7.3', 'accurate', 'lqr'))
    every(eu('gpc', 'stable'), 'gpc euler')
    # "LQR about twice the GPC's control": accurate plant 1.6x (energy and ∫|u|).
    ratio = [a / b for a, b in zip(acc('lqr', 'abs_control_integral'), acc('gpc', 'abs_control_integral'))]
    every([1.4 < r < 2.2 for r in ratio], 'LQR/GPC ∫|u|')
    below([1.4 * v for v in acc('gpc', 'control_energy')], acc('lqr', 'control_energy'))
    # DFL fails only with the forward-Euler plant; with the accurate plant it stabilizes.
    every([not v for v in eu('dfl', 'stable')], 'DFL slips (euler)')
    every(acc('dfl', 'stable'), 'DFL stable (accurate)')
    below(ts(ens, '3.7.3', 'accurate', 'lqr'), ts(ens, '3.7.3', 'accurate', 'dfl'))   # but inferior


@pytest.mark.slow
@pytest.mark.claims
def test_3_7_4_voltage_modulation(ens):
    for integ in ('accurate', 'euler'):
        c = lambda ctl, *m: col(ens, '3.7.4', integ, ctl, *m)
        every(c('lqr', 'stable'), integ)
        every(c('gpc', 'stable'), integ)
        # GPC nearly rejects the disturbance: residual swing ~1° vs 3.7° (DFL) and 4.9° (LQR).
        below(c('gpc', 'residual_pp_deg'),
              [0.35 * v for v in pmin(c('dfl', 'residual_pp_deg'), c('lqr', 'residual_pp_deg'))], integ)
        # DFL failure NOT reproduced: it stays in synchronism with a bounded residual swing.
        every(c('dfl', 'stable'), integ)


@pytest.mark.slow
@pytest.mark.claims
def test_prime_mover_modulation(ens):
    for integ in ('accurate', 'euler'):
        c = lambda ctl, *m: col(ens, 'prime_mover', integ, ctl, *m)
        # DFL loses synchronism (like 3.7.4 in the text); so does the LQR here (the text says it
        # stabilizes; Tm modulation near the 4.96 rad/s rotor mode).
        every([not v for v in c('dfl', 'stable')], integ)
        every([not v for v in c('lqr', 'stable')], integ)
    # GPC keeps synchronism: accurate plant. (Forward Euler: FRAGILE — it slips at 0.82 s in the
    # member 'fault+0.1ms', which faults one more 10 ms sample of the 9-cycle fault; not asserted.)
    every(col(ens, 'prime_mover', 'accurate', 'gpc', 'stable'))
