"""Synthetic N-machine ring cases (benchmarks of cost growth, tests of generality).

Bus i (1..N) is the terminal of machine i, connected through a step-up reactance to load bus N + i;
the load buses form a ring N+1 - N+2 - ... - 2N - N+1. Machine 1 is the slack / reference. TCSCs sit
in ring lines spread evenly around the ring. The case is initialized from a Newton-Raphson power
flow of its schedule (``initialization: solved``).
"""
from __future__ import annotations

from tcsc_sim.case import MultimachineCase


def ring_case_dict(n_machines: int, n_tcsc: int = 1, *, p_gen: float = 0.5,
                   load_p: float = 0.5, load_q: float = 0.1, ring_r: float = 0.01,
                   ring_x: float = 0.08, step_up_x: float = 0.1, M: float = 6.0, D: float = 1.0,
                   xd_prime: float = 0.3, u_limit: float = 0.5) -> dict:
    """The YAML-equivalent mapping of an N-machine ring case."""
    N = int(n_machines)
    if N < 3:
        raise ValueError(f'a ring needs n_machines >= 3, got {n_machines}')
    if not 0 <= n_tcsc <= N:
        raise ValueError(f'n_tcsc must be in 0..{N}, got {n_tcsc}')
    buses = list(range(1, 2 * N + 1))
    lines = [{'from': i, 'to': N + i, 'r_pu': 0.0, 'x_pu': step_up_x} for i in range(1, N + 1)]
    ring = [(N + i, N + (i % N) + 1) for i in range(1, N + 1)]
    lines += [{'from': a, 'to': b, 'r_pu': ring_r, 'x_pu': ring_x} for a, b in ring]
    loads = [{'bus': N + i, 'p_pu': load_p, 'q_pu': load_q} for i in range(1, N + 1)]
    gens = [{'bus': i, 'M': M * (1.0 + 0.1 * ((i * 7) % 5)), 'D': D, 'xd_prime': xd_prime,
             'p_pu': p_gen, 'v_pu': 1.0} for i in range(1, N + 1)]
    step = max(1, N // max(n_tcsc, 1))
    tcscs = [{'line': list(ring[(k * step) % N]), 'u_min': -u_limit, 'u_max': u_limit}
             for k in range(n_tcsc)]
    return {'model': 'multimachine_classical', 'name': f'ring{N}_tcsc{n_tcsc}',
            'description': f'synthetic {N}-machine ring, {n_tcsc} TCSC(s)',
            'buses': buses, 'lines': lines, 'loads': loads, 'generators': gens,
            'reference_machine': 1, 'tcscs': tcscs, 'initialization': 'solved'}


def ring_case(n_machines: int, n_tcsc: int = 1, **kwargs) -> MultimachineCase:
    """A validated ``MultimachineCase`` of the ring (see ``ring_case_dict``)."""
    return MultimachineCase.from_dict(ring_case_dict(n_machines, n_tcsc, **kwargs),
                                      source=f'synthetic:ring{n_machines}')
