"""The Simulator step API, Sample contents, clamping, and run_closed_loop."""
from __future__ import annotations

import numpy as np
import pytest

from tcsc_control.interface import ControllerConfigError
from tcsc_control.registry import CONTROLLERS, NoControl, make_controller
from tcsc_sim.case import load_case
from tcsc_sim.events import Fault, Scenario
from tcsc_sim.sample import Sample
from tcsc_sim.simulator import Simulator, Trajectory, make_simulator, run_closed_loop


@pytest.fixture
def sim():
    return make_simulator('four_machine', Scenario((Fault.cycles(2, 20),), 2.0))


def test_protocol_and_sample_zero(sim):
    assert isinstance(sim, Simulator)
    assert sim.n_tcsc == 1 and sim.machine_ids == (1, 2, 3, 4) and sim.h_s == pytest.approx(1 / 60)
    s0 = sim.reset()
    assert isinstance(s0, Sample) and s0.k == 0 and s0.t_s == 0.0
    assert s0.rel_angles_rad.shape == (3,) and s0.speeds_pu.shape == (4,)
    assert s0.tcsc_phasors.shape == (1, 4) and s0.u_pu.shape == (1,)
    assert s0.electrical_power_pu.shape == (4,)
    assert np.degrees(s0.rel_angles_rad) == pytest.approx([-69.794, -56.202, -86.723], abs=1e-3)
    # TCSC phasors (the default TCSC in line 3-7): printed V3, V7 with angles relative to machine 1
    # (at +17.629 deg)
    v3, th3, v7, th7 = s0.tcsc_phasors[0]
    assert v3 == pytest.approx(1.0, abs=1e-9) and v7 == pytest.approx(0.9334257, abs=1e-9)
    assert np.degrees(th3) == pytest.approx(-50.3162 - 17.62864, abs=1e-4)
    assert np.degrees(th7) == pytest.approx(-72.2792 - 17.62864, abs=1e-4)
    # 3-7 flow from the printed V3, V7 (lossless line, x = 0.5): gen 3's whole output (0.698)
    p37 = 1.0 * 0.9334257 * np.sin(np.radians(-50.3162 + 72.2792)) / 0.5
    assert p37 == pytest.approx(0.698, abs=1e-3)
    assert s0.extra['tcsc1_p_pu'] == pytest.approx(p37, abs=1e-5)
    assert not s0.fault_on and not s0.lost_synchronism
    # the first version's TCSC in line 6-7 (four_machine_tcsc67): printed V6, V7 and 6-7 flow
    s67 = make_simulator('four_machine_tcsc67', Scenario((Fault.cycles(2, 20),), 2.0)).reset()
    v6, th6, v7, th7 = s67.tcsc_phasors[0]
    assert v6 == pytest.approx(0.9772128, abs=1e-9) and v7 == pytest.approx(0.9334257, abs=1e-9)
    assert np.degrees(th6) == pytest.approx(-59.1333 - 17.62864, abs=1e-4)
    assert np.degrees(th7) == pytest.approx(-72.2792 - 17.62864, abs=1e-4)
    assert s67.extra['tcsc1_p_pu'] == pytest.approx(0.010620, abs=1e-5)   # printed 6-7 flow


def test_events_at_t0_take_effect_after_sample_0(sim):
    s0 = sim.reset()
    s1 = sim.step([0.0])
    assert not s0.fault_on and s1.fault_on and s1.k == 1
    assert s1.t_s == pytest.approx(1 / 60)
    for _ in range(19):
        s = sim.step([0.0])
    assert s.k == 20 and s.fault_on            # the interval that ended at 20 cycles was faulted
    assert not sim.step([0.0]).fault_on


def test_clamping_is_counted_and_applied(sim):
    sim.reset()
    s = sim.step([2.0])                    # the default TCSC's u_max: 20 % inductive of x = 0.5
    assert sim.clamped_commands == 1 and s.u_pu[0] == sim.u_max[0]
    assert s.u_pu[0] == pytest.approx(1 / 3, abs=1e-12)
    s = sim.step([-0.2])
    assert sim.clamped_commands == 1 and s.u_pu[0] == -0.2
    sim.step([-9.0])
    assert sim.clamped_commands == 2
    with pytest.raises(ValueError, match='finite'):
        sim.step([np.nan])
    with pytest.raises(ValueError):
        sim.step([0.1, 0.2])


def test_u_changes_the_tcsc_branch_flow():
    sim = make_simulator('four_machine', Scenario((), 1.0))
    sim.reset()
    base = sim.step([0.0]).extra['tcsc1_p_pu']
    more = sim.step([0.04]).extra['tcsc1_p_pu']   # j u added to the line admittance: smaller |b|
    assert more < base - 1e-3                      # a weaker tie carries less power (literal (2.62))


def test_reset_restarts(sim):
    a = run_closed_loop(sim)
    b = run_closed_loop(sim)
    assert np.array_equal(a.rel_angles_rad, b.rel_angles_rad)


def test_run_closed_loop_shapes_and_controller(sim):
    class Recorder:
        def __init__(self):
            self.calls = 0

        def reset(self):
            self.calls = 0

        def compute(self, sample):
            self.calls += 1
            return np.array([0.1 if sample.k % 2 else -0.1])

        def diagnostics(self):
            return {'calls': self.calls}

    ctrl = Recorder()
    tr = run_closed_loop(sim, ctrl)
    assert isinstance(tr, Trajectory)
    n = int(round(2.0 / sim.h_s)) + 1
    assert tr.samples == n and tr.t_s[-1] == pytest.approx(2.0)
    assert tr.rel_angles_rad.shape == (n, 3) and tr.speeds_pu.shape == (n, 4)
    assert tr.u_pu.shape == (n, 1) and tr.tcsc_phasors.shape == (n, 1, 4)
    assert tr.u_pu[0, 0] == -0.1 and tr.u_pu[1, 0] == 0.1
    assert len(tr.diagnostics) == n - 1 and tr.diagnostics[-1]['calls'] == n - 1
    assert 'tcsc1_p_pu' in tr.extra


def test_stop_on_loss():
    sim = make_simulator('four_machine', Scenario((Fault.cycles(3, 3),), 10.0))
    tr = run_closed_loop(sim, stop_on_loss=True)
    assert not tr.stable and tr.t_s[-1] == pytest.approx(tr.lost_synchronism_at_s)


def test_region_is_omega_x():
    sim = make_simulator('four_machine', Scenario((Fault.cycles(3, 3),), 10.0))
    tr = run_closed_loop(sim)
    k = int(np.argmax(tr.t_s >= tr.lost_synchronism_at_s))
    rel = np.degrees(tr.rel_angles_rad)
    ws = tr.speeds_pu[:, 1:] - tr.speeds_pu[:, :1] + 1.0
    inside = lambda j: (np.all(rel[j] >= -150) and np.all(rel[j] <= 50)
                        and np.all(ws[j] >= 0.99) and np.all(ws[j] <= 1.01))
    assert all(inside(j) for j in range(k)) and not inside(k)


def test_make_simulator_accepts_name_path_and_object(tmp_path):
    import importlib.resources
    src = importlib.resources.files('tcsc_sim') / 'cases' / 'four_machine.yaml'
    p = tmp_path / 'c.yaml'
    p.write_text(src.read_text())
    for spec in ('four_machine', str(p), load_case('four_machine')):
        assert make_simulator(spec).reset().k == 0


def test_registry():
    assert CONTROLLERS['none'] == 'tcsc_control.registry:NoControl'
    sim = make_simulator('four_machine')
    ctrl = make_controller('none', sim)
    assert isinstance(ctrl, NoControl) and np.array_equal(ctrl.compute(sim.reset()), [0.0])
    with pytest.raises(ControllerConfigError, match="available: \\[.*'none'"):
        make_controller('nonsense', sim)
    with pytest.raises(ControllerConfigError, match='no parameters'):
        make_controller('none', sim, gain=3)


def test_cases_without_tcsc_and_rings():
    from fixtures.ring_case import ring_case
    sim = make_simulator(ring_case(3, 0), Scenario((Fault.cycles(2, 3),), 1.0))
    tr = run_closed_loop(sim)
    assert sim.n_tcsc == 0 and tr.tcsc_phasors.shape == (61, 0, 4) and tr.u_pu.shape == (61, 0)
    with pytest.raises(ValueError, match='n_machines >= 3'):
        ring_case(2, 0)


def test_step_convergence_helper_under_closed_loop():
    """Accuracy with a controller that switches every sample (bang-bang Lyapunov law)."""
    from tcsc_control.lyapunov import LyapunovDamping
    from tcsc_sim.routines.linearization import step_convergence
    err = step_convergence('four_machine', Scenario((Fault.cycles(4, 10),), 10.0),
                           controller_factory=LyapunovDamping)
    assert err < 1e-6
