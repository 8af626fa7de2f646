"""``tcsc_scenario``: run a closed-loop fault scenario over ROS 2 with separate node processes.

Starts the recorder (rosbag2), the controller node and the simulator node as separate processes with
their parameter files, waits for the scenario to end, stops the others with SIGINT, and writes into
``--out DIR``: the parameter files, the bag, the simulator's trajectory (JSON), the controller's
step-time statistics, a figure and ``summary.json``; prints the summary (``--json``: one object).
``--measurement pmu`` closes the loop on PMU estimates (issue 18): the simulator publishes
``grid/pmu_frames`` (``--pmu-rate``, ``--pmu-class``), the ``tcsc_state_estimator`` node turns them into
``est/grid/rotor_angles`` / ``est/grid/rotor_speeds``, and the controller's measurement topics are
remapped to those (the controller itself runs unchanged). ``--transport c37118`` carries those frames
over IEEE C37.118.2 instead of the topic (issue 19): simulator -> ``sim/pmu_frames`` ->
``tcsc_pmu_server`` -> TCP on 127.0.0.1 -> ``tcsc_pdc_client`` -> ``grid/pmu_frames`` -> estimator.
Otherwise no PMU frames are published (``--pmu-frames on`` records them anyway). ``--dynamics
full|classical`` chooses the models of a PSS/E-backed case (``tcsc_sim.case.with_dynamics``).
The controller runs on the wall clock (no /clock subscription); the simulator and the recorder
stamp with simulation time. Bad options exit with code 2 (``ScenarioUsageError``).
Network defaults: localhost discovery and a private domain id unless the user has set them.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tcsc_ros.env import apply_network_defaults
from tcsc_sim.routines import metrics
from tcsc_sim.routines.latency import latency_summary

SETTLING_BAND_RAD = np.deg2rad(1.0)
STC_POLICIES = ('stc',)


def coordinated_policies() -> tuple[str, ...]:
    """The policies the coordinated controller node runs: every controller of
    ``tcsc_control.registry`` except the SMIB designs (``smib_*``) and the STC (its own node)."""
    from tcsc_control.registry import available_controllers

    return tuple(n for n in available_controllers()
                 if not n.startswith('smib_') and n not in STC_POLICIES)


class ScenarioRunError(RuntimeError):
    """A node process failed or the scenario did not finish."""


class ScenarioUsageError(ScenarioRunError):
    """Options that do not fit together or do not fit the case (exit code 2)."""


TRANSPORTS = ('ros', 'c37118')
DYNAMICS = ('full', 'classical')


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='tcsc_scenario', description=__doc__.splitlines()[0])
    ap.add_argument('--case', default='four_machine')
    ap.add_argument('--fault-bus', type=int, default=3)
    ap.add_argument('--fault-cycles', type=float, default=3.0)
    ap.add_argument('--fault-at', type=float, default=0.0, help='fault time (s)')
    ap.add_argument('--trip-line', default='', help='line FROM-TO opened when the fault clears')
    ap.add_argument('--controller', default='coordinated',
                    help=f'policy: {", ".join(coordinated_policies() + STC_POLICIES)}')
    ap.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep')
    ap.add_argument('--duration', type=float, default=10.0, help='simulated time (s)')
    ap.add_argument('--h', type=float, default=0.0, help='control sample (s); 0 = case default')
    ap.add_argument('--out', default='out/scenario', help='output folder')
    ap.add_argument('--no-record', action='store_true', help='do not start the recorder')
    ap.add_argument('--domain-id', type=int, default=None, help='ROS_DOMAIN_ID (default: private)')
    ap.add_argument('--timeout', type=float, default=600.0, help='wall-clock limit (s)')
    ap.add_argument('--params-file', default='',
                    help='a shipped or own parameter file (sections tcsc_simulator, tcsc_coordinated_controller '
                         'or tcsc_stc_controller, tcsc_recorder); its values win over the options above')
    ap.add_argument('--json', action='store_true', help='print the summary as one JSON object')
    ap.add_argument('--measurement', choices=('ideal', 'pmu'), default='ideal',
                    help='ideal: the controller reads the simulated rotor angles; pmu: it reads the '
                         'estimates of tcsc_state_estimator from the PMU frames')
    ap.add_argument('--pmu-rate', type=float, default=0.0, metavar='FPS',
                    help='PMU reporting rate (a divisor of the control rate; 0 = one frame per control sample)')
    ap.add_argument('--pmu-class', choices=('none', 'P', 'M'), default='none',
                    help='PMU errors within the C37.118.1 class limits (seeded, --pmu-seed)')
    ap.add_argument('--pmu-seed', type=int, default=0, help='seed of the PMU error draws')
    ap.add_argument('--transport', choices=TRANSPORTS, default='ros',
                    help='how the PMU frames reach the estimator (--measurement pmu): ros = the '
                         'grid/pmu_frames topic; c37118 = tcsc_pmu_server -> IEEE C37.118.2 over TCP on '
                         '127.0.0.1 -> tcsc_pdc_client')
    ap.add_argument('--c37118-port', type=int, default=0, metavar='PORT',
                    help='--transport c37118: the TCP port of tcsc_pmu_server (0 = a free one)')
    ap.add_argument('--dynamics', choices=DYNAMICS, default=None,
                    help='a PSS/E-backed case (kundur_two_area, ieee39, a YAML with psse:): the DYR '
                         'standard models (full) or the classical reduction; default: the case\'s own')
    ap.add_argument('--pmu-frames', choices=('auto', 'on', 'off'), default='auto',
                    help='publish grid/pmu_frames: auto (default) = only when the run consumes them '
                         '(--measurement pmu); on = also in an ideal-measurement run (recorded in the bag)')
    ap.add_argument('--auth-key-file', default='',
                    help='pre-shared key file (owner-only, see msg_defs.auth): every node tags what it '
                         'publishes and verifies what it consumes, with a fresh nonce for this run')
    ap.add_argument('--on-intrusion', choices=('alarm', 'nominal', 'hold'), default='nominal',
                    help='what the simulator and the controller do while an unlisted publisher or a '
                         'conflict is present (default nominal: u = 0)')
    ap.add_argument('--keystore', default='',
                    help='SROS2 keystore (tcsc_keystore create): run every node in its enclave with '
                         'ROS_SECURITY_ENABLE=true, ROS_SECURITY_STRATEGY=Enforce (needs a ROS 2 '
                         'installation whose DDS has the security plugins)')
    return ap


_SIM_OPTIONS = {'case': 'case', 'fault_bus': 'fault_bus', 'fault_cycles': 'fault_cycles', 'fault_at_s': 'fault_at',
                'trip_line': 'trip_line', 'duration_s': 'duration', 'mode': 'mode', 'h_s': 'h'}


def apply_params_file(args: argparse.Namespace) -> dict[str, dict]:
    """Fold a parameter file into ``args``; returns the extra per-node parameters it sets."""
    if not args.params_file:
        return {}
    path = Path(resolve_params_file(args.params_file))
    data = yaml.safe_load(path.read_text()) or {}
    extra: dict[str, dict] = {}
    for node, section in data.items():
        params = dict((section or {}).get('ros__parameters', {}))
        if node == 'tcsc_simulator':
            for key, attr in _SIM_OPTIONS.items():
                if key in params:
                    setattr(args, attr, params.pop(key))
        elif node in ('tcsc_coordinated_controller', 'tcsc_stc_controller'):
            args.controller = params.pop('policy', 'stc' if node == 'tcsc_stc_controller' else args.controller)
            for key in _SIM_OPTIONS:
                params.pop(key, None)
        elif node == 'tcsc_recorder':
            params.pop('output', None)
        extra[node] = params
    return extra


def resolve_params_file(name: str) -> str:
    """A path, or the name of a parameter file shipped with the package (e.g. ch4_gen3_3c_coordinated)."""
    if os.path.isfile(name):
        return name
    from importlib.resources import files

    shipped = files('tcsc_control').joinpath('params', name if name.endswith('.yaml') else name + '.yaml')
    if shipped.is_file():
        return str(shipped)
    raise ScenarioUsageError(f'parameter file {name!r} is neither a file nor a shipped parameter set '
                           f'(see tcsc_control/params/)')


def private_domain_id(seed: int | None = None) -> int:
    """A domain id in 1..101 (the ids whose DDS ports stay below Linux's ephemeral range),
    avoiding the package default 42 and the test suite's 87."""
    d = 1 + (os.getpid() if seed is None else seed) % 100
    return d + 1 if d in (42, 87) else d


def _node_params(args: argparse.Namespace, out: Path) -> tuple[dict, dict, dict]:
    common = {'case': args.case, 'fault_bus': args.fault_bus, 'fault_cycles': float(args.fault_cycles),
              'fault_at_s': float(args.fault_at), 'trip_line': args.trip_line,
              'duration_s': float(args.duration), 'h_s': float(args.h)}
    # Only what the run consumes goes on the wire (issue 21): PMU frames cost the simulator about
    # a third of its time per sample and the recorder one more message, so an ideal-measurement run
    # publishes none unless asked (--pmu-frames on).
    pmu = getattr(args, 'pmu_frames', 'auto')
    frames = pmu if pmu != 'auto' else ('on' if getattr(args, 'measurement', 'ideal') == 'pmu' else 'off')
    # The simulator starts once its controller listens (the nodes start together: one that joins a
    # running participant is discovered about 3 s later here). Its own start_timeout_s (10 s)
    # would start the run without a controller whose kernels compile on a cold numba cache
    # (about 20 s once): the runner watches its processes, so it can wait longer.
    sim = dict(common, mode=args.mode, trajectory_out=str(out / 'trajectory.json'), pmu_frames=frames,
               start_timeout_s=float(min(120.0, args.timeout)))
    # The controller runs on the wall clock: its node clock only stamps /diagnostics (the bag
    # stamps them with simulation time anyway), and a /clock subscription would wake it twice per
    # sample, the first time on the critical path just before the measurement it waits for.
    ctrl = dict(common, policy=args.controller, stats_out=str(out / 'controller_stats.json'))
    rec = {'output': str(out / 'bag'), 'overwrite': True, 'use_sim_time': True}
    return sim, ctrl, rec


def _write_params(path: Path, node: str, params: dict) -> Path:
    path.write_text(yaml.safe_dump({node: {'ros__parameters': params}}, sort_keys=True))
    return path


def _recorder_available() -> bool:
    try:
        import tcsc_control.bag.recorder_node  # noqa: F401
    except ImportError:
        return False
    return True


def _security_params(args: argparse.Namespace, ctrl_name: str) -> tuple[dict, dict]:
    """The allow-lists (the nodes this run starts), the policy and the authentication settings."""
    sim = {'allowed_publishers': [ctrl_name], 'on_intrusion': args.on_intrusion}
    ctrl = {'allowed_publishers': ['tcsc_simulator'], 'on_intrusion': args.on_intrusion}
    if args.auth_key_file:
        from msg_defs.auth import KeyFileError, load_key_file, new_nonce

        path = str(Path(args.auth_key_file).resolve())
        try:
            load_key_file(path)
        except KeyFileError as exc:
            raise ScenarioUsageError(str(exc)) from exc
        nonce = new_nonce()
        for p in (sim, ctrl):
            p.update(auth_key_file=path, auth_nonce=nonce)
    return sim, ctrl


ESTIMATOR = 'tcsc_state_estimator'
#: The controller's remapping in a PMU run: its measurement topics are the estimator's.
ESTIMATE_REMAP = ('grid/rotor_angles:=est/grid/rotor_angles', 'grid/rotor_speeds:=est/grid/rotor_speeds')


def _pmu_params(args: argparse.Namespace, out: Path, common: dict, sec_ctrl: dict,
                ctrl_name: str) -> tuple[dict, dict]:
    """(simulator additions, estimator parameters) of a --measurement pmu run."""
    if getattr(args, 'pmu_frames', 'auto') == 'off':
        raise ScenarioUsageError('--measurement pmu needs the PMU frames: not with --pmu-frames off')
    if args.controller in STC_POLICIES:
        raise ScenarioUsageError('--measurement pmu: the STC controller reads speeds and armature currents '
                               'of the detailed plant, which the PMU estimator does not provide')
    if args.keystore:
        raise ScenarioUsageError('--measurement pmu with --keystore: the runner does not yet start the '
                                 f'{ESTIMATOR} (nor the C37.118 nodes) in their keystore enclaves')
    pmu = {'pmu_rate_fps': float(args.pmu_rate), 'pmu_class': args.pmu_class, 'pmu_seed': int(args.pmu_seed)}
    sim = dict(pmu, pmu_frames='on', relay_nodes=[ESTIMATOR])
    est = dict(common, **pmu, use_sim_time=True, stats_out=str(out / 'estimator_stats.json'),
               allowed_publishers=['tcsc_simulator', ctrl_name], on_intrusion=args.on_intrusion)
    for key in ('auth_key_file', 'auth_nonce'):
        if key in sec_ctrl:
            est[key] = sec_ctrl[key]
    return sim, est


def _spawn(module: str, params_file: Path, env: dict, log: Path, enclave: str = '',
           remap: tuple[str, ...] = ()) -> subprocess.Popen:
    fh = open(log, 'w')
    extra = ['--enclave', enclave] if enclave else []
    for r in remap:
        extra += ['-r', r]
    return subprocess.Popen([sys.executable, '-m', module, '--ros-args', '--params-file', str(params_file),
                             *extra], env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen, timeout_s: float = 5.0) -> int | None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)
    return proc.returncode


def summarize(trajectory: dict, controller_stats: dict | None, bag: str | None,
              wall_time_s: float) -> dict[str, Any]:
    """The run summary from the simulator's trajectory file (and the controller's statistics)."""
    rows = trajectory['samples']
    t = np.array([r['t_s'] for r in rows])
    ang = np.array([r['rel_angles_rad'] for r in rows])
    u = np.array([r['u_pu'] for r in rows])
    h = float(trajectory['h_s'])
    counters = trajectory['counters']
    deg = np.rad2deg(ang)
    stable = counters.get('lost_synchronism_at_s') is None
    settling = metrics.settling_time(t, ang, ang[-1], SETTLING_BAND_RAD) if stable else None
    step = {'median': None, 'p99': None}
    if controller_stats and controller_stats.get('step_times_ms'):
        st = latency_summary(controller_stats['step_times_ms'])
        step = {'median': st['median'], 'p99': st['p99']}
    ctrl_counters = (controller_stats or {}).get('counters', {})
    return {
        'stable': stable,
        'lost_synchronism_at_s': counters.get('lost_synchronism_at_s'),
        'rel_angle_deg': {'min': deg.min(axis=0).tolist(), 'max': deg.max(axis=0).tolist(),
                          'final': deg[-1].tolist()},
        'peak_deviation_deg': np.rad2deg(metrics.peak_deviation(t, ang, ang[0])).tolist(),
        'settling_s': settling,
        'control_energy': metrics.control_energy(u[1:], h),
        'time_at_limit_s': metrics.time_at_limit(u[1:], trajectory['u_min'], trajectory['u_max'], h),
        'step_time_ms': step,
        'rejected': int(counters.get('rejected', 0)) + int(ctrl_counters.get('rejected', 0)),
        'missed': int(counters.get('missed', 0)),
        'intrusions': int(counters.get('intrusions', 0)) + int(ctrl_counters.get('intrusions', 0)),
        'conflicts': int(counters.get('conflicts', 0)) + int(ctrl_counters.get('conflicts', 0)),
        'on_intrusion': counters.get('on_intrusion', 'nominal'),
        'authenticated': bool(counters.get('authenticated', False)),
        'auth_rejected': int(counters.get('auth_rejected', 0)) + int(ctrl_counters.get('auth_rejected', 0)),
        'overridden': int(counters.get('overridden', 0)) + int(ctrl_counters.get('overridden', 0)),
        'first_alarm_wall_time': min([x for x in (counters.get('first_alarm_wall_time'),
                                                  ctrl_counters.get('first_alarm_wall_time'))
                                      if isinstance(x, (int, float))], default=None),
        'fallbacks': int(ctrl_counters.get('fallbacks', 0)),
        'clamped': int(counters.get('clamped', 0)),
        'watchdog_trips': int(counters.get('watchdog_trips', 0)),
        'bag': bag,
        'wall_time_s': wall_time_s,
        'loop_wall_time_s': float(counters.get('wall_time_s', wall_time_s)),
        'sim_time_s': float(t[-1]),
        'samples': int(t.size),
    }


def plot_run(trajectory: dict, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    rows = trajectory['samples']
    t = np.array([r['t_s'] for r in rows])
    ang = np.rad2deg(np.array([r['rel_angles_rad'] for r in rows]))
    w = np.array([r['speeds_pu'] for r in rows])
    u = np.array([r['u_pu'] for r in rows])
    ids = trajectory['machine_ids']
    angle_ids = trajectory.get('angle_ids', ids[1:])
    infinite_bus = len(angle_ids) == len(ids)
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for j in range(ang.shape[1]):
        axes[0].plot(t, ang[:, j], label=f'δ{angle_ids[j]}' + ('' if infinite_bus else f' − δ{ids[0]}'))
    axes[0].set_ylabel('rotor angle w.r.t. infinite bus (deg)' if infinite_bus else 'relative rotor angle (deg)')
    for j in range(w.shape[1]):
        axes[1].plot(t, w[:, j], label=f'ω{ids[j]}')
    axes[1].set_ylabel('rotor speed (p.u.)')
    for j in range(u.shape[1]):
        axes[2].step(t, u[:, j], where='post', label=f'TCSC {j + 1}')
    axes[2].set_ylabel('susceptance command u (p.u.)')
    axes[2].set_xlabel('time (s)')
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc='upper right', fontsize=8)
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def check_options(args: argparse.Namespace) -> None:
    """Options that do not fit together (ScenarioUsageError: exit code 2)."""
    if args.transport == 'c37118' and args.measurement != 'pmu':
        raise ScenarioUsageError('--transport c37118 carries the PMU frames to the state estimator: it needs '
                                 f'--measurement pmu (got --measurement {args.measurement})')
    if not 0 <= args.c37118_port <= 65535:
        raise ScenarioUsageError(f'--c37118-port must be a TCP port in 0..65535 (0 = a free one), '
                                 f'got {args.c37118_port}')


def resolve_dynamics(args: argparse.Namespace, out: Path) -> str:
    """The case the nodes load: ``args.case``, or with ``--dynamics`` a case YAML in ``out`` that
    chooses the models (``tcsc_sim.case.with_dynamics``), loaded here once so that a case without
    PSS/E data or bad DYR data is a usage error before any process starts."""
    if args.dynamics is None:
        return args.case
    from tcsc_sim.case import load_case, with_dynamics

    path = with_dynamics(args.case, args.dynamics, directory=str(out))
    try:
        load_case(path)
    except ValueError as exc:      # CaseError, PsseError, the models' data and set-point errors
        Path(path).unlink()
        raise ScenarioUsageError(f'--dynamics {args.dynamics} --case {args.case}: {exc} (--dynamics '
                                 'applies to PSS/E-backed cases: kundur_two_area, ieee39, a YAML with '
                                 'psse:)') from None
    return path


PMU_SERVER, PDC_CLIENT = 'tcsc_pmu_server', 'tcsc_pdc_client'
#: --transport c37118: the simulator publishes its frames here, for the server only (the client
#: publishes grid/pmu_frames, which the estimator reads; one topic for both would loop). Not
#: ``sim/grid/pmu_frames``: the bag holds both ends, and its reader takes any ``*/grid/pmu_frames``
#: for the contract topic (one namespace per bag).
SIM_FRAMES_TOPIC = 'sim/pmu_frames'
#: the client's marker that the stream is bound to the case (TURN_ON follows at once)
CLIENT_READY = re.compile(r'configuration accepted')


def free_port(host: str = '127.0.0.1') -> int:
    """A TCP port nothing listens on now (the kernel's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _c37118_params(args: argparse.Namespace, out: Path, est: dict, port: int) -> tuple[dict, dict]:
    """(tcsc_pmu_server, tcsc_pdc_client) parameters: the estimator's grid and PMU parameters
    (one stream layout on both ends), the server on 127.0.0.1:``port`` reading the simulator's
    frames, the client publishing grid/pmu_frames with the run's tags."""
    keep = set(_SIM_OPTIONS) | {'pmu_rate_fps', 'pmu_class', 'pmu_seed', 'pmu_placement', 'pmu_drop'}
    stream = {k: v for k, v in est.items() if k in keep}
    server = dict(stream, frames_topic=SIM_FRAMES_TOPIC, bind_address='127.0.0.1', port=port,
                  allowed_publishers=['tcsc_simulator'], on_intrusion=args.on_intrusion,
                  stats_out=str(out / 'pmu_server_stats.json'))
    # the session opens before the simulator has started (up to its start_timeout_s and more on a
    # loaded machine): no reconnect for a quiet stream before sample 0
    client = dict(stream, host='127.0.0.1', port=port, backoff_initial_s=0.05, backoff_max_s=0.5,
                  data_timeout_s=60.0, stats_out=str(out / 'pdc_client_stats.json'))
    for key in ('auth_key_file', 'auth_nonce'):
        if key in est:
            server[key] = client[key] = est[key]
    return server, client


@dataclass
class NodeSpec:
    """One node process of the run: its node name, module, parameters, remappings and enclave."""

    name: str
    module: str
    params: dict
    remap: tuple[str, ...] = ()
    enclave: str = ''


def plan_nodes(args: argparse.Namespace, out: Path) -> dict[str, NodeSpec]:
    """The node processes of the run, by role (recorder, estimator, pmu_server, pdc_client,
    controller, simulator), in start order; no process is started."""
    from msg_defs import PMU_FRAMES

    check_options(args)
    extra = apply_params_file(args)
    node_case = resolve_dynamics(args, out)
    sim_p, ctrl_p, rec_p = _node_params(args, out)
    ctrl_p['case'] = sim_p['case'] = node_case
    sim_p.update(extra.get('tcsc_simulator', {}))
    ctrl_p.update(extra.get('tcsc_stc_controller' if args.controller in STC_POLICIES
                            else 'tcsc_coordinated_controller', {}))
    rec_p.update(extra.get('tcsc_recorder', {}))
    ctrl_module = ('tcsc_control.nodes.stc_node' if args.controller in STC_POLICIES
                   else 'tcsc_control.nodes.coordinated_node')
    ctrl_name = 'tcsc_stc_controller' if args.controller in STC_POLICIES else 'tcsc_coordinated_controller'
    sec_sim, sec_ctrl = _security_params(args, ctrl_name)
    sim_p.update(sec_sim)
    ctrl_p.update(sec_ctrl)
    pmu = args.measurement == 'pmu'
    c37118 = args.transport == 'c37118'
    enclave = {'recorder': '', 'controller': '', 'simulator': ''}
    if args.keystore:
        from tcsc_ros.keystore import ENCLAVE_ROOT
        enclave = {'recorder': f'{ENCLAVE_ROOT}/tcsc_recorder', 'controller': f'{ENCLAVE_ROOT}/{ctrl_name}',
                   'simulator': f'{ENCLAVE_ROOT}/tcsc_simulator'}
    record = not args.no_record and _recorder_available()
    # The simulator publishes sample 0 only when the controller and the recorder have matched.
    if record:  # (with any nodes a --params-file names)
        sim_p['wait_for_nodes'] = sorted({n for n in sim_p.get('wait_for_nodes', []) if n} | {'tcsc_recorder'})
    plan: dict[str, NodeSpec] = {}
    if record:
        if c37118 and not (rec_p.get('topics') or rec_p.get('regex')):
            # the default selection and the simulator's end of the hop: the simulator's start
            # condition wants the recorder on every topic it publishes
            from msg_defs.contract import CLOCK_TOPIC, DIAGNOSTICS_TOPIC, TOPICS
            rec_p['topics'] = [*TOPICS, CLOCK_TOPIC, DIAGNOSTICS_TOPIC, SIM_FRAMES_TOPIC]
        plan['recorder'] = NodeSpec('tcsc_recorder', 'tcsc_control.bag.recorder_node', rec_p,
                                    enclave=enclave['recorder'])
    sim_remap: tuple[str, ...] = ()
    if pmu:
        common = {k: v for k, v in ctrl_p.items() if k in _SIM_OPTIONS and k != 'mode'}
        sim_pmu, est_p = _pmu_params(args, out, common, sec_ctrl, ctrl_name)
        sim_p.update(sim_pmu)
        est_p.update(extra.get(ESTIMATOR, {}))
        ctrl_p['allowed_publishers'] = sorted(set(ctrl_p['allowed_publishers']) | {ESTIMATOR})
        if c37118:
            server_p, client_p = _c37118_params(args, out, est_p, args.c37118_port or free_port())
            server_p.update(extra.get(PMU_SERVER, {}))
            client_p.update(extra.get(PDC_CLIENT, {}))
            est_p['allowed_publishers'] = sorted(set(est_p['allowed_publishers']) | {PDC_CLIENT})
            # the client's frames, like the simulator's, go out only to a matched audience
            client_p.setdefault('wait_for_nodes', sorted({ESTIMATOR} | ({'tcsc_recorder'} if record else set())))
            sim_p['relay_nodes'] = sorted(set(sim_p['relay_nodes']) | {PMU_SERVER})
            sim_remap = (f'{PMU_FRAMES.name}:={SIM_FRAMES_TOPIC}',)
            plan['pmu_server'] = NodeSpec(PMU_SERVER, 'tcsc_control.nodes.pmu_server_node', server_p)
            plan['pdc_client'] = NodeSpec(PDC_CLIENT, 'tcsc_control.nodes.pdc_client_node', client_p)
        plan['estimator'] = NodeSpec(ESTIMATOR, 'tcsc_control.nodes.estimator_node', est_p)
    plan['controller'] = NodeSpec(ctrl_name, ctrl_module, ctrl_p, ESTIMATE_REMAP if pmu else (),
                                  enclave['controller'])
    plan['simulator'] = NodeSpec('tcsc_simulator', 'tcsc_sim.nodes.simulator_node', sim_p, sim_remap,
                                 enclave['simulator'])
    return plan


def _wait_for_log(log: Path, pattern: re.Pattern, procs: dict[str, subprocess.Popen], out: Path,
                  timeout_s: float) -> None:
    """Wait until ``log`` has a line matching ``pattern`` (ScenarioRunError if a process exits or
    ``timeout_s`` passes first)."""
    deadline = time.monotonic() + timeout_s
    while not (log.exists() and pattern.search(log.read_text(errors='replace'))):
        for name, proc in procs.items():
            if proc.poll() is not None:
                raise exited_early(name, proc.returncode, out)
        if time.monotonic() > deadline:
            raise ScenarioRunError(f'no {pattern.pattern!r} in {log} within {timeout_s:g} s')
        time.sleep(0.05)


def exited_early(role: str, code: int, out: Path) -> ScenarioRunError:
    """The error of a node process that ended before the run did: code 2 (the node refused its
    parameters, tcsc_ros.runtime.run_node) is a usage error, with the node's message."""
    log = out / f'{role}.log'
    if code == 2:
        lines = log.read_text(errors='replace').strip().splitlines() if log.exists() else []
        return ScenarioUsageError(f'{role}: {lines[-1] if lines else "parameters refused"} (see {log})')
    return ScenarioRunError(f'{role} exited early with code {code}; see {log}')


#: the order in which the processes are stopped: the relays' client before their server (no
#: reconnect counted), the simulator last
STOP_ORDER = ('controller', 'estimator', 'pdc_client', 'pmu_server', 'recorder', 'simulator')


def run(args: argparse.Namespace) -> dict[str, Any]:
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    for stale in ('trajectory.json', 'controller_stats.json', 'estimator_stats.json', 'summary.json',
                  'pmu_server_stats.json', 'pdc_client_stats.json'):
        (out / stale).unlink(missing_ok=True)
    env = dict(os.environ)
    if args.domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(args.domain_id)
    apply_network_defaults(domain_id=private_domain_id(), env=env)
    plan = plan_nodes(args, out)
    if args.keystore:
        env.update(ROS_SECURITY_KEYSTORE=str(Path(args.keystore).resolve()), ROS_SECURITY_ENABLE='true',
                   ROS_SECURITY_STRATEGY='Enforce')
    procs: dict[str, subprocess.Popen] = {}

    def spawn(role: str) -> None:
        spec = plan[role]
        procs[role] = _spawn(spec.module, _write_params(out / f'{role}.yaml', spec.name, spec.params),
                             env, out / f'{role}.log', spec.enclave, spec.remap)

    t0 = time.monotonic()
    try:
        for role in plan:
            if role == 'simulator':
                continue
            spawn(role)
        if 'pdc_client' in procs:   # the TCP session streams before sample 0 is published
            _wait_for_log(out / 'pdc_client.log', CLIENT_READY, procs, out, min(60.0, args.timeout))
        spawn('simulator')
        deadline = t0 + args.timeout
        while procs['simulator'].poll() is None:
            for name in STOP_ORDER[:-1]:
                if name in procs and procs[name].poll() is not None:
                    raise exited_early(name, procs[name].returncode, out)
            if time.monotonic() > deadline:
                raise ScenarioRunError(f'scenario did not finish within {args.timeout} s')
            time.sleep(0.05)
        if procs['simulator'].returncode != 0:
            raise exited_early('simulator', procs['simulator'].returncode, out)
        time.sleep(0.3)  # let the last command/diagnostics reach the recorder
    finally:
        for name in STOP_ORDER:
            if name in procs:
                _stop(procs[name])
    wall = time.monotonic() - t0
    traj_path = out / 'trajectory.json'
    if not traj_path.exists():
        raise ScenarioRunError(f'the simulator wrote no trajectory; see {out / "simulator.log"}')
    trajectory = json.loads(traj_path.read_text())
    stats_path = out / 'controller_stats.json'
    stats = json.loads(stats_path.read_text()) if stats_path.exists() else None
    record = 'recorder' in plan
    bag = str(out / 'bag') if record and (out / 'bag').exists() else None
    summary = summarize(trajectory, stats, bag, wall)
    summary.update({'case': args.case, 'controller': args.controller, 'mode': args.mode,
                    'fault_bus': args.fault_bus, 'fault_cycles': args.fault_cycles,
                    'out': str(out), 'figure': str(out / 'run.png'), 'measurement': args.measurement,
                    'dynamics': args.dynamics, 'transport': args.transport})
    if args.measurement == 'pmu':
        summary['estimator'] = estimator_summary(out / 'estimator_stats.json', trajectory)
    if 'pmu_server' in plan:
        summary['c37118'] = c37118_summary(out, plan['pmu_server'].params['port'])
    plot_run(trajectory, out / 'run.png',
             f'{args.case}: {args.fault_cycles:g}-cycle fault at bus {args.fault_bus}, {args.controller}, {args.mode}')
    if bag:
        summary['bag_analysis'] = _analyze_bag(bag, out)
    (out / 'summary.json').write_text(json.dumps(summary, indent=2))
    return summary


#: The C37.118 counters the summary reports: the server's (tcsc_control.c37118.server and the
#: node's) and the client's (the node's, and PdcClient's with the prefix client_).
C37118_SERVER_KEYS = ('messages', 'served', 'rejected', 'unknown_pmus', 'withheld', 'frames_sent', 'dropped',
                      'malformed', 'accepted', 'refused', 'handshake_timeouts', 'idle_timeouts',
                      'latency_median_ms', 'latency_p99_ms', 'latency_max_ms')
C37118_CLIENT_KEYS = ('data_frames', 'published', 'off_grid', 'absent_blocks', 'duplicates', 'unpublishable',
                      'client_connects', 'client_connect_failures', 'client_malformed',
                      'client_config_refused', 'client_sessions_malformed', 'client_peer_closed')


def c37118_summary(out: Path, port: int) -> dict[str, Any]:
    """The C37.118 hop: frames sent, dropped, malformed (both ends), reconnects (sessions after the
    first), and the two nodes' counters (their ``stats_out`` files)."""
    ends = {}
    for end, keys in (('server', C37118_SERVER_KEYS), ('client', C37118_CLIENT_KEYS)):
        path = out / f'{"pmu_server" if end == "server" else "pdc_client"}_stats.json'
        if not path.exists():
            return {'port': port, 'error': f'the {end} node wrote no statistics ({path.name}); see its log'}
        c = json.loads(path.read_text()).get('counters', {})
        ends[end] = {k: c.get(k, 0) for k in keys}
    server, client = ends['server'], ends['client']
    return {'port': port, 'frames_sent': server['frames_sent'], 'frames_published': client['published'],
            'dropped': server['dropped'], 'malformed': server['malformed'] + client['client_malformed'],
            'reconnects': max(client['client_connects'] - 1, 0), **ends}


#: The estimator counters the summary reports (tcsc_control.estimation.session, RotorAngleEstimator).
ESTIMATOR_KEYS = ('messages', 'published', 'rejected', 'no_estimate', 'duplicates', 'out_of_order',
                  'missed_instants', 'restarts', 'withheld', 'auth_rejected', 'intrusions', 'rate_fps', 'pmus',
                  'est_frames', 'est_accepted', 'est_invalid', 'est_non_finite', 'est_missing', 'est_unknown',
                  'est_degraded_estimates', 'est_residual', 'est_methods',
                  'est_error_samples', 'est_error_rms_deg', 'est_error_max_deg', 'step_median_ms', 'step_p99_ms')


def estimator_summary(path: Path, trajectory: dict) -> dict[str, Any]:
    """The estimator's counters and its error against the simulator's truth (the estimator's own
    figures, from the rotor angles it heard; ``error_*_deg`` recomputed here from nothing else)."""
    if not path.exists():
        return {'error': f'the estimator wrote no statistics ({path.name}); see estimator.log'}
    c = json.loads(path.read_text()).get('counters', {})
    out = {k: c.get(k) for k in ESTIMATOR_KEYS if k in c}
    counters = trajectory.get('counters', {})
    out['pmu_class'] = counters.get('pmu_class')
    out['pmu_frame_sets'] = counters.get('pmu_frame_sets')
    return out


def _analyze_bag(bag: str, out: Path) -> dict[str, Any] | str:
    try:
        from tcsc_control.bag import analyze
    except ImportError as exc:
        return f'bag analysis unavailable: {exc}'
    try:
        return analyze.analyze_bags([bag], plot_dir=str(out / 'bag_plots'))
    except Exception as exc:  # noqa: BLE001 — the run's own summary stays valid
        return f'bag analysis failed: {type(exc).__name__}: {exc}'


def format_summary(s: dict[str, Any]) -> str:
    step = s['step_time_ms']
    def fmt(v):
        return ('n/a' if v is None else f'{v:.3f}')
    lines = [
        f"case {s['case']}, {s['fault_cycles']:g}-cycle fault at bus {s['fault_bus']}, "
        f"controller {s['controller']}, {s['mode']}"
        + (f", {s['dynamics']} dynamics" if s.get('dynamics') else '')
        + (f", PMU frames over {s['transport']}" if s.get('measurement') == 'pmu' else ''),
        f"  stable: {s['stable']}" + ('' if s['stable'] else f" (lost synchronism at {s['lost_synchronism_at_s']:.3f} s)"),
        '  relative rotor angles (deg): max ' + ', '.join(f'{v:.1f}' for v in s['rel_angle_deg']['max'])
        + '; min ' + ', '.join(f'{v:.1f}' for v in s['rel_angle_deg']['min'])
        + '; final ' + ', '.join(f'{v:.1f}' for v in s['rel_angle_deg']['final']),
        '  first-swing peak deviation (deg): ' + ', '.join(f'{v:.1f}' for v in s['peak_deviation_deg']),
        f"  settling time (±1°): {fmt(s['settling_s'])} s; control energy Σu²h: {s['control_energy']:.4f}; "
        f"time at a limit: {s['time_at_limit_s']:.3f} s",
        f"  controller step time: median {fmt(step['median'])} ms, p99 {fmt(step['p99'])} ms",
        f"  messages rejected {s['rejected']}, commands missed {s['missed']}, fallbacks {s['fallbacks']}, "
        f"watchdog trips {s['watchdog_trips']}",
        f"  security: intrusions {s['intrusions']}, conflicts {s['conflicts']}, on_intrusion {s['on_intrusion']}"
        f" (commands overridden {s['overridden']}), authenticated {s['authenticated']}"
        f" (unauthenticated/replayed rejected {s['auth_rejected']})",
        f"  {s['samples']} samples, {s['sim_time_s']:.2f} s simulated: closed loop {s['loop_wall_time_s']:.2f} s wall "
        f"({s['sim_time_s'] / max(s['loop_wall_time_s'], 1e-9):.1f}× real time), "
        f"{s['wall_time_s']:.2f} s with process start-up",
        f"  outputs: {s['out']} (figure run.png, summary.json" + (', bag' if s['bag'] else '') + ')',
    ]
    est = s.get('estimator')
    if isinstance(est, dict) and 'published' in est:
        lines.insert(-1, f"  PMU estimates ({est.get('pmus')}, {est.get('rate_fps', 0):g} fps, class "
                     f"{est.get('pmu_class')}): {est['published']} published, {est.get('rejected', 0)} messages "
                     f"rejected, {est.get('no_estimate', 0)} without an estimate, "
                     f"{est.get('est_degraded_estimates', 0)} degraded; error against the simulator: RMS "
                     f"{est.get('est_error_rms_deg', float('nan')):.3g}°, max {est.get('est_error_max_deg', float('nan')):.3g}°")
    elif est:
        lines.insert(-1, f"  estimator: {est}")
    hop = s.get('c37118')
    if isinstance(hop, dict) and 'frames_sent' in hop:
        lines.insert(-1, f"  C37.118.2 on 127.0.0.1:{hop['port']}: {hop['frames_sent']} frames sent, "
                     f"{hop['frames_published']} published by the PDC client; dropped {hop['dropped']}, "
                     f"malformed {hop['malformed']}, reconnects {hop['reconnects']}")
    elif hop:
        lines.insert(-1, f'  C37.118.2: {hop}')
    bag = s.get('bag_analysis')
    if isinstance(bag, dict) and bag.get('runs'):
        modes = bag['runs'][0].get('modes') or []
        lines.insert(-1, '  from the bag: stable ' + str(bag['runs'][0].get('stable')) + '; post-fault modes '
                     + (', '.join(f"{m['freq_hz']:.2f} Hz ζ={m['damping_ratio']:.3f}" for m in modes[:3]) or 'none')
                     + (f" (fit residual {modes[0]['residual']:.3f})" if modes else ''))
        v = bag['runs'][0].get('tcsc_bus_voltage') or {}
        if v:
            lines.insert(-1, f"  TCSC-bus voltages after clearing: {v['min_after_clearing_pu']:.3f} … "
                         f"{v['max_after_clearing_pu']:.3f} p.u."
                         + ('  OUTSIDE [0.8, 1.2]' if v['outside_band'] else ' (within [0.8, 1.2])'))
    elif bag:
        lines.insert(-1, f'  bag analysis: {bag}')
    return '\n'.join(lines)


def _terminate(signum, frame) -> None:
    raise KeyboardInterrupt  # unwinds run(): its finally stops the node processes


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        summary = run(args)
    except KeyboardInterrupt:
        print('interrupted: node processes stopped', file=sys.stderr)
        return 130
    except ScenarioUsageError as exc:
        print(f'tcsc_scenario: error: {exc}', file=sys.stderr)
        return 2
    except ScenarioRunError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 1
    print(json.dumps(summary) if args.json else format_summary(summary))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
