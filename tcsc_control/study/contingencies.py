"""The contingencies of the studies: one table, name -> fault bus, cycles, tripped line, plant.

Every study builds its disturbance from this table (``CONTINGENCIES[name].scenario(duration_s)``),
so a fault the dissertation uses in several places is written once. All faults are bolted
three-phase faults applied at t = 0 from the pre-fault equilibrium and lasting ``cycles`` periods
of 60 Hz; ``trip_line`` is the line opened at clearing (None: cleared with no line switching).

The delay study (``tcsc_study delay``) reports its results under its own, older keys
(``gen2_20cyc`` ...); ``DELAY_KEYS`` maps them onto this table. They are kept because its JSON, its
tests and docs/wide-area-channel.md use them.
"""
from __future__ import annotations

from dataclasses import dataclass

from tcsc_sim.events import Fault, Scenario


@dataclass(frozen=True)
class Contingency:
    """One disturbance of a study.

    Attributes
    ----------
    name : str
        Key in ``CONTINGENCIES`` (and in the studies' output).
    case : str
        The plant it is defined on (a built-in case name); a study may run it on a variant of
        that case (e.g. ``four_machine_tcsc67``).
    fault_bus : int
        Bus of the three-phase fault.
    cycles : float
        Fault duration in cycles of 60 Hz.
    trip_line : tuple of int or None
        Line (from, to) opened when the fault clears; None: no line switching.
    description : str
        What the dissertation says about it, with its section.
    """

    name: str
    case: str
    fault_bus: int
    cycles: float
    trip_line: tuple[int, int] | None
    description: str

    @property
    def clear_s(self) -> float:
        """Clearing time (s) of the fault (it starts at t = 0)."""
        return self.cycles / 60.0

    def events(self) -> tuple:
        """The scenario events: the one fault."""
        return (Fault.cycles(self.fault_bus, self.cycles, trip_line=self.trip_line),)

    def scenario(self, duration_s: float, *extra_events, name: str = '') -> Scenario:
        """A ``duration_s`` scenario with the fault (and ``extra_events`` after it)."""
        return Scenario(events=self.events() + tuple(extra_events), duration_s=duration_s, name=name)


def _table(*rows: Contingency) -> dict[str, Contingency]:
    return {c.name: c for c in rows}


CONTINGENCIES: dict[str, Contingency] = _table(
    # Chapter 3: the classical SMIB, fault at the generator terminal (bus 1), no line switching
    Contingency('smib_classical_10c', 'smib_classical', 1, 10.0, None,
                'Sec 3.7.1-3.7.2: 10-cycle terminal fault on the classical SMIB'),
    Contingency('smib_classical_9c', 'smib_classical', 1, 9.0, None,
                'Sec 3.7.3-3.7.4 (and the prime-mover case): 9-cycle terminal fault'),
    # Chapter 4: the four-machine system, faults at the generator terminals, no line switching
    Contingency('gen2_20c', 'four_machine', 2, 20.0, None,
                'Sec 4.10, Figs 4.1-4.2 / 4.7-4.8: 20 cycles at generator 2 (stable, poorly damped '
                'without control)'),
    Contingency('gen3_3c', 'four_machine', 3, 3.0, None,
                'Sec 4.10: 3 cycles at generator 3 (unstable without control; the LQR alone fails)'),
    Contingency('gen4_10c', 'four_machine', 4, 10.0, None,
                'Sec 4.10: 10 cycles at generator 4 (unstable without control)'),
    Contingency('gen2_0p5c', 'four_machine', 2, 0.5, None,
                'not in the text: half-cycle fault at generator 2, close to the linearization point '
                'of (4.45)-(4.49) (the delay study\'s small-signal check of the LQR)'),
    # Chapter 5: the detailed SMIB, terminal fault cleared by opening the plain parallel line 1-2
    Contingency('smib_7c', 'smib_detailed', 1, 7.0, (1, 2),
                'Sec 5.9.1-5.9.3: 7-cycle terminal fault, line 1-2 removed at clearing'),
    Contingency('smib_8c', 'smib_detailed', 1, 8.0, (1, 2),
                'Sec 5.9.1, Figs 5.4-5.5: 8-cycle terminal fault, line 1-2 removed at clearing'),
    # Chapter 5: the detailed four-machine plant, 2-cycle terminal faults, no line switching
    Contingency('four_detailed_gen4_2c', 'four_machine_detailed', 4, 2.0, None,
                'Sec 5.9.4, Figs 5.10-5.11: 2-cycle fault at generator 4'),
    Contingency('four_detailed_gen2_2c', 'four_machine_detailed', 2, 2.0, None,
                'Sec 5.9.4, captions of Figs 5.10-5.11: 2-cycle fault at generator 2'),
)

#: the Chapter 4 contingencies of Sec 4.10, in the text's order
CHAPTER4 = ('gen2_20c', 'gen3_3c', 'gen4_10c')

#: the delay study's output keys -> table names (kept: its JSON, tests and docs use them)
DELAY_KEYS: dict[str, str] = {'gen2_20cyc': 'gen2_20c', 'gen3_3cyc': 'gen3_3c',
                              'gen4_10cyc': 'gen4_10c', 'gen2_0p5cyc': 'gen2_0p5c',
                              'smib_7cyc': 'smib_7c'}


def get(name: str) -> Contingency:
    """The contingency ``name`` (a table name or a delay-study key).

    Raises
    ------
    KeyError
        ``name`` is neither; the message lists the allowed names.
    """
    key = DELAY_KEYS.get(name, name)
    try:
        return CONTINGENCIES[key]
    except KeyError:
        raise KeyError(f'unknown contingency {name!r}; allowed: {sorted(CONTINGENCIES)} '
                       f'(or the delay study\'s {sorted(DELAY_KEYS)})') from None


def smib_terminal_fault(cycles: float, trip_line: tuple[int, int] | None = (1, 2)) -> tuple:
    """A terminal fault of ``cycles`` on the detailed SMIB (bus 1), clearing by opening
    ``trip_line`` (the Chapter 5 faults; the table holds the 7- and 8-cycle ones, the 5.9.1 scans
    and identification runs use other durations)."""
    return (Fault.cycles(1, cycles, trip_line=trip_line),)
