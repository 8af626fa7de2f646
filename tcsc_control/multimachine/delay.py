"""Delayed / asynchronous measurement analysis of the LQR loop (4.45)-(4.49).

With the feedback split over delayed state blocks u_k = -F_1 ΔX_k - F_2 ΔX_{k-1} - … - F_n ΔX_{k-n+1}
(4.45) the loop is ΔX_{k+1} = (A - BF_1)ΔX_k - BF_2 ΔX_{k-1} - … (4.46); with the augmented state
[ΔX_k; ΔX_{k-1}; …] (4.47) it is X^a_{k+1} = A^a X^a_k (4.48), A^a the block companion matrix
(4.49). The loop is stable iff the spectral radius of A^a is < 1.

Indexing choice: the text prints the last delay as "k-n-1" (ambiguous in (4.45)-(4.49)); here gains[d] multiplies
ΔX_{k-d}, d = 0..n-1, so n blocks cover delays 0..n-1.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tcsc_control.interface import ControllerConfigError


@dataclass(frozen=True)
class DelayStability:
    stable: bool
    spectral_radius: float
    augmented_matrix: np.ndarray


def augmented_matrix(A: np.ndarray, B: np.ndarray, gains: list[np.ndarray]) -> np.ndarray:
    """A^a of (4.49) for gains [F_1, …, F_n] acting on ΔX_k, …, ΔX_{k-n+1}."""
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    nx, m = B.shape
    if A.shape != (nx, nx):
        raise ControllerConfigError(f'A must be {nx}x{nx}, got {A.shape}')
    if not gains:
        raise ControllerConfigError('need at least one gain block')
    for d, Fd in enumerate(gains):
        if np.shape(Fd) != (m, nx):
            raise ControllerConfigError(f'gain block {d} must be {m}x{nx}, got {np.shape(Fd)}')
    nb = len(gains)
    Aa = np.zeros((nb * nx, nb * nx))
    for d, Fd in enumerate(gains):
        Aa[:nx, d * nx:(d + 1) * nx] = -B @ np.asarray(Fd, float)
    Aa[:nx, :nx] += A
    for d in range(1, nb):
        Aa[d * nx:(d + 1) * nx, (d - 1) * nx:d * nx] = np.eye(nx)
    return Aa


def delayed_feedback_stability(A: np.ndarray, B: np.ndarray, gains: list[np.ndarray]) -> DelayStability:
    """Is the loop with the gain split ``gains`` stable? (spectral radius of A^a < 1)."""
    Aa = augmented_matrix(A, B, gains)
    rho = float(np.max(np.abs(np.linalg.eigvals(Aa))))
    return DelayStability(rho < 1.0, rho, Aa)


def split_gain_by_delay(F: np.ndarray, machine_delays: list[int], control_delay: int = 0
                        ) -> list[np.ndarray]:
    """The split (4.45) for a state X = [Y_k; Y_{k-1}] (n machines) when machine i's angle arrives
    ``machine_delays[i]`` samples late and the command is applied ``control_delay`` samples late:
    machine i's two gain columns (i and n+i) move to the block of delay d_i + control_delay."""
    F = np.asarray(F, float)
    m, nx = F.shape
    n = nx // 2
    if len(machine_delays) != n or nx != 2 * n:
        raise ControllerConfigError(f'need one delay per machine ({n}), got {len(machine_delays)}')
    if any(int(d) != d or d < 0 for d in machine_delays) or control_delay < 0:
        raise ControllerConfigError('delays must be non-negative integers (samples)')
    depth = max(int(d) for d in machine_delays) + int(control_delay) + 1
    blocks = [np.zeros((m, nx)) for _ in range(depth)]
    for i, d in enumerate(machine_delays):
        b = int(d) + int(control_delay)
        blocks[b][:, i] = F[:, i]
        blocks[b][:, n + i] = F[:, n + i]
    return blocks
