"""Synchrophasor measurements of the simulated grid (issue 18): PMU placement, frames, error model.

See ``tcsc_sim.measurement.pmu`` and docs/pmu.md.
"""
from tcsc_sim.measurement.pmu import (C37118_LIMITS, ClassLimits, CurrentPhasor, FullNetwork,
                                      PmuErrorModel, PmuFrame, PmuModel, PmuPlacement, PmuSpec, TopologyClock,
                                      default_placement, left_limit_topology, terminal_placement,
                                      tcsc_placement, topology_key, tve)

__all__ = ['C37118_LIMITS', 'ClassLimits', 'CurrentPhasor', 'FullNetwork', 'PmuErrorModel',
           'PmuFrame', 'PmuModel', 'PmuPlacement', 'PmuSpec', 'TopologyClock', 'default_placement',
           'left_limit_topology', 'terminal_placement', 'tcsc_placement', 'topology_key', 'tve']
