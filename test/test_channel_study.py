"""Impaired closed loop, gap policies and the delay study (offline, no ROS)."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from tcsc_control.channel import ImpairmentConfig
from tcsc_control.channel.loop import run_impaired_loop
from tcsc_control.channel.policies import GapPolicy
from tcsc_control.interface import ControllerConfigError, ControllerInputError
from tcsc_sim.sample import Sample


class LinearPlant:
    """ΔX_{k+1} = A ΔX_k + B u_k with X = [δ_k; δ_{k-1}] (4.41): the LQR's own design model."""

    def __init__(self, A, B, delta_s, dx0, n_steps):
        self.A, self.B, self.delta_s = A, B, np.asarray(delta_s)
        self.n = self.delta_s.size
        self.dx0 = np.asarray(dx0, float)
        self.h_s = 1 / 60
        self.n_tcsc = B.shape[1]
        self.u_min, self.u_max = np.full(self.n_tcsc, -1e300), np.full(self.n_tcsc, 1e300)  # finite, never reached
        self.scenario = SimpleNamespace(duration_s=n_steps * self.h_s)
        self.clamped_commands = 0

    def _sample(self):
        return Sample(k=self.k, t_s=self.k * self.h_s, rel_angles_rad=self.delta_s + self.x[:self.n],
                      speeds_pu=np.ones(self.n + 1), tcsc_phasors=np.ones((self.n_tcsc, 4)),
                      u_pu=np.zeros(self.n_tcsc))

    def reset(self):
        self.k, self.x = 0, self.dx0.copy()
        return self._sample()

    def step(self, u):
        self.x = self.A @ self.x + self.B @ np.asarray(u, float)
        self.k += 1
        return self._sample()


@pytest.fixture(scope='module')
def lqr_setup():
    from tcsc_control.multimachine.coordinated import build_setup
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator

    return build_setup(make_simulator('four_machine', Scenario.from_options(fault_bus=2, fault_cycles=1.0,
                                                                            duration_s=1.0)))


def test_loop_delay_indexing_matches_the_augmented_matrix_of_4_49(lqr_setup):
    """The loop's d + c sample delay is exactly the (4.45)-(4.49) delay: the measured growth rate of
    the linear loop equals the spectral radius of A^a at every total delay (rel. error < 1e-3)."""
    from tcsc_control.multimachine.delay import delayed_feedback_stability, split_gain_by_delay
    from tcsc_control.multimachine.lqr import LQRController

    lqr = lqr_setup.lqr
    n = lqr.delta_s.size
    dx0 = np.concatenate([np.full(n, 1e-3), np.full(n, 1e-3)])
    for d, c in [(0, 0), (2, 0), (3, 0), (1, 2), (4, 0), (2, 3)]:
        rho = delayed_feedback_stability(lqr.A, lqr.B, split_gain_by_delay(lqr.F, [d + c] * n, 0)).spectral_radius
        plant = LinearPlant(lqr.A, lqr.B, lqr.delta_s, dx0, 1500)
        run = run_impaired_loop(plant, LQRController(lqr, plant.u_min, plant.u_max),
                                measurement=ImpairmentConfig(delay_samples=d),
                                command=ImpairmentConfig(delay_samples=c))
        dev = np.linalg.norm(run.rel_angles_rad - lqr.delta_s, axis=1)
        # growth per sample over the last 600 samples, peak-to-peak windows to skip the oscillation phase
        a, b = dev[-700:-600].max(), dev[-100:].max()
        measured = (b / a) ** (1 / 600)
        assert measured == pytest.approx(rho, rel=1e-3), (d, c)


def test_identity_links_reproduce_run_closed_loop():
    from tcsc_control.registry import make_controller
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    scen = Scenario.from_options(fault_bus=2, fault_cycles=20.0, duration_s=2.0)
    ref = run_closed_loop(make_simulator('four_machine', scen), make_controller('lqr', make_simulator('four_machine', scen)))
    run = run_impaired_loop(make_simulator('four_machine', scen), make_controller('lqr', make_simulator('four_machine', scen)))
    assert np.array_equal(run.rel_angles_rad, ref.rel_angles_rad) and np.array_equal(run.u_pu, ref.u_pu)
    assert run.held == 0 and run.computed == ref.samples - 1


class Recorder:
    def __init__(self):
        self.ks: list[int] = []
        self.angles: list[np.ndarray] = []
        self.resets = 0

    def reset(self):
        self.resets += 1

    def compute(self, s):
        self.ks.append(s.k)
        self.angles.append(np.asarray(s.rel_angles_rad))
        return np.zeros(1)

    def diagnostics(self):
        return {}


def _frame(k: int) -> Sample:
    return Sample(k=k, t_s=k / 60, rel_angles_rad=np.array([0.1 * k]), speeds_pu=np.ones(2),
                  tcsc_phasors=np.ones((1, 4)), u_pu=np.zeros(1))


def test_gap_policy_fill_interpolates_missing_frames_and_counts():
    inner = Recorder()
    g = GapPolicy(inner, 'fill')
    g.reset()
    for k in (0, 1, 4, 5, 9):
        g.observe_plant_sample(k + 2)
        g.compute(_frame(k))
    assert inner.ks == list(range(10))                       # consecutive, as the controller assumes
    assert np.allclose(np.concatenate(inner.angles), 0.1 * np.arange(10))   # linear in between
    d = g.diagnostics()
    assert d['gaps'] == 2 and d['missing_frames'] == 5 and d['filled_frames'] == 5
    assert d['late_frames'] == 5 and d['max_frame_age_samples'] == 2
    with pytest.raises(ControllerInputError, match='not newer'):
        g.compute(_frame(9))
    assert g.diagnostics()['stale_frames'] == 1


def test_gap_policy_naive_and_reset():
    inner = Recorder()
    g = GapPolicy(inner, 'naive')
    for k in (0, 3):
        g.compute(_frame(k))
    assert inner.ks == [0, 3] and g.missing == 2
    inner2 = Recorder()
    g2 = GapPolicy(inner2, 'reset')
    for k in (0, 3):
        g2.compute(_frame(k))
    assert inner2.ks == [0, 3] and inner2.resets == 2 and g2.resets == 1
    with pytest.raises(ControllerConfigError, match='gap policy'):
        GapPolicy(inner, 'predict')


def test_lossy_link_counts_match_the_link(lqr_setup):
    from tcsc_control.registry import make_controller
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator

    scen = Scenario.from_options(fault_bus=2, fault_cycles=20.0, duration_s=3.0)
    g = GapPolicy(make_controller('lqr', make_simulator('four_machine', scen)), 'fill')
    run = run_impaired_loop(make_simulator('four_machine', scen), g, measurement=ImpairmentConfig(loss=0.2),
                            seed=5)
    st = run.measurement_stats
    assert st['dropped'] > 0 and run.computed == st['delivered']
    assert run.held == st['dropped']           # no new command at exactly the samples whose frame was lost
    # every lost frame after the first delivered one is a missing index (trailing losses are not seen yet)
    assert g.missing <= st['dropped'] and g.filled == g.missing


def test_delay_study_json_schema_and_linear_prediction():
    from tcsc_control.study import delay as study

    out = study.run_study(controllers=['lqr', 'none'], contingencies=['gen2_20cyc'], delays=[0, 1],
                          computation_delays=[0], losses=[0.0, 0.1], seeds=1, noise_levels=[0.0],
                          duration_s=2.0, small_signal=False)
    r = out['results']['none']['gen2_20cyc']
    assert set(r) >= {'max_stable_measurement_delay_samples', 'max_stable_loss_fraction',
                      'stabilized_seed_fraction_by_loss'}
    # the LQR of the bundled TCSC (line 3-7): the linear loop (4.45)-(4.49) tolerates 2 samples
    assert out['linear_prediction']['gen2_20cyc']['max_stable_measurement_delay_samples'] == 2
    rho = out['linear_prediction']['gen2_20cyc']['spectral_radius_by_total_delay']
    assert rho['2'] < 1.0 < rho['3']
    assert 'gen2_20cyc' in out['linear_vs_observed_lqr']
    json.dumps(out)  # serializable
    table = study.format_table(out)
    assert '| lqr | gen2_20cyc |' in table


def test_delay_study_cli_json(capsys):
    from tcsc_control.study.cli import main

    code = main(['delay', '--json', '--controllers', 'none', '--contingencies', 'gen3_3cyc', '--delays', '0',
                 '--computation-delays', '0', '--losses', '0', '--noise-levels', '0', '--duration', '1',
                 '--no-small-signal'])
    assert code == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj['results']['none']['gen3_3cyc']['max_stable_measurement_delay_samples'] is None  # unstable without control
    assert main(['delay', '--contingencies', 'gen9', '--quiet']) == 2


# ---------------------------------------------------------------------- claims over the ensemble
@pytest.mark.slow
@pytest.mark.claims
@pytest.mark.parametrize('controller,contingency,stabilized,fails', [
    # (stabilized at every delay listed, in every member; fails at every delay listed, in every
    # member); the bundled TCSC on line 3-7
    ('coordinated', 'gen2_20cyc', [8], [9]),
    ('coordinated', 'gen3_3cyc', [5], [6]),
    ('coordinated', 'gen4_10cyc', [6], [7]),
    ('nmpc', 'gen4_10cyc', [9], [10]),
    ('nmpc', 'gen3_3cyc', [], [0]),            # NMPC alone does not stabilize it (printed weights)
    ('lqr', 'gen4_10cyc', [1], [2]),
    ('stc', 'smib_7cyc', [5], [6]),
])
def test_delay_margins_across_the_ensemble(controller, contingency, stabilized, fails):
    """The README's delay margins where every round-off member agrees; where the members disagree
    only the robust bound is asserted (the docs list the fragile cells with their spread)."""
    from tcsc_control.study import delay as study

    res = study.margin_ensemble(controller, contingency, stabilized + fails)
    for d in stabilized:
        assert all(res[str(d)]), (d, res[str(d)])
    for d in fails:
        assert not any(res[str(d)]), (d, res[str(d)])


@pytest.mark.slow
@pytest.mark.claims
def test_stc_loses_synchronism_for_one_seed_at_10_percent_loss():
    """STC at 10 % frame loss: seeds 0 and 1 stabilized, seed 2 loses synchronism (frames lost in
    the first swing), in every member."""
    from tcsc_control.study import delay as study
    from tcsc_sim.routines.ensemble import ROUND_OFF

    for seed, expected in ((0, True), (1, True), (2, False)):
        spec = study.RunSpec('stc', 'smib_7cyc', loss=0.1, seed=seed)
        got = [study.run_one(spec, 20.0, member=m)['stabilized'] for m in ROUND_OFF]
        assert got == [expected] * len(ROUND_OFF), (seed, got)


def test_ensemble_markdown_from_raw():
    from tcsc_control.study import delay as study

    raw = {'members': ['a', 'b'], 'runs': {
        'margins': {'nmpc': {'gen2_20cyc': {'0': [True, True], '1': [True, False], '2': [False, True]}}},
        'stc_loss_10pct': {'0': [True, False]}}}
    assert study.member_margins(raw['runs']['margins']['nmpc']['gen2_20cyc']) == [1, 0]
    text = study.ensemble_markdown(raw)
    assert '| nmpc | gen2_20cyc | 0 / 0.5 / 1 | **fragile** |' in text
    assert '| seed 0 | 50% of 2 (fragile) |' in text
