"""``tcsc_coordinated_controller``: the Chapter 4 controllers (coordinated NMPC+LQR, NMPC, LQR) as a node.

Parameters (besides those of ControllerNode): ``policy`` (coordinated | nmpc | lqr |
coordinated-switch | none), ``horizon``, ``max_iter``, ``rho``, ``v``, ``w``, ``constrained``.
"""
from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import ParameterDescriptor

from msg_defs.runtime import NodeConfigError, run_node
from tcsc_control.nodes.controller_node import ControllerNode, float_param, int_param

# Which node parameters each policy's factory takes.
POLICY_PARAMS: dict[str, tuple[str, ...]] = {
    'coordinated': ('horizon', 'max_iter', 'rho', 'v', 'w', 'constrained'),
    'coordinated-switch': ('horizon', 'max_iter', 'rho', 'v', 'w', 'constrained'),
    'nmpc': ('horizon', 'max_iter', 'rho', 'v', 'w', 'constrained'),
    'lqr': ('rho', 'v', 'w'),
    'none': (),
}


class CoordinatedControllerNode(ControllerNode):
    policies = tuple(POLICY_PARAMS)
    default_policy = 'coordinated'

    def __init__(self, node_name: str = 'tcsc_coordinated_controller', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)

    def declare_controller_parameters(self) -> None:
        self.declare_parameter('horizon', 4, int_param('prediction horizon (samples)', 1, 64))
        self.declare_parameter('max_iter', 10, int_param('complementary-DFP iterations per sample', 1, 1000))
        self.declare_parameter('rho', 0.025, float_param('control weight ρ (> 0)', 1e-9, 1e9))
        self.declare_parameter('v', [1.0, 1.0, 10.0],
                               ParameterDescriptor(description='angle weights v_i (> 0), one per non-reference machine'))
        self.declare_parameter('w', [100.0, 100.0, 100.0],
                               ParameterDescriptor(description='angle-rate weights w_i (> 0), one per non-reference machine'))
        self.declare_parameter('constrained', False,
                               ParameterDescriptor(description='bound-constrained minimization (else clip)'))

    def controller_params(self) -> dict[str, Any]:
        names = POLICY_PARAMS[self.get_parameter('policy').value] if \
            self.get_parameter('policy').value in POLICY_PARAMS else ()
        out: dict[str, Any] = {}
        for name in names:
            value = self.get_parameter(name).value
            if name in ('v', 'w'):
                value = [float(x) for x in value]
                if not value or min(value) <= 0:
                    raise NodeConfigError(f'parameter {name} must be a list of positive weights, got {value}')
            out[name] = value
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: CoordinatedControllerNode(), args)


if __name__ == '__main__':
    raise SystemExit(main())
