"""ROS nodes: lockstep over DDS equals the in-process loop; bad input is counted, never fatal."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

import msg_defs
from tcsc_ros.qos import COMMAND_QOS, MEASUREMENT_QOS
from tcsc_ros.runtime import NodeConfigError

pytestmark = pytest.mark.ros

SCENARIO = {'case': 'four_machine', 'fault_bus': 3, 'fault_cycles': 3.0, 'duration_s': 1.5}


def _params(d: dict) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in d.items()]


def _in_process(policy: str, duration_s: float):
    from tcsc_control.registry import make_controller
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    scen = Scenario.from_options(fault_bus=SCENARIO['fault_bus'], fault_cycles=SCENARIO['fault_cycles'],
                                 duration_s=duration_s)
    sim = make_simulator(SCENARIO['case'], scen)
    design = make_simulator(SCENARIO['case'], scen)
    ctrl = make_controller(policy, design) if policy != 'none' else None
    return run_closed_loop(sim, ctrl)


def _lockstep_over_ros(ros_context, executor, spin, policy: str, traj: str):
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    sim_node = SimulatorNode(context=ros_context, parameter_overrides=_params(dict(SCENARIO, mode='lockstep',
                                                                                 trajectory_out=traj)))
    ctrl_node = CoordinatedControllerNode(context=ros_context,
                                          parameter_overrides=_params(dict(SCENARIO, policy=policy)))
    executor.add_node(sim_node)
    executor.add_node(ctrl_node)
    try:
        assert spin(executor, lambda: sim_node.done, timeout=60.0), 'lockstep run did not finish'
        return sim_node, ctrl_node
    finally:
        executor.remove_node(sim_node)
        executor.remove_node(ctrl_node)


@pytest.mark.parametrize('policy', ['none', 'coordinated'])
def test_lockstep_over_ros_equals_in_process_loop(ros_context, executor, spin, policy, tmp_path):
    from tcsc_control.registry import available_controllers

    if policy not in available_controllers():
        pytest.fail(f'controller {policy!r} is not registered')
    sim_node, ctrl_node = _lockstep_over_ros(ros_context, executor, spin, policy, str(tmp_path / 'traj.json'))
    ref = _in_process(policy, SCENARIO['duration_s'])
    hist = sim_node.session.history
    assert len(hist) == ref.samples
    ros_angles = np.array([h['rel_angles_rad'] for h in hist])
    ros_u = np.array([h['u_pu'] for h in hist])
    assert np.max(np.abs(ros_angles - ref.rel_angles_rad)) < 1e-9
    # Sample k carries the command held over the interval that ended at k.
    assert np.max(np.abs(ros_u[1:] - ref.u_pu[:-1])) < 1e-9
    assert sim_node.missed == 0 and sim_node.rejected == 0 and ctrl_node.fallbacks == 0
    sim_node.destroy_node()
    ctrl_node.destroy_node()


def test_controller_counts_bad_measurements_and_keeps_running(ros_context, executor, spin):
    import rclpy
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode

    ctrl = CoordinatedControllerNode(context=ros_context, parameter_overrides=_params(dict(SCENARIO, policy='none')))
    tester = rclpy.create_node('injector', context=ros_context)
    executor.add_node(ctrl)
    executor.add_node(tester)
    cmds: list = []
    tester.create_subscription(Float64MultiArray, msg_defs.SUSCEPTANCE_CMD.name, cmds.append, COMMAND_QOS)
    pubs = {s.name: tester.create_publisher(Float64MultiArray, s.name, MEASUREMENT_QOS)
            for s in (msg_defs.ROTOR_ANGLES, msg_defs.ROTOR_SPEEDS, msg_defs.TCSC_PHASORS)}
    assert spin(executor, lambda: pubs[msg_defs.ROTOR_ANGLES.name].get_subscription_count() > 0, 5.0)
    assert pubs[msg_defs.ROTOR_SPEEDS.name].get_subscription_count() == 0  # not fed back

    def send(k: int, angles=(-1.2, -0.98, -1.5)):
        pubs[msg_defs.ROTOR_ANGLES.name].publish(msg_defs.encode(msg_defs.ROTOR_ANGLES, k / 60, k, angles, (2, 3, 4)))
        pubs[msg_defs.ROTOR_SPEEDS.name].publish(msg_defs.encode(msg_defs.ROTOR_SPEEDS, k / 60, k, [1.0] * 4))
        pubs[msg_defs.TCSC_PHASORS.name].publish(msg_defs.encode(msg_defs.TCSC_PHASORS, k / 60, k, [0.97, -1.0, 0.93, -1.2]))

    bad = msg_defs.encode(msg_defs.ROTOR_ANGLES, 0.0, 0, [0.1, 0.2, 0.3], (2, 3, 4))
    bad.data = [0.0, 0.0, float('nan'), 0.2, 0.3]
    pubs[msg_defs.ROTOR_ANGLES.name].publish(bad)
    short = msg_defs.encode(msg_defs.ROTOR_ANGLES, 0.0, 0, [0.1, 0.2], (2, 3))
    pubs[msg_defs.ROTOR_ANGLES.name].publish(short)
    assert spin(executor, lambda: ctrl.rejected >= 2, 5.0)
    send(5)
    assert spin(executor, lambda: len(cmds) == 1, 5.0)
    assert msg_defs.decode(msg_defs.SUSCEPTANCE_CMD, cmds[0]).sample == 5
    send(3)  # out of order: ignored (the Chapter 4 node listens to the rotor angles only)
    assert spin(executor, lambda: ctrl.out_of_order >= 1, 5.0)
    send(6)
    assert spin(executor, lambda: len(cmds) == 2, 5.0)
    assert ctrl.rejected == 2 and len(cmds) == 2 and ctrl.out_of_order == 1
    ctrl.destroy_node()
    tester.destroy_node()


def test_stalled_controller_triggers_watchdog(ros_context, executor, spin, tmp_path):
    import rclpy
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    sim = SimulatorNode(context=ros_context, parameter_overrides=_params(dict(
        SCENARIO, duration_s=0.5, command_timeout_s=0.01, watchdog_samples=3, start_timeout_s=0.0,
        trajectory_out=str(tmp_path / 'traj.json'))))
    stalled = rclpy.create_node('stalled_controller', context=ros_context)
    pub = stalled.create_publisher(Float64MultiArray, msg_defs.SUSCEPTANCE_CMD.name, COMMAND_QOS)
    executor.add_node(sim)
    executor.add_node(stalled)
    assert spin(executor, lambda: sim.started, 5.0)
    pub.publish(msg_defs.encode(msg_defs.SUSCEPTANCE_CMD, 0.0, 0, [0.4]))  # one command, then silence
    assert spin(executor, lambda: sim.done, 30.0)
    assert sim.watchdog_trips == 1
    assert sim.missed >= 25
    u = np.array([h['u_pu'][0] for h in sim.session.history])
    assert np.all(u[-10:] == 0.0), 'nominal compensation after the watchdog'
    sim.destroy_node()
    stalled.destroy_node()


def test_invalid_parameters_refused(ros_context):
    from rclpy.exceptions import InvalidParameterValueException
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    with pytest.raises(NodeConfigError, match='mode'):
        SimulatorNode(context=ros_context, parameter_overrides=_params({'mode': 'fast'}))
    with pytest.raises(NodeConfigError, match='case'):
        SimulatorNode(context=ros_context, parameter_overrides=_params({'case': '/no/such/case.yaml'}))
    with pytest.raises(InvalidParameterValueException):
        CoordinatedControllerNode(context=ros_context, parameter_overrides=_params({'horizon': 0}))
    with pytest.raises(NodeConfigError, match='policy'):
        CoordinatedControllerNode(context=ros_context, parameter_overrides=_params({'policy': 'magic'}))
    from tcsc_control.nodes.stc_node import STCControllerNode
    with pytest.raises(NodeConfigError, match='speed:5'):
        STCControllerNode(context=ros_context, parameter_overrides=_params(
            {'case': 'smib_detailed', 'signals': ['speed:5']}))
    node = CoordinatedControllerNode(context=ros_context, parameter_overrides=_params({'policy': 'none'}))
    result = node.set_parameters([Parameter('horizon', value=8)])[0]
    assert not result.successful and 'start-up' in result.reason
    node.destroy_node()


@pytest.mark.parametrize('module,node_name,params', [
    ('tcsc_sim.nodes.simulator_node', 'tcsc_simulator', dict(SCENARIO, duration_s=600.0)),
    ('tcsc_control.nodes.coordinated_node', 'tcsc_coordinated_controller', dict(SCENARIO, policy='coordinated')),
    ('tcsc_control.nodes.stc_node', 'tcsc_stc_controller',
     {'case': 'smib_detailed', 'fault_bus': 1, 'fault_cycles': 7.0, 'trip_line': '1-2', 'signals': ['speed:0']}),
])
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_console_script_starts_with_params_file_and_stops_on_signal(tmp_path, module, node_name, params, sig):
    pfile = tmp_path / 'params.yaml'
    pfile.write_text(yaml.safe_dump({node_name: {'ros__parameters': params}}))
    proc = subprocess.Popen([sys.executable, '-m', module, '--ros-args', '--params-file', str(pfile)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=dict(os.environ))
    try:
        deadline = time.monotonic() + 30
        out = ''
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            out += line
            if 'on case' in line or 'simulation of' in line:
                break
        assert proc.poll() is None, out
        t0 = time.monotonic()
        proc.send_signal(sig)
        proc.wait(timeout=5)
        assert time.monotonic() - t0 < 2.0
        assert proc.returncode == 0, out + proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()


STC_SPEED = {'signals': ['speed:0'], 'order': 2, 'theta0': [0.0, 0.0, 1.0, 0.0, -1.5, 0.0], 'q0': 100.0,
             'param_bounds': ['b1:0.1:2', 'c1:-3:-0.1'], 'controller': 'two_step', 'horizon': 2,
             'rho1': 0.025, 'compensation': 10.0, 'deadzone_eps': 1e-4, 'yref': [1.0]}
SMIB_SCENARIO = {'case': 'smib_detailed', 'fault_bus': 1, 'fault_cycles': 7.0, 'trip_line': '1-2',
                 'duration_s': 2.0}


def test_stc_lockstep_over_ros_equals_in_process_loop(ros_context, executor, spin, tmp_path):
    from tcsc_control.nodes.stc_node import STCControllerNode
    from tcsc_control.registry import make_controller
    from tcsc_sim.nodes.simulator_node import SimulatorNode
    from tcsc_sim.events import Scenario
    from tcsc_sim.simulator import make_simulator, run_closed_loop

    sim_node = SimulatorNode(context=ros_context, parameter_overrides=_params(
        dict(SMIB_SCENARIO, trajectory_out=str(tmp_path / 'traj.json'))))
    ctrl_node = STCControllerNode(context=ros_context, parameter_overrides=_params(dict(SMIB_SCENARIO, **STC_SPEED)))
    executor.add_node(sim_node)
    executor.add_node(ctrl_node)
    assert spin(executor, lambda: sim_node.done, timeout=60.0)
    scen = Scenario.from_options(fault_bus=1, fault_cycles=7, trip_line='1-2', duration_s=2.0)
    params = dict(STC_SPEED, param_bounds={'b1': (0.1, 2.0), 'c1': (-3.0, -0.1)})
    ref = run_closed_loop(make_simulator('smib_detailed', scen),
                          make_controller('stc', make_simulator('smib_detailed', scen), **params))
    ros_angles = np.array([h['rel_angles_rad'] for h in sim_node.session.history])
    assert ros_angles.shape == ref.rel_angles_rad.shape
    assert np.max(np.abs(ros_angles - ref.rel_angles_rad)) < 1e-9
    assert ctrl_node.fallbacks == 0 and sim_node.missed == 0
    executor.remove_node(sim_node)
    executor.remove_node(ctrl_node)
    sim_node.destroy_node()
    ctrl_node.destroy_node()


def test_simulator_rejects_future_and_foreign_commands(ros_context, executor, spin):
    import rclpy
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    sim = SimulatorNode(context=ros_context, parameter_overrides=_params(dict(
        SCENARIO, mode='realtime', duration_s=600.0, realtime_factor=10.0, start_timeout_s=0.0,
        allowed_publishers=['commander'])))
    tester = rclpy.create_node('commander', context=ros_context)
    pub = tester.create_publisher(Float64MultiArray, msg_defs.SUSCEPTANCE_CMD.name, COMMAND_QOS)
    executor.add_node(sim)
    executor.add_node(tester)
    assert spin(executor, lambda: sim.started and pub.get_subscription_count() > 0, 5.0)
    pub.publish(msg_defs.encode(msg_defs.SUSCEPTANCE_CMD, 1e4, 10**6, [0.3]))          # future sample
    pub.publish(msg_defs.encode(msg_defs.SUSCEPTANCE_CMD, 0.0, 1, [0.25], item_ids=(7,)))  # no TCSC 7
    assert spin(executor, lambda: sim.rejected >= 2, 5.0)
    k = sim.sample.k
    pub.publish(msg_defs.encode(msg_defs.SUSCEPTANCE_CMD, k / 60, k, [0.1]))
    assert spin(executor, lambda: sim.session.last_command_sample == k, 5.0)
    assert float(sim.session.held_u[0]) == 0.1 and sim.rejected == 2
    sim.destroy_node()
    tester.destroy_node()


def test_controller_starts_over_on_a_new_run(ros_context, executor, spin):
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    ctrl = CoordinatedControllerNode(context=ros_context, parameter_overrides=_params(dict(SCENARIO, policy='lqr')))
    executor.add_node(ctrl)
    for run in range(2):
        sim = SimulatorNode(context=ros_context, parameter_overrides=_params(dict(SCENARIO, duration_s=0.3)))
        executor.add_node(sim)
        assert spin(executor, lambda: sim.done, 30.0)
        assert sim.missed == 0, f'run {run}: {sim.missed} commands missed'
        executor.remove_node(sim)
        sim.destroy_node()
    assert ctrl.restarts == 1
    ctrl.destroy_node()


def test_wrong_parameter_type_exits_with_code_2(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'tcsc_sim.nodes.simulator_node', '--ros-args',
                           '-p', 'duration_s:=5'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert 'duration_s' in proc.stderr and 'Traceback' not in proc.stderr


def test_scenario_runner_stops_its_nodes_on_sigterm(tmp_path):
    domain = str(int(os.environ['ROS_DOMAIN_ID']) % 100 + 2)
    proc = subprocess.Popen([sys.executable, '-m', 'tcsc_control.scenario_runner', '--mode', 'realtime',
                             '--duration', '300', '--no-record', '--controller', 'none',
                             '--out', str(tmp_path / 'run'), '--domain-id', domain],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = tmp_path / 'run' / 'simulator.log'
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (log.exists() and 'simulation of' in log.read_text()):
        time.sleep(0.2)
    children = subprocess.run(['pgrep', '-P', str(proc.pid)], capture_output=True, text=True).stdout.split()
    assert len(children) == 2, children
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=20)
    time.sleep(0.5)
    alive = [c for c in children if os.path.exists(f'/proc/{c}') and
             'Z' not in open(f'/proc/{c}/stat').read().split()[2]]
    assert not alive, f'node processes left running: {alive}'


def test_run_node_freezes_the_startup_heap():
    """Issue 21: run_node collects once and freezes what start-up built (imports, the node), so the
    loop's collections do not traverse it (unfrozen, one full collection stalled a lockstep
    sample of the simulator by ~100 ms, test/bench/bench_ros_breakdown.py)."""
    code = ('import gc, rclpy\n'
            'from tcsc_ros.runtime import run_node\n'
            'seen = {}\n'
            'def done(node):\n'
            '    seen["frozen"] = gc.get_freeze_count()\n'
            '    return True\n'
            'code = run_node(lambda: rclpy.create_node("freeze_probe"), [], done=done)\n'
            'print(code, seen["frozen"])\n')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120,
                          env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr
    code, frozen = proc.stdout.split()[-2:]
    assert code == '0' and int(frozen) > 10_000, proc.stdout
