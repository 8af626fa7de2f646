"""``tcsc_stc_controller``: the Chapter 5 bilinear self-tuning controller as a node.

Parameters map one to one onto ``tcsc_control.stc.self_tuning.STCConfig`` (see its docstring):
``signals`` (e.g. ['speed:0'], ['extra:It_pu'], ['rel_angle:0', 'rel_angle:1', 'rel_angle:2']),
``order``, ``controller`` (one_step | two_step | two_step_newton | ngpc | minmax), ``horizon``,
``rho1``, ``q0``, ``form`` (potter | covariance), ``compensation``, ``deadzone_eps`` (0 = off),
``lambda_normal``, ``lambda_fault`` (0 = no fault schedule), ``theta0``, ``param_bounds``
(strings 'name:low:high', e.g. 'b1:0.1:2'), ``prefilter`` ([T1, T2] of the lead-lag (5.77)),
``yref``, ``measurement_delay``, ``computation_delay``, ``adapt``. Array parameters left unset
keep STCConfig's defaults. Armature-current feedback ('extra:It_pu...') subscribes to
``grid/armature_currents``.
"""
from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

from tcsc_ros.runtime import NodeConfigError, run_node
from tcsc_control.nodes.controller_node import ControllerNode
from tcsc_sim.nodes.grid_params import float_param, int_param


class STCControllerNode(ControllerNode):
    policies = ('stc',)
    default_policy = 'stc'

    def __init__(self, node_name: str = 'tcsc_stc_controller', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)

    def declare_controller_parameters(self) -> None:
        d = ParameterDescriptor
        self.declare_parameter('signals', ['speed:0'], d(description="output signals, e.g. 'speed:0', 'extra:It_pu'"))
        self.declare_parameter('order', 2, int_param('bilinear ARX model order n', 1, 10))
        self.declare_parameter('controller', 'one_step', d(description='one_step | two_step | two_step_newton | ngpc | minmax'))
        self.declare_parameter('horizon', 1, int_param('N of the N-step bilinear GPC', 1, 50))
        self.declare_parameter('rho1', 0.1, float_param('control weight ρ1 (> 0)', 1e-9, 1e9))
        self.declare_parameter('q0', 1.0, float_param('initial covariance scale (Q or P = q0·I)', 1e-12, 1e12))
        self.declare_parameter('form', 'potter', d(description='potter | covariance'))
        self.declare_parameter('compensation', 1.0, float_param('compensation factor ζ (5.36)', 1e-6, 1e6))
        self.declare_parameter('deadzone_eps', 1e-4, float_param('estimation deadzone ε (0 = off)', 0.0, 1e6))
        self.declare_parameter('lambda_normal', 1.0, float_param('forgetting factor outside faults', 0.5, 1.0))
        self.declare_parameter('lambda_fault', 0.0, float_param('forgetting during a fault (0 = same)', 0.0, 1.0))
        self.declare_parameter('theta0', Parameter.Type.DOUBLE_ARRAY, d(description='initial parameters'))
        self.declare_parameter('param_bounds', Parameter.Type.STRING_ARRAY,
                               d(description="parameter bounds 'name:low:high'"))
        self.declare_parameter('prefilter', Parameter.Type.DOUBLE_ARRAY, d(description='lead-lag [T1, T2] (s)'))
        self.declare_parameter('yref', Parameter.Type.DOUBLE_ARRAY, d(description='output references'))
        self.declare_parameter('measurement_delay', 0, int_param('extra samples of measurement delay', 0, 1))
        self.declare_parameter('computation_delay', 0, int_param('extra samples of computation delay', 0, 1))
        self.declare_parameter('adapt', True, d(description='False: fixed model theta0'))

    def _build_controller(self):
        controller = super()._build_controller()
        # A signal that names a machine or key the plant does not have would be rejected at every
        # sample (u = 0 forever): refuse it at start-up instead.
        import math

        from tcsc_control.stc.self_tuning import read_signal

        probe = self.plant.probe_sample()
        for spec in self.get_parameter('signals').value:
            kind, _, arg = str(spec).partition(':')
            if kind == 'extra' and not arg.startswith('It_pu'):
                continue  # not measured over ROS: measurement_parts() says so
            if not math.isfinite(read_signal(probe, str(spec))):
                raise NodeConfigError(f'signal {spec!r} does not exist in case '
                                      f'{self.get_parameter("case").value!r} (machines '
                                      f'{list(self.plant.machine_ids)}; speed:i and rel_angle:j are 0-based)')
        return controller

    def measurement_parts(self) -> tuple[str, ...]:
        """The topics the configured output signals come from."""
        parts = []
        for spec in self.get_parameter('signals').value:
            kind, _, arg = str(spec).partition(':')
            part = {'speed': 'speeds', 'rel_angle': 'angles'}.get(kind)
            if kind == 'extra' and arg.startswith('It_pu'):
                part = 'currents'
            if part is None:
                raise NodeConfigError(f"signal {spec!r} is not measured over ROS; use 'speed:i', "
                                      f"'rel_angle:j' or 'extra:It_pu[_i]' (armature current)")
            if part not in parts:
                parts.append(part)
        if not parts:
            raise NodeConfigError('parameter signals must name at least one output signal')
        return tuple(parts)

    def controller_params(self) -> dict[str, Any]:
        def g(name: str):
            try:
                return self.get_parameter(name).value
            except ParameterUninitializedException:  # array parameters left unset
                return None

        out: dict[str, Any] = {
            'signals': list(g('signals')), 'order': g('order'), 'controller': g('controller'),
            'horizon': g('horizon'), 'rho1': g('rho1'), 'q0': g('q0'), 'form': g('form'),
            'compensation': g('compensation'), 'lambda_normal': g('lambda_normal'),
            'deadzone_eps': g('deadzone_eps') or None, 'lambda_fault': g('lambda_fault') or None,
            'measurement_delay': g('measurement_delay'), 'computation_delay': g('computation_delay'),
            'adapt': g('adapt'),
        }
        for name in ('theta0', 'yref'):
            if g(name) is not None:
                out[name] = [float(x) for x in g(name)]
        if g('prefilter') is not None:
            pf = [float(x) for x in g('prefilter')]
            if len(pf) != 2 or min(pf) <= 0:
                raise NodeConfigError(f'prefilter must be [T1, T2] with positive time constants, got {pf}')
            out['prefilter'] = pf
        if g('param_bounds') is not None:
            bounds = {}
            for text in g('param_bounds'):
                try:
                    name, lo, hi = text.split(':')
                    bounds[name] = (float(lo), float(hi))
                except ValueError:
                    raise NodeConfigError(f"param_bounds entries are 'name:low:high', got {text!r}") from None
            out['param_bounds'] = bounds
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(lambda: STCControllerNode(), args)


if __name__ == '__main__':
    raise SystemExit(main())
