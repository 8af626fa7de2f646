"""Parameters shared by the simulator and controller nodes: the case and the scenario.

Both sides declare the same names so that one parameter file configures the plant and the
controllers' design model alike (a controller needs the case and the post-fault topology).
"""
from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from tcsc_ros.runtime import NodeConfigError
from tcsc_sim.events import Scenario


def float_param(text: str, lo: float, hi: float) -> ParameterDescriptor:
    return ParameterDescriptor(description=text, floating_point_range=[
        FloatingPointRange(from_value=lo, to_value=hi, step=0.0)])


def int_param(text: str, lo: int, hi: int) -> ParameterDescriptor:
    return ParameterDescriptor(description=text, integer_range=[IntegerRange(from_value=lo, to_value=hi, step=1)])


def declare_grid_parameters(node) -> None:
    """case, h_s, duration_s, scenario_file, fault_bus, fault_cycles, fault_at_s, trip_line."""
    d = ParameterDescriptor
    node.declare_parameter('case', 'four_machine', d(description='built-in case name or YAML path'))
    node.declare_parameter('h_s', 0.0, float_param('control sample (s); 0 = the case default', 0.0, 1.0))
    node.declare_parameter('duration_s', 10.0, float_param('simulated time after the start (s)', 0.0, 1e6))
    node.declare_parameter('scenario_file', '', d(description='YAML scenario (Scenario.to_dict); '
                                                           'overrides the fault_* parameters'))
    node.declare_parameter('fault_bus', 0, int_param('bus of a three-phase fault (0 = none)', 0, 100000))
    node.declare_parameter('fault_cycles', 0.0, float_param('fault duration (cycles)', 0.0, 1e4))
    node.declare_parameter('fault_at_s', 0.0, float_param('fault time (s)', 0.0, 1e6))
    node.declare_parameter('trip_line', '', d(description='line FROM-TO opened at clearing ("" = none)'))


def simulator_from_parameters(node):
    """The Simulator the node's grid parameters describe (NodeConfigError on a bad case/scenario)."""
    from tcsc_sim.simulator import make_simulator

    p = node.get_parameter
    try:
        scenario = Scenario.from_options(
            scenario_file=p('scenario_file').value, fault_bus=p('fault_bus').value,
            fault_cycles=p('fault_cycles').value, fault_at_s=p('fault_at_s').value,
            trip_line=p('trip_line').value, duration_s=p('duration_s').value)
        h = p('h_s').value
        return make_simulator(p('case').value, scenario, **({'h_s': h} if h > 0 else {}))
    except (ValueError, OSError) as exc:  # CaseError, ScenarioError are ValueErrors
        raise NodeConfigError(str(exc)) from exc


def plant_from_parameters(node):
    """The tcsc_sim.plant.PlantDescription of the plant the node's grid parameters describe.

    The plant is built once because its constructor is what checks the scenario against the case
    (the same refusal as the simulator node's: NodeConfigError); only the description is kept.
    """
    from tcsc_sim.plant import PlantDescription

    return PlantDescription.from_simulator(simulator_from_parameters(node))


def declare_pmu_parameters(node) -> None:
    """pmu_placement, pmu_drop, pmu_rate_fps, pmu_class, pmu_seed (simulator and state estimator
    declare the same names, so that one parameter file configures both ends of grid/pmu_frames)."""
    d = ParameterDescriptor
    node.declare_parameter('pmu_placement', '', d(
        description="'' or default (the case's pmus: rows, else generator terminals + TCSC buses) | terminals | tcsc | a YAML/JSON "
                    "file or text {'pmus': [{bus, branches: ['F-T[:CKT]'], generators: [i]}]}"))
    node.declare_parameter('pmu_drop', [''], d(description='names of PMUs left out of the placement'))
    node.declare_parameter('pmu_rate_fps', 0.0, float_param(
        'PMU reporting rate (frames/s; a divisor of the control rate); 0 = one frame per control sample',
        0.0, 1e4))
    node.declare_parameter('pmu_class', 'none', d(description='PMU errors: none | P | M (C37.118.1 limits)'))
    node.declare_parameter('pmu_seed', 0, int_param('seed of the PMU error draws', 0, 2**31 - 1))


def pmu_options_from_parameters(node, case) -> dict:
    """{placement, rate_fps, pmu_class, seed} from the node's PMU parameters (NodeConfigError)."""
    from tcsc_sim.measurement.pmu import PMU_CLASSES
    from tcsc_sim.measurement.stream import placement_from_options

    p = node.get_parameter
    cls = p('pmu_class').value
    if cls not in PMU_CLASSES:
        raise NodeConfigError(f'pmu_class must be one of {PMU_CLASSES}, got {cls!r}')
    try:
        placement = placement_from_options(case, p('pmu_placement').value, list(p('pmu_drop').value))
    except ValueError as exc:
        raise NodeConfigError(str(exc)) from exc
    rate = float(p('pmu_rate_fps').value)
    return {'placement': placement, 'rate_fps': rate or None, 'pmu_class': cls,
            'seed': int(p('pmu_seed').value)}


def declare_simulator_parameters(node) -> None:
    """The simulator node's parameters (grid, protocol, outputs, PMU frames; security separately)."""
    d = ParameterDescriptor
    declare_grid_parameters(node)
    node.declare_parameter('mode', 'lockstep', d(description='lockstep | realtime'))
    node.declare_parameter('command_timeout_s', 2.0,
                           float_param('lockstep: wall time to wait for a command', 0.001, 60.0))
    node.declare_parameter('watchdog_samples', 30,
                           int_param('samples without a valid command before nominal compensation', 1, 10**9))
    node.declare_parameter('realtime_factor', 1.0, float_param('realtime: simulated/wall speed', 0.01, 100.0))
    node.declare_parameter('start_timeout_s', 10.0,
                           float_param('wait this long (wall) for a command publisher before starting', 0.0, 600.0))
    node.declare_parameter('trajectory_out', '', d(description='write the run (JSON) here at the end'))
    node.declare_parameter('wait_for_nodes', [''], d(
        description='names of nodes (e.g. the recorder) that must subscribe to every measurement '
                    'and event topic before sample 0 is published'))
    node.declare_parameter('conflict_hold_samples', 30, int_param(
        'samples the on_intrusion policy stays engaged after a command conflict', 1, 10**9))
    node.declare_parameter('pmu_frames', 'auto', d(
        description='publish grid/pmu_frames: auto (when the plant supports PMUs) | on | off'))
    node.declare_parameter('relay_nodes', [''], d(
        description='nodes between the simulator and the controllers (e.g. tcsc_state_estimator): '
                    'the start waits for them to listen, and for the controllers to listen to them'))
    declare_pmu_parameters(node)
