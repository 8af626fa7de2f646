"""Controller registry: one name -> factory(sim, **params) table used by studies and ROS nodes.

Each entry is 'module:callable'; the callable is imported lazily and called as factory(sim, **params)
(``sim`` describes the plant it will drive: a Simulator, or a tcsc_sim.plant.PlantDescription when
the plant runs elsewhere; factories read only ``case``, ``scenario``, ``h_s``, ``n_tcsc``,
``u_min``, ``u_max`` and ``machine_ids``). Keep CONTROLLERS a flat dict literal,
one entry per line.
"""
from __future__ import annotations

import importlib
from typing import Any

import numpy as np

from tcsc_control.interface import ControllerConfigError

CONTROLLERS = {
    'none': 'tcsc_control.registry:NoControl',
    'smib_gpc': 'tcsc_control.smib.factory:make_gpc',
    'smib_dfl': 'tcsc_control.smib.factory:make_dfl',
    'smib_lqr': 'tcsc_control.smib.factory:make_lqr',
    'lyapunov_damping': 'tcsc_control.lyapunov:LyapunovDamping',
    'lqr': 'tcsc_control.multimachine.coordinated:make_lqr',
    'nmpc': 'tcsc_control.multimachine.coordinated:make_nmpc',
    'coordinated': 'tcsc_control.multimachine.coordinated:make_coordinated',
    'coordinated-switch': 'tcsc_control.multimachine.coordinated:make_coordinated_switch',
    'coordinated-lyapunov': 'tcsc_control.multimachine.coordinated:make_coordinated_lyapunov',
    'coordinated-reference': 'tcsc_control.multimachine.coordinated:make_coordinated_reference',
    'stc': 'tcsc_control.stc.self_tuning:make_stc',
}


class NoControl:
    """u = 0 for every TCSC (nominal compensation)."""

    def __init__(self, sim=None, **params: Any) -> None:
        if params:
            raise ControllerConfigError(f'controller "none" takes no parameters, got {sorted(params)}')
        self.n_tcsc = int(getattr(sim, 'n_tcsc', 1)) if sim is not None else 1

    def reset(self) -> None:
        pass

    def compute(self, sample) -> np.ndarray:
        return np.zeros(self.n_tcsc)

    def diagnostics(self) -> dict[str, Any]:
        return {}


def available_controllers() -> list[str]:
    return sorted(CONTROLLERS)


def controller_factory(name: str):
    if name not in CONTROLLERS:
        raise ControllerConfigError(f'unknown controller {name!r}; available: {available_controllers()}')
    module_name, _, attr = CONTROLLERS[name].partition(':')
    try:
        module = importlib.import_module(module_name)
        return getattr(module, attr)
    except (ImportError, AttributeError) as exc:
        raise ControllerConfigError(f'controller {name!r} is registered as {CONTROLLERS[name]!r} '
                                    f'but cannot be loaded: {exc}') from exc


def make_controller(name: str, sim, **params: Any):
    """Build controller ``name`` for the plant ``sim`` (Simulator or PlantDescription;
    ControllerConfigError if unknown)."""
    return controller_factory(name)(sim, **params)
