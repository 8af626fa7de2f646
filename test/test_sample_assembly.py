"""SampleAssembler (tcsc_control.sample_assembly) and PlantDescription (tcsc_sim.plant), no ROS."""
from __future__ import annotations

import math

import numpy as np
import pytest

from msg_defs import LabelledArray
from tcsc_control.registry import available_controllers, make_controller
from tcsc_control.sample_assembly import SampleAssembler
from tcsc_sim.plant import PlantDescription
from tcsc_sim.events import Scenario
from tcsc_sim.simulator import make_simulator, run_closed_loop

SCEN = Scenario.from_options(fault_bus=3, fault_cycles=3.0, duration_s=0.5)
FOUR = PlantDescription.from_simulator(make_simulator('four_machine', SCEN))


def _part(topic: str, k: int, ids, values) -> LabelledArray:
    v = np.asarray(values, float)
    return LabelledArray(topic, k / 60, k, tuple(ids), v.reshape(len(ids), -1))


def angles(k, v=(0.1, 0.2, 0.3)):
    return _part('grid/rotor_angles', k, (2, 3, 4), v)


def speeds(k):
    return _part('grid/rotor_speeds', k, (1, 2, 3, 4), [1.0] * 4)


def phasors(k):
    return _part('tcsc/bus_phasors', k, (1,), [0.97, -1.0, 0.93, -1.2])


def test_single_part_sample_and_nan_fields():
    a = SampleAssembler(('angles',), FOUR)
    s = a.add('angles', angles(5))
    assert s.k == 5 and s.t_s == 5 / 60 and s.rel_angles_rad.tolist() == [0.1, 0.2, 0.3]
    assert np.all(np.isnan(s.speeds_pu)) and s.speeds_pu.size == 4
    assert s.tcsc_phasors.shape == (1, 4) and np.all(np.isnan(s.tcsc_phasors))
    assert s.u_pu.tolist() == [0.0]
    assert a.add('speeds', speeds(6)) is None      # not a part of this assembler: ignored, not counted
    assert a.counters() == {'last_sample': 5, 'rejected': 0, 'out_of_order': 0, 'duplicates': 0, 'restarts': 0,
                            'conflicts': 0}


def test_partial_samples_complete_when_all_parts_are_in():
    a = SampleAssembler(('angles', 'speeds', 'phasors'), FOUR)
    assert a.add('angles', angles(1)) is None
    assert a.add('phasors', phasors(1)) is None
    assert a.buffered == 1
    s = a.add('speeds', speeds(1))
    assert s is not None and s.k == 1 and s.tcsc_phasors.tolist() == [[0.97, -1.0, 0.93, -1.2]]
    assert a.buffered == 0


def test_out_of_order_and_duplicates():
    a = SampleAssembler(('angles', 'speeds'), FOUR)
    a.add('angles', angles(3))                  # sample 3 never completes
    assert a.add('angles', angles(4)) is None
    assert a.add('angles', angles(4)) is None   # the same part twice
    assert a.duplicates == 1
    s = a.add('speeds', speeds(4))
    assert s.k == 4 and a.out_of_order == 1     # sample 3 discarded: it can never complete in order
    assert a.add('speeds', speeds(3)) is None and a.out_of_order == 2   # older than the last computed
    assert a.add('angles', angles(4)) is None and a.duplicates == 2     # the last computed again
    assert a.buffered == 0


def test_bounded_buffer_of_incomplete_samples():
    a = SampleAssembler(('angles', 'speeds'), FOUR, buffer_limit=8)
    for k in range(1, 100):
        a.add('angles', angles(k))
    assert a.buffered <= 9


def test_new_run_at_sample_0_restarts():
    calls: list[int] = []
    a = SampleAssembler(('angles',), FOUR, on_restart=calls.append)
    a.add('angles', angles(0))
    a.add('angles', angles(7))
    a.last_u = np.array([0.2])
    assert a.add('angles', angles(3)) is None and a.out_of_order == 1
    s = a.add('angles', angles(0))
    assert s is not None and s.k == 0 and a.restarts == 1 and calls == [7]
    assert s.u_pu.tolist() == [0.0]             # the held command starts over too
    a.add('angles', angles(0, (0.1, 0.1, 0.1)))
    assert a.restarts == 1 and a.duplicates == 1  # sample 0 right after sample 0 is a duplicate


def test_rejected_parts_are_counted():
    a = SampleAssembler(('angles',), FOUR)
    a.reject()
    a.reject()
    assert a.rejected == 2 and a.last_k == -1


def test_armature_currents_go_to_extra():
    plant = PlantDescription.from_simulator(make_simulator('smib_detailed'))
    a = SampleAssembler(('currents',), plant)
    s = a.add('currents', _part('grid/armature_currents', 2, (1,), [0.9]))
    assert s.extra == {'It_pu_1': 0.9, 'It_pu': 0.9}
    assert a.expected_ids == {'angles': (1,), 'speeds': (1,), 'phasors': (1,), 'currents': (1,)}


def test_unknown_part_refused():
    with pytest.raises(ValueError, match='parts'):
        SampleAssembler(('voltages',), FOUR)


@pytest.mark.parametrize('case,angle_ids,currents', [
    ('four_machine', (2, 3, 4), ()), ('four_machine_detailed', (2, 3, 4), ('It_pu_1', 'It_pu_2', 'It_pu_3', 'It_pu_4')),
    ('smib_classical', (1,), ()), ('smib_detailed', (1,), ('It_pu',))])
def test_plant_description_of_a_simulator(case, angle_ids, currents):
    sim = make_simulator(case)
    plant = PlantDescription.from_simulator(sim)
    assert plant.case is sim.case and plant.h_s == sim.h_s and plant.n_tcsc == sim.n_tcsc
    assert plant.angle_ids == angle_ids and plant.armature_current_keys == currents
    assert plant.u_min.tolist() == np.asarray(sim.u_min).reshape(-1).tolist()
    probe = plant.probe_sample()
    assert probe.rel_angles_rad.size == len(angle_ids) and set(probe.extra) == set(currents)
    assert all(math.isfinite(v) for v in probe.speeds_pu)


@pytest.mark.parametrize('policy', [p for p in available_controllers() if p.startswith(('coordinated', 'lqr', 'none'))])
def test_controllers_built_from_a_description_equal_those_built_from_a_simulator(policy):
    """The registry factories need only the description (what a controller node has)."""
    ref = run_closed_loop(make_simulator('four_machine', SCEN), make_controller(policy, make_simulator('four_machine', SCEN)))
    got = run_closed_loop(make_simulator('four_machine', SCEN), make_controller(policy, FOUR))
    assert np.array_equal(ref.u_pu, got.u_pu) and np.array_equal(ref.rel_angles_rad, got.rel_angles_rad)


def test_stc_and_smib_factories_take_a_description():
    smib = PlantDescription.from_simulator(make_simulator('smib_classical'))
    for name in ('smib_gpc', 'smib_lqr', 'stc'):
        assert make_controller(name, smib) is not None
    assert make_controller('lyapunov_damping', FOUR).compute(FOUR.probe_sample()).shape == (1,)


def test_two_different_copies_of_a_part_are_a_conflict():
    seen = []
    a = SampleAssembler(('angles', 'speeds'), FOUR, on_conflict=lambda part, k: seen.append((part, k)))
    assert a.add('angles', angles(1)) is None
    assert a.add('angles', angles(1)) is None                     # identical copy: a duplicate only
    assert a.conflicts == 0 and a.duplicates == 1
    assert a.add('angles', angles(1, (0.5, 0.2, 0.3))) is None   # pending sample, other values
    assert a.add('speeds', speeds(1)) is not None
    assert a.add('angles', angles(1, (0.9, 0.2, 0.3))) is None   # completed sample, other values
    assert a.conflicts == 2 and seen == [('angles', 1), ('angles', 1)]
    a.add('angles', angles(2))
    assert a.add('speeds', speeds(2)) is not None
    assert a.add('angles', angles(1, (0.7, 0.2, 0.3))) is None   # older sample: out of order, no conflict
    assert a.conflicts == 2 and a.out_of_order == 1
