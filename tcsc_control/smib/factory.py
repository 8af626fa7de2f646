"""Registry factories: build the Chapter 3 controllers for a SMIB simulator.

``factory(sim, **params)``: the design model is the simulator's case (nominal parameters, the
simulator's sample time) with optional ``model={...}`` overrides (e.g. ``{'Be': 0.2667}``) so that
model errors can be requested through the registry as well.
"""
from __future__ import annotations

from typing import Any

from tcsc_control.interface import ControllerConfigError
from tcsc_control.smib.dfl import SmibDFL
from tcsc_control.smib.gpc import SmibGPC
from tcsc_control.smib.lqr import SmibLQR
from tcsc_control.smib.model import SmibDesignModel


def _model(sim, model: dict | None) -> SmibDesignModel:
    from tcsc_sim.plants.classical_smib import ClassicalSmibCase

    case = getattr(sim, 'case', None)
    if not isinstance(case, ClassicalSmibCase):
        raise ControllerConfigError('the SMIB controllers need a smib_classical simulator, got case '
                                    f'{type(case).__name__}')
    if model is not None and not isinstance(model, dict):
        raise ControllerConfigError(f'model overrides must be a mapping, got {model!r}')
    return SmibDesignModel.from_case(case, h_s=float(sim.h_s), **(model or {}))


def make_gpc(sim, model: dict | None = None, **params: Any) -> SmibGPC:
    try:
        return SmibGPC(_model(sim, model), **params)
    except TypeError as exc:
        raise ControllerConfigError(f'smib_gpc: {exc}') from None


def make_dfl(sim, model: dict | None = None, **params: Any) -> SmibDFL:
    try:
        return SmibDFL(_model(sim, model), **params)
    except TypeError as exc:
        raise ControllerConfigError(f'smib_dfl: {exc}') from None


def make_lqr(sim, model: dict | None = None, **params: Any) -> SmibLQR:
    try:
        return SmibLQR(_model(sim, model), **params)
    except TypeError as exc:
        raise ControllerConfigError(f'smib_lqr: {exc}') from None
