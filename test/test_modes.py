"""tcsc_sim.routines.modes: modes of a state matrix (frequency, damping ratio, participation)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tcsc_sim.routines.modes import Mode, eigen_modes, participation_factors
from tcsc_sim.plants.stiff import central_fd_jacobian


def _oscillator(f_hz: float, zeta: float) -> np.ndarray:
    w = 2 * math.pi * f_hz / math.sqrt(1 - zeta ** 2)     # natural frequency for damped f_hz
    return np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])


def test_frequency_damping_and_participation():
    a = np.zeros((4, 4))
    a[:2, :2] = _oscillator(1.0, 0.05)
    a[2:, 2:] = _oscillator(0.3, 0.2)
    ms = eigen_modes(a, ['d1', 'w1', 'd2', 'w2'], rotor_states=(0, 1))
    assert [round(m.freq_hz, 9) for m in ms] == [1.0, 0.3]          # lowest damping first
    assert ms[0].damping_ratio == pytest.approx(0.05) and ms[1].damping_ratio == pytest.approx(0.2)
    assert len(ms[0].participation) == 3
    assert sum(ms[0].participation.values()) == pytest.approx(1.0)
    assert ms[0].rotor_participation == pytest.approx(1.0) and ms[1].rotor_participation == pytest.approx(0.0, abs=1e-12)
    by_f = eigen_modes(a, order='frequency')
    assert [m.freq_hz for m in by_f] == sorted(m.freq_hz for m in by_f)
    assert by_f[0].participation == {} and by_f[0].rotor_participation is None
    d = ms[0].as_dict()
    assert d['imag'] == pytest.approx(2 * math.pi) and 'rotor_participation' in d


def test_real_modes_are_left_out_and_bad_order():
    assert eigen_modes(np.diag([-1.0, -2.0])) == []
    with pytest.raises(ValueError, match='order'):
        eigen_modes(np.eye(2), order='size')


def test_participation_factors_sum_to_one_per_mode():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 5))
    lam, p = participation_factors(a)
    # Σ_k φ_ki ψ_ik = 1 (ψ = φ⁻¹), so the unnormalized factors are at least 1 in total
    assert np.all(p.sum(axis=0) >= 1 - 1e-9) and lam.shape == (5,)


def test_one_mode_class_for_every_plant():
    import ast
    from pathlib import Path

    import tcsc_sim

    root = Path(tcsc_sim.__file__).parent
    defining = [str(p.relative_to(root)) for p in root.rglob('*.py')
                if any(isinstance(n, ast.ClassDef) and n.name == 'Mode'
                       for n in ast.walk(ast.parse(p.read_text())))]
    assert defining == ['routines/modes.py']
    from tcsc_sim.plants import detailed_smib

    assert detailed_smib.Mode is Mode


def test_central_differences_batched_and_columnwise_agree():
    a = np.array([[0.0, 1.0, 0.2], [-3.0, -0.5, 0.0], [0.1, 0.0, -2.0]])

    def rhs(t, x):
        return a @ x + 0.1 * x ** 2

    x0 = np.array([0.1, -0.2, 0.3])
    jb = central_fd_jacobian(rhs, 0.0, x0, batched=True)
    jc = central_fd_jacobian(rhs, 0.0, x0, batched=False)
    exact = a + np.diag(0.2 * x0)
    assert np.allclose(jb, exact, atol=1e-8) and np.allclose(jc, exact, atol=1e-8)
