"""Transition shim: the option parser and line parser live in ``tcsc_sim.events``.

``scenario_from_options`` is ``Scenario.from_options`` and ``parse_line`` is
``tcsc_sim.events.parse_line``; importers switch to those and this module goes.
"""
from __future__ import annotations

from tcsc_sim.events import Scenario, parse_line

__all__ = ['parse_line', 'scenario_from_options']

scenario_from_options = Scenario.from_options
