"""Small-signal modes of a state matrix: eigenvalues, frequency, damping ratio, participation.

Every plant's linearization ends here: the classical multimachine model (``tcsc_sim.routines.linearization``,
the linearization of (2.51)-(2.52)), the detailed SMIB (Sec. 2.2, ``detailed_smib.small_signal``)
and the detailed multimachine plant (Sec. 2.3, ``detailed_multimachine.electromechanical_modes``).

For an eigenvalue λ = σ + jω of A the mode has frequency f = ω / 2π and damping ratio
ζ = -σ / |λ|. The participation factor of state k in mode i is

    p_ki = |φ_ki ψ_ik| / Σ_k |φ_ki ψ_ik|

with φ the right eigenvectors (columns) and ψ = φ⁻¹ the left ones (rows).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

__all__ = ['Mode', 'eigen_modes', 'participation_factors']


@dataclass(frozen=True)
class Mode:
    """One oscillatory mode of a linearization.

    Attributes
    ----------
    eigenvalue : complex
        λ with Im λ > 0 (the conjugate is implied).
    freq_hz : float
        Im λ / 2π.
    damping_ratio : float
        -Re λ / |λ|.
    participation : dict of str to float
        Normalized participation factors of the largest participants (by state name, largest
        first); empty when the states are unnamed.
    rotor_participation : float or None
        Share of the rotor states' (ω, δ) participation in this mode, when they were named.
    """

    eigenvalue: complex
    freq_hz: float
    damping_ratio: float
    participation: dict = field(default_factory=dict)
    rotor_participation: float | None = None

    def as_dict(self) -> dict[str, Any]:
        d = {'freq_hz': self.freq_hz, 'damping_ratio': self.damping_ratio,
             'real': float(self.eigenvalue.real), 'imag': float(self.eigenvalue.imag),
             'participation': self.participation}
        if self.rotor_participation is not None:
            d['rotor_participation'] = self.rotor_participation
        return d


def participation_factors(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(eigenvalues λ_i, P) with P[k, i] = |φ_ki ψ_ik| (not normalized)."""
    lam, phi = np.linalg.eig(a)
    psi = np.linalg.inv(phi)
    return lam, np.abs(phi * psi.T)


def eigen_modes(a: np.ndarray, state_names: Sequence[str] | None = None, *,
                min_freq_hz: float = 1e-3, rotor_states: Sequence[int] | None = None,
                top_participants: int = 3, order: str = 'damping') -> list[Mode]:
    """The oscillatory modes of the state matrix ``a``.

    Parameters
    ----------
    a : ndarray (n, n)
        State matrix.
    state_names : sequence of str, optional
        Names of the states, for ``Mode.participation``.
    min_freq_hz : float
        Modes at or below this frequency (real and near-real eigenvalues) are left out.
    rotor_states : sequence of int, optional
        Indices of the rotor states (ω, δ of every machine) for ``Mode.rotor_participation``.
    top_participants : int
        How many participation factors each mode keeps.
    order : {'damping', 'frequency'}
        Lowest damping ratio first, or lowest frequency first.

    Returns
    -------
    list of Mode
    """
    if order not in ('damping', 'frequency'):
        raise ValueError(f"order must be 'damping' or 'frequency', got {order!r}")
    lam, pf = participation_factors(np.asarray(a))
    rotor = None if rotor_states is None else list(rotor_states)
    out: list[Mode] = []
    for i, l in enumerate(lam):
        f = l.imag / (2 * math.pi)
        if f <= min_freq_hz:
            continue
        p = pf[:, i]
        total = p.sum()
        part: dict[str, float] = {}
        if state_names is not None:
            pn = p / total
            part = {state_names[k]: float(pn[k]) for k in np.argsort(-pn)[:top_participants]}
        out.append(Mode(eigenvalue=complex(l), freq_hz=float(f),
                        damping_ratio=float(-l.real / abs(l)), participation=part,
                        rotor_participation=None if rotor is None
                        else float(p[rotor].sum() / total)))
    if order == 'damping':
        out.sort(key=lambda m: m.damping_ratio)
    else:
        out.sort(key=lambda m: m.freq_hz)
    return out
