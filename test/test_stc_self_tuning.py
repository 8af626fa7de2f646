"""The self-tuning controller object (Algorithm 5.3) on simulated bilinear plants."""
import math

import numpy as np
import pytest

from tcsc_control.interface import Controller, ControllerConfigError
from tcsc_control.stc import bilinear_model as bm
from tcsc_control.stc.self_tuning import STCConfig, SelfTuningController, make_stc
from tcsc_sim.sample import Sample

# lightly unstable oscillatory bilinear plant: poles |p| = 1.01
TRUE = [1.9, -1.02, 0.3, 0.1, 0.4, 0.0]


class BilinearPlant:
    """A bilinear ARX plant (5.2) exposing the simulator's Sample interface; output in speeds_pu[0]
    (and in rel_angles_rad for the multi-output test). ``corrupt`` maps k -> bool (NaN output)."""

    h_s = 1 / 60
    n_tcsc = 1

    def __init__(self, thetas=(TRUE,), order=2, y0=0.3, u_lim=0.5, corrupt=None):
        self.thetas, self.order, self.y0, self.corrupt = thetas, order, y0, corrupt
        self.u_min = np.array([-u_lim])
        self.u_max = np.array([u_lim])
        self.machine_ids = tuple(range(len(thetas)))

    def reset(self):
        self.k = 0
        self.ys = [[self.y0 * (j + 1)] * self.order for j in range(len(self.thetas))]   # newest last
        self.us = [0.0] * self.order
        return self._sample()

    def step(self, u):
        u = float(np.clip(np.asarray(u).reshape(-1)[0], self.u_min[0], self.u_max[0]))
        self.us.append(u)
        for j, th in enumerate(self.thetas):
            a, b, c = bm.split_theta(th, self.order)
            hy = self.ys[j]
            y = sum(a[i] * hy[-1 - i] + b[i] * self.us[-1 - i] + c[i] * hy[-1 - i] * self.us[-1 - i]
                    for i in range(self.order))
            hy.append(y)
        self.k += 1
        return self._sample()

    def _sample(self):
        ys = [h[-1] for h in self.ys]
        if self.corrupt and self.corrupt(self.k):
            ys = [math.nan] * len(ys)
        return Sample(k=self.k, t_s=self.k * self.h_s, rel_angles_rad=np.array(ys),
                      speeds_pu=np.array(ys), tcsc_phasors=np.zeros((1, 4)),
                      u_pu=np.array([self.us[-1]]), extra={'armature_current_pu': ys[0]})


def run(plant, ctrl, K=400):
    s = plant.reset()
    if ctrl is not None:
        ctrl.reset()
    ys, us, diags = [], [], []
    for _ in range(K):
        u = ctrl.compute(s) if ctrl is not None else np.zeros(1)
        if ctrl is not None:
            diags.append(ctrl.diagnostics())
        s = plant.step(u)
        ys.append(s.speeds_pu.copy())
        us.append(float(u[0]))
    return np.array(ys), np.array(us), diags


def base_cfg(**kw):
    d = dict(signals=('speed:0',), order=2, theta0=[0, 0, 1, 0, 0, 0], q0=2.0, rho1=0.05,
             yref=[0.0], deadzone_eps=1e-8, controller='one_step')
    d.update(kw)
    return STCConfig(**d)


def test_is_a_controller_and_open_loop_plant_is_unstable():
    plant = BilinearPlant()
    y, _, _ = run(plant, None, 400)
    assert np.max(np.abs(y[-50:])) > 1.0                      # oscillation grows without control
    ctrl = SelfTuningController(base_cfg(), -0.5, 0.5)
    assert isinstance(ctrl, Controller)


@pytest.mark.parametrize('controller,horizon', [('one_step', 1), ('two_step', 2), ('two_step_newton', 2),
                                                ('ngpc', 3)])
def test_stc_stabilizes_and_identifies_bilinear_plant(controller, horizon):
    plant = BilinearPlant()
    ctrl = SelfTuningController(base_cfg(controller=controller, horizon=horizon), -0.5, 0.5)
    y, u, diags = run(plant, ctrl, 400)
    assert np.max(np.abs(y[-100:])) < 1e-3                    # regulated to yref = 0
    d = diags[-1]
    assert d['rejected_inputs'] == 0 and d['controller'] == controller
    for key in ('theta_0_a1', 'theta_0_c1', 'trace_0', 'deadzone_0', 'solve_ms', 'param_clip_count',
                'regularization_resets', 'u_at_bound_count'):
        assert key in d
    # closed-loop data are not persistently exciting (Sec 5.2), so theta need not reach the truth;
    # what must hold: the gain has the plant's sign and the prediction error dies out
    assert d['theta_0_b1'] > 0
    e = np.abs([x['pred_error_0'] for x in diags])
    assert e[60:150].sum() < 1e-2 * e[:30].sum()


def test_non_finite_measurements_are_rejected_and_command_held():
    bad = {30, 31, 60}
    plant = BilinearPlant(corrupt=lambda k: k in bad)
    ctrl = SelfTuningController(base_cfg(), -0.5, 0.5)
    s = plant.reset()
    ctrl.reset()
    prev_cmd = None
    for k in range(120):
        u = ctrl.compute(s)
        d = ctrl.diagnostics()
        if k in bad:
            assert d['rejected_this_step'] and u[0] == prev_cmd     # last safe command held
            assert all(np.all(np.isfinite(ident.theta)) for ident in ctrl.identifiers)
        prev_cmd = float(u[0])
        s = plant.step(u)
    assert ctrl.rejected == len(bad)
    for ident in ctrl.identifiers:
        assert np.all(np.isfinite(ident.theta)) and np.all(np.isfinite(ident.P))
    assert ctrl.diagnostics()['rejected_inputs'] == len(bad)


def test_identifier_never_sees_nan():
    plant = BilinearPlant(corrupt=lambda k: k % 7 == 3)
    ctrl = SelfTuningController(base_cfg(), -0.5, 0.5)
    calls = []
    orig = ctrl.identifiers[0].update

    def spy(phi, y, fault_on=False):
        calls.append((list(phi), y))
        return orig(phi, y, fault_on)

    ctrl.identifiers[0].update = spy
    run(plant, ctrl, 100)
    assert calls and all(all(math.isfinite(v) for v in phi) and math.isfinite(y) for phi, y in calls)


def one_step_oracle(theta, y, yref, rho1, lo, hi):
    """(5.46) by hand on the first sample (output history [y, y], command history 0): E = (a1 + a2) y,
    b0 = b1 + c1 y, u = -(E - yref) b0 / (rho1 + b0^2), clipped to [lo, hi]."""
    a1, a2, b1, _b2, c1, _c2 = theta
    E, b0 = (a1 + a2) * y, b1 + c1 * y
    return min(max(-(E - yref) * b0 / (rho1 + b0 * b0), lo), hi)


@pytest.mark.parametrize('y0', [0.3, 0.4])      # unconstrained optimum -0.49 / -0.62
@pytest.mark.parametrize('zeta', [1.0, 0.5, 2.0])
def test_compensation_scales_command_and_range(y0, zeta):
    """(5.36): the optimizer works on [u_min, u_max] / zeta and the command is zeta times its result."""
    plant = BilinearPlant(y0=y0)
    ctrl = SelfTuningController(base_cfg(adapt=False, theta0=TRUE, compensation=zeta), -0.5, 0.5)
    ctrl.reset()
    u = ctrl.compute(plant.reset())[0]
    d = ctrl.diagnostics()
    want = one_step_oracle(TRUE, y0, 0.0, 0.05, -0.5 / zeta, 0.5 / zeta)
    assert d['u_computed'] == pytest.approx(want, rel=1e-12)
    assert u == pytest.approx(zeta * want, rel=1e-12) and d['u_command'] == pytest.approx(u, rel=1e-15)
    assert -0.5 <= u <= 0.5


def test_delays_shift_measurement_and_command():
    """Same sample stream to three fixed-model controllers: the computation delay outputs the
    undelayed command one sample late; the measurement delay acts on the previous sample."""
    plant = BilinearPlant()
    samples = [plant.reset()] + [plant.step([0.1 * math.sin(0.3 * k)]) for k in range(40)]
    mk = lambda **kw: SelfTuningController(base_cfg(adapt=False, theta0=TRUE, **kw), -0.5, 0.5)
    base, comp, meas = mk(), mk(computation_delay=1), mk(measurement_delay=1)
    ub = [base.compute(s)[0] for s in samples]
    uc = [comp.compute(s)[0] for s in samples]
    assert uc[0] == 0.0 and uc[1:] == pytest.approx(ub[:-1], abs=1e-15)
    um = [meas.compute(s)[0] for s in samples]
    # the measurement-delayed controller sees y_{k-1} with the u history of k: check one sample
    ref = mk()
    ref.compute(samples[0])
    shifted = Sample(**{**samples[5].__dict__, 'speeds_pu': samples[4].speeds_pu})
    ref.reset()
    for s in samples[:5]:
        ref.compute(Sample(**{**s.__dict__, 'speeds_pu': samples[max(s.k - 1, 0)].speeds_pu}))
    assert ref.compute(shifted)[0] == pytest.approx(um[5], abs=1e-15)


def test_multimachine_three_identifiers_one_tcsc():
    thetas = ([1.9, -1.02, 0.3, 0.1, 0.4, 0.0], [1.8, -0.95, 0.2, 0.0, 0.1, 0.0],
              [1.7, -0.9, -0.1, 0.05, 0.0, 0.0])
    plant = BilinearPlant(thetas=thetas, y0=0.1)
    cfg = base_cfg(signals=('rel_angle:0', 'rel_angle:1', 'rel_angle:2'), yref=[0, 0, 0],
                   theta0=[0, 0, 1, 0, 0, 0], rho1=0.05)
    ctrl = SelfTuningController(cfg, -0.5, 0.5)
    y, _, d = run(plant, ctrl, 500)
    assert len(ctrl.identifiers) == 3 and 'theta_2_b1' in d[-1]
    assert np.max(np.abs(y[-100:, 0])) < 0.05                # the unstable machine is stabilized
    cfg_mm = base_cfg(signals=('rel_angle:0', 'rel_angle:1', 'rel_angle:2'), yref=[0, 0, 0],
                      controller='minmax', rho1=0.05)
    ctrl_mm = SelfTuningController(cfg_mm, -0.5, 0.5)
    run(plant, ctrl_mm, 50)
    assert ctrl_mm.diagnostics()['minmax_chosen'] in (0, 1, 2)


def test_parameter_bounds_respected_in_closed_loop():
    plant = BilinearPlant()
    cfg = base_cfg(param_bounds={'b1': (0.1, 2.0), 'c1': (-3.0, -0.1)}, theta0=[0, 0, 1, 0, -1.5, 0])
    ctrl = SelfTuningController(cfg, -0.5, 0.5)
    _, _, diags = run(plant, ctrl, 200)
    for d in diags:
        assert 0.1 <= d['theta_0_b1'] <= 2.0 and -3.0 <= d['theta_0_c1'] <= -0.1


def test_factory_and_config_errors():
    plant = BilinearPlant()
    ctrl = make_stc(plant, signals=['speed:0'], order=2, controller='two_step', rho1=6.0,
                    param_bounds={'b1': [0.1, 2]}, prefilter=[0.2, 0.05], compensation=0.5)
    assert ctrl.u_max == 0.5 and ctrl.filters is not None
    with pytest.raises(ControllerConfigError):
        make_stc(plant, bogus=1)
    with pytest.raises(ControllerConfigError):
        make_stc(plant, controller='lqr')
    with pytest.raises(ControllerConfigError):
        make_stc(plant, signals=['speed:0', 'speed:1'], controller='two_step')
    with pytest.raises(ControllerConfigError):
        make_stc(plant, signals=['voltage:0'])
    with pytest.raises(ControllerConfigError):
        make_stc(plant, rho1=0.0)


def test_degenerate_control_step_holds_command_and_is_counted(monkeypatch):
    plant = BilinearPlant()
    ctrl = SelfTuningController(base_cfg(), -0.5, 0.5)
    s = plant.reset()
    ctrl.reset()
    u0 = ctrl.compute(s)
    s = plant.step(u0)

    def boom():
        raise ControllerConfigError('degenerate')

    monkeypatch.setattr(ctrl, '_control', boom)
    u1 = ctrl.compute(s)
    assert u1[0] == u0[0] and ctrl.diagnostics()['control_failures'] == 1


def test_forgetting_schedule_and_fault_freeze_follow_sample_fault_flag():
    plant = BilinearPlant()
    ctrl = SelfTuningController(base_cfg(lambda_fault=0.5, deadzone_eps=None), -0.5, 0.5)
    frozen = SelfTuningController(base_cfg(identify_during_fault=False), -0.5, 0.5)
    s = plant.reset()
    ctrl.reset()
    frozen.reset()
    for k in range(8):
        s.fault_on = 3 <= k < 6
        u = ctrl.compute(s)
        frozen.compute(s)
        if k >= 3:                                   # histories full: identification runs
            assert ctrl.identifiers[0].last.lam == (0.5 if s.fault_on else 1.0)
            assert frozen.diagnostics()['identification_ran'] == (not s.fault_on)
        s = plant.step(u)


@pytest.mark.parametrize('bad', [{'yref': [float('nan')]}, {'y_offset': [float('inf')]}, {'v': [-1.0]},
                                 {'rho1': float('inf')}])
def test_non_finite_or_negative_settings_refused(bad):
    from tcsc_control.interface import ControllerConfigError
    from tcsc_control.stc.self_tuning import STCConfig

    with pytest.raises(ControllerConfigError):
        STCConfig(signals=('speed:0',), **bad).validate()
