"""Build a Scenario from the simple options shared by the nodes and the scenario runner."""
from __future__ import annotations

from pathlib import Path

import yaml

from tcsc_sim.events import Fault, Scenario, ScenarioError


def parse_line(text: str | None) -> tuple[int, int] | None:
    """'6-7' -> (6, 7); '' or None -> None."""
    if text is None or not str(text).strip():
        return None
    parts = str(text).strip().split('-')
    try:
        a, b = (int(p) for p in parts)
    except ValueError:
        raise ScenarioError(f'a line is written FROM-TO with bus numbers, e.g. 6-7; got {text!r}') from None
    return a, b


def scenario_from_options(*, scenario_file: str = '', fault_bus: int = 0, fault_cycles: float = 0.0,
                          fault_at_s: float = 0.0, trip_line: str | None = '', duration_s: float = 10.0,
                          f_hz: float = 60.0) -> Scenario:
    """A YAML scenario file (``Scenario.to_dict`` form) wins; otherwise one optional fault.

    ``fault_bus`` 0 means no disturbance. ``duration_s`` must be positive.
    """
    if scenario_file:
        path = Path(scenario_file)
        if not path.is_file():
            raise ScenarioError(f'scenario file {scenario_file!r} does not exist')
        try:
            data = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise ScenarioError(f'scenario file {scenario_file!r} is not valid YAML: {exc}') from None
        return Scenario.from_dict(data)
    if not duration_s > 0:
        raise ScenarioError(f'duration_s must be > 0, got {duration_s}')
    events = ()
    if int(fault_bus) != 0:
        if not fault_cycles > 0:
            raise ScenarioError(f'fault_cycles must be > 0 for a fault at bus {fault_bus}, got {fault_cycles}')
        events = (Fault.cycles(int(fault_bus), float(fault_cycles), t_s=float(fault_at_s),
                               trip_line=parse_line(trip_line), f_hz=f_hz),)
    return Scenario(events=events, duration_s=float(duration_s))
