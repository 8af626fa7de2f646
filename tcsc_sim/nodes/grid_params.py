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
