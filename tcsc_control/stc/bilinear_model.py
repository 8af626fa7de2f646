"""Bilinear ARX model of order n: regressor (5.4), prediction (5.2)-(5.3), horizon predictions and
their control derivatives (5.58)-(5.63), per-machine models (5.67).

Parameter layout (5.5): theta = [a1..an, b1..bn, c1..cn].

Time convention used throughout the package (the dissertation's): at sample k-1 the output
y_{k-1} is measured and the command u_{k-1} is computed; u_{k-1} is held over [k-1, k] and first
affects y_k. Histories are stored newest first:

* ``y_past = [y_{k-1}, y_{k-2}, ..., y_{k-n}]``   (n values, measured)
* ``u_past = [u_{k-2}, ..., u_{k-n}]``             (n-1 values, applied)
* ``U = [u_{k-1}, u_k, ..., u_{k+N-2}]``           (the N decision variables)

Everything here is plain Python floats: for n <= 4 and N <= 10 they are faster than numpy calls.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from tcsc_control.interface import ControllerConfigError


def n_params(order: int) -> int:
    """Number of parameters 3n of an order-n bilinear model (5.5)."""
    return 3 * order


def check_order(order: int) -> int:
    if not isinstance(order, int) or order < 1 or order > 12:
        raise ControllerConfigError(f'bilinear model order must be an integer in 1..12, got {order!r}')
    return order


def split_theta(theta: Sequence[float], order: int) -> tuple[list[float], list[float], list[float]]:
    """theta (5.5) -> (a, b, c) lists of length n."""
    if len(theta) != 3 * order:
        raise ControllerConfigError(f'theta must have 3n = {3 * order} entries, got {len(theta)}')
    t = [float(v) for v in theta]
    return t[:order], t[order:2 * order], t[2 * order:]


def param_index(name: str, order: int) -> int:
    """Index in theta of a parameter named like 'a1', 'b2', 'c1' (1-based lag)."""
    if len(name) < 2 or name[0] not in 'abc' or not name[1:].isdigit():
        raise ControllerConfigError(f"parameter name must look like 'a1', 'b1' or 'c2', got {name!r}")
    lag = int(name[1:])
    if not 1 <= lag <= order:
        raise ControllerConfigError(f'parameter {name!r}: lag must be in 1..{order}')
    return 'abc'.index(name[0]) * order + lag - 1


def param_names(order: int) -> list[str]:
    return [f'{g}{i}' for g in 'abc' for i in range(1, order + 1)]


def regressor(y_lags: Sequence[float], u_lags: Sequence[float]) -> list[float]:
    """(5.4): phi_{k-1} = [y_{k-1}..y_{k-n}, u_{k-1}..u_{k-n}, y_{k-1}u_{k-1}..y_{k-n}u_{k-n}].

    ``y_lags`` and ``u_lags`` are the n lags that predict y_k, newest first.
    """
    ys = [float(v) for v in y_lags]
    us = [float(v) for v in u_lags]
    if len(ys) != len(us):
        raise ControllerConfigError(f'regressor needs as many u lags as y lags ({len(ys)} != {len(us)})')
    return ys + us + [y * u for y, u in zip(ys, us)]


def predict_one(theta: Sequence[float], phi: Sequence[float]) -> float:
    """(5.3): y_k = phi_{k-1}^T theta."""
    return math.fsum(p * t for p, t in zip(phi, theta))


@dataclass
class OneStepTerms:
    """(5.46): y_k = E + b0 u_{k-1}; E collects the known terms, b0 = b1 + c1 y_{k-1}."""

    E: float
    b0: float


def one_step_terms(theta: Sequence[float], order: int, y_past: Sequence[float],
                   u_past: Sequence[float]) -> OneStepTerms:
    """Split the one-step prediction (5.46) into the part known at k-1 and the control gain."""
    a, b, c = split_theta(theta, order)
    E = 0.0
    for i in range(order):
        E += a[i] * y_past[i]
    for i in range(1, order):
        E += (b[i] + c[i] * y_past[i]) * u_past[i - 1]
    return OneStepTerms(E=E, b0=b[0] + c[0] * y_past[0])


def predict_horizon(theta: Sequence[float], order: int, y_past: Sequence[float],
                    u_past: Sequence[float], U: Sequence[float],
                    jacobian: bool = True) -> tuple[list[float], list[list[float]] | None]:
    """Predictions (5.58) Y_k = [y_k..y_{k+N-1}] for the control sequence U, and the lower-triangular
    derivative matrix Lambda_{im} = d y_{k+i-1} / d u_{k+m-2} of (5.61)-(5.64), computed row by row.

    Row i of (5.61) uses row i-1 of the result as row i of S = dY_{k-1}/dU (5.63): that is the
    recursion d y_t/dU_m = sum_j (a_j + c_j u_{t-j}) d y_{t-j}/dU_m + (b_j + c_j y_{t-j}) [t-j = m].
    """
    a, b, c = split_theta(theta, order)
    N = len(U)
    if len(y_past) < order or len(u_past) < order - 1:
        raise ControllerConfigError(
            f'predict_horizon needs {order} past outputs and {order - 1} past inputs')
    # Timelines indexed by offset: y_at(t) for t = -n..N-1 where t = 0 is y_k; u_at(t) for t = -n..N-2
    # with t = -1 being u_{k-1} = U[0].
    ys = [0.0] * (N + order)            # ys[order + t] = y_{k+t}
    for i in range(order):
        ys[order - 1 - i] = float(y_past[i])       # y_{k-1-i}
    us = [0.0] * (N + order)            # us[order + t] = u_{k+t}, t = -order..N-2
    for i in range(order - 1):
        us[order - 2 - i] = float(u_past[i])       # u_{k-2-i}
    for m in range(N):
        us[order - 1 + m] = float(U[m])            # u_{k-1+m}
    Y = [0.0] * N
    lam = [[0.0] * N for _ in range(N)] if jacobian else None
    for i in range(N):
        t = order + i
        acc = 0.0
        for j in range(1, order + 1):
            yj = ys[t - j]
            uj = us[t - j]
            acc += a[j - 1] * yj + b[j - 1] * uj + c[j - 1] * yj * uj
        ys[t] = acc
        Y[i] = acc
        if lam is not None:
            row = lam[i]
            for j in range(1, order + 1):
                src = i - j                 # index of y_{k+i-j} among the predictions
                gain_y = a[j - 1] + c[j - 1] * us[t - j]
                if src >= 0:
                    prev = lam[src]
                    for m in range(src + 1):
                        row[m] += gain_y * prev[m]
                m_u = i - j + 1             # u_{k+i-j} is U[m_u] when m_u >= 0
                if m_u >= 0:
                    row[m_u] += b[j - 1] + c[j - 1] * ys[t - j]
    return Y, lam


def simulate(theta: Sequence[float], order: int, u_seq: Sequence[float],
             y_init: Sequence[float] | None = None, u_init: Sequence[float] | None = None,
             noise: Sequence[float] | None = None) -> list[float]:
    """Run the bilinear system (5.2) forward: returns y_0..y_{K-1} for inputs u_0..u_{K-1}
    (y_t uses u_{t-1}..u_{t-n}); initial lags default to 0. ``noise`` is added to each y_t."""
    a, b, c = split_theta(theta, order)
    ys = list(y_init) if y_init is not None else [0.0] * order     # oldest first
    us = list(u_init) if u_init is not None else [0.0] * order
    out = []
    for t, u in enumerate(u_seq):
        y = 0.0
        for j in range(1, order + 1):
            y += a[j - 1] * ys[-j] + b[j - 1] * us[-j] + c[j - 1] * ys[-j] * us[-j]
        if noise is not None:
            y += noise[t]
        out.append(y)
        ys.append(y)
        us.append(float(u))
    return out


def state_space(theta: Sequence[float], order: int):
    """(5.47): X_k = A X_{k-1} + B u_{k-1} + C X_{k-1} u_{k-1}, y = H X (observer companion form).
    Returns numpy arrays (A, B, C, H)."""
    import numpy as np

    a, b, c = split_theta(theta, order)
    A = np.zeros((order, order))
    A[:, 0] = a
    for i in range(order - 1):
        A[i, i + 1] = 1.0
    C = np.zeros((order, order))
    C[:, 0] = c
    B = np.asarray(b, dtype=float)
    H = np.zeros(order)
    H[0] = 1.0
    return A, B, C, H
