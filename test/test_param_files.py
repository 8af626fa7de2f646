"""Every shipped parameter file is accepted by the nodes it configures."""
from __future__ import annotations

from importlib.resources import files

import pytest
import yaml
from rclpy.parameter import Parameter

PARAM_FILES = sorted(p.name for p in files('tcsc_control').joinpath('params').iterdir() if p.name.endswith('.yaml'))

pytestmark = pytest.mark.ros


def test_param_files_are_shipped():
    assert len(PARAM_FILES) >= 12


@pytest.mark.parametrize('name', PARAM_FILES)
def test_param_file_configures_its_nodes(ros_context, name):
    from tcsc_control.nodes.coordinated_node import CoordinatedControllerNode
    from tcsc_control.nodes.stc_node import STCControllerNode
    from tcsc_sim.nodes.simulator_node import SimulatorNode

    data = yaml.safe_load(files('tcsc_control').joinpath('params', name).read_text())
    classes = {'tcsc_simulator': SimulatorNode, 'tcsc_coordinated_controller': CoordinatedControllerNode,
               'tcsc_stc_controller': STCControllerNode}
    assert 'tcsc_simulator' in data
    for node_name, section in data.items():
        if node_name not in classes:
            continue
        params = [Parameter(k, value=v) for k, v in section['ros__parameters'].items()]
        node = classes[node_name](context=ros_context, parameter_overrides=params)
        for p in params:
            assert node.get_parameter(p.name).value == p.value
        node.destroy_node()
