"""``tcsc_coordinated_controller``: the Chapter 4 controllers (coordinated NMPC+LQR, NMPC, LQR) as a node.

Parameters (besides those of ControllerNode): ``policy`` (coordinated | nmpc | lqr |
coordinated-switch | coordinated-lyapunov | coordinated-reference | none), ``horizon``, ``max_iter``, ``rho``, ``v``, ``w``, ``minimizer_mode``
(clip: unconstrained minimization then clipping, the dissertation's runs; constrained: active-set
projection), ``horizon_policy`` (fixed | shrinking).
"""
from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

from tcsc_ros.runtime import NodeConfigError, check_choice, run_node
from tcsc_control.nodes.controller_node import ControllerNode
from tcsc_sim.nodes.grid_params import int_param

# Which node parameters each policy's factory takes.
POLICY_PARAMS: dict[str, tuple[str, ...]] = {
    'coordinated': ('horizon', 'max_iter', 'rho', 'v', 'w', 'minimizer_mode', 'horizon_policy'),
    'coordinated-switch': ('horizon', 'max_iter', 'rho', 'v', 'w', 'minimizer_mode', 'horizon_policy'),
    'coordinated-lyapunov': ('horizon', 'max_iter', 'rho', 'v', 'w', 'minimizer_mode', 'horizon_policy'),
    'coordinated-reference': ('horizon', 'max_iter', 'rho', 'v', 'w', 'minimizer_mode', 'horizon_policy'),
    'nmpc': ('horizon', 'max_iter', 'rho', 'v', 'w', 'minimizer_mode', 'horizon_policy'),
    'lqr': ('rho', 'v', 'w'),
    'none': (),
}


class CoordinatedControllerNode(ControllerNode):
    policies = tuple(POLICY_PARAMS)
    default_policy = 'coordinated'

    def __init__(self, node_name: str = 'tcsc_coordinated_controller', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)

    def measurement_parts(self) -> tuple[str, ...]:
        # Algorithm 4.3/4.4 and the LQR use the measured relative rotor angles only (Section 4.10:
        # "measurements: δ2, δ3, δ4"); the TCSC bus phasors are predicted by the design model.
        return ('angles',)

    def declare_controller_parameters(self) -> None:
        self.declare_parameter('horizon', 4, int_param('prediction horizon (samples)', 1, 64))
        self.declare_parameter('max_iter', 10, int_param('complementary-DFP iterations per sample', 1, 1000))
        # rho, v, w: unset = the controller's default for the case (the dissertation's weights on
        # the four-machine case, per-machine / per-TCSC defaults on other grids)
        self.declare_parameter('rho', Parameter.Type.DOUBLE,
                               ParameterDescriptor(description='control weight ρ (> 0); unset: the case default'))
        self.declare_parameter('v', Parameter.Type.DOUBLE_ARRAY,
                               ParameterDescriptor(description='angle weights v_i (> 0), one per non-reference '
                                                               'machine; unset: the case default'))
        self.declare_parameter('w', Parameter.Type.DOUBLE_ARRAY,
                               ParameterDescriptor(description='angle-rate weights w_i (> 0), one per non-reference '
                                                               'machine; unset: the case default'))
        self.declare_parameter('minimizer_mode', 'clip',
                               ParameterDescriptor(description='clip | constrained'))
        self.declare_parameter('horizon_policy', 'fixed',
                               ParameterDescriptor(description='fixed | shrinking (moving) horizon'))

    def controller_params(self) -> dict[str, Any]:
        names = POLICY_PARAMS[self.get_parameter('policy').value] if \
            self.get_parameter('policy').value in POLICY_PARAMS else ()
        out: dict[str, Any] = {}
        for name in names:
            try:
                value = self.get_parameter(name).value
            except ParameterUninitializedException:
                continue
            if name == 'rho' and not (isinstance(value, float) and 1e-9 <= value <= 1e9):
                raise NodeConfigError(f'parameter rho must be a number in [1e-09, 1e+09], got {value!r}')
            if name in ('v', 'w'):
                value = [float(x) for x in value]
                if not value or min(value) <= 0:
                    raise NodeConfigError(f'parameter {name} must be a list of positive weights, got {value}')
            if name == 'minimizer_mode':
                out['mode'] = check_choice(name, value, ('clip', 'constrained'))
                continue
            if name == 'horizon_policy':
                value = check_choice(name, value, ('fixed', 'shrinking'))
            out[name] = value
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: CoordinatedControllerNode(), args)


if __name__ == '__main__':
    raise SystemExit(main())
