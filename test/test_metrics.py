"""Trajectory metrics against signals with known answers."""
import math

import numpy as np
import pytest

from tcsc_sim.routines import metrics


def test_matrix_pencil_recovers_two_damped_modes():
    t = np.arange(0, 10, 1 / 60)
    f1, z1, f2, z2 = 0.7, 0.05, 1.3, 0.12
    y = (np.exp(-z1 * 2 * math.pi * f1 * t) * np.cos(2 * math.pi * f1 * math.sqrt(1 - z1**2) * t)
         + 0.5 * np.exp(-z2 * 2 * math.pi * f2 * t) * np.sin(2 * math.pi * f2 * math.sqrt(1 - z2**2) * t))
    fit = metrics.matrix_pencil_modes(t, y, order=4)
    osc = sorted((m for m in fit.modes if m.freq_hz > 0.05), key=lambda m: m.freq_hz)
    assert len(osc) == 2
    assert osc[0].freq_hz == pytest.approx(f1 * math.sqrt(1 - z1**2), rel=1e-4)
    assert osc[0].damping_ratio == pytest.approx(z1, rel=1e-3)
    assert osc[1].freq_hz == pytest.approx(f2 * math.sqrt(1 - z2**2), rel=1e-4)
    assert osc[1].damping_ratio == pytest.approx(z2, rel=1e-3)
    assert fit.residual < 1e-6
    assert fit.modes[0].damping_ratio <= fit.modes[-1].damping_ratio


def test_settling_and_peak():
    t = np.linspace(0, 10, 1001)
    x = np.where(t < 3.0, 1.0, 0.0)
    assert metrics.settling_time(t, x, 0.0, band=0.1) == pytest.approx(3.0, abs=0.011)
    assert metrics.settling_time(t, np.ones_like(t), 0.0, band=0.1) is None
    assert metrics.peak_deviation(t, np.c_[x, -2 * x], 0.0).tolist() == [1.0, 2.0]


def test_control_metrics_and_limits():
    u = np.array([0.5, 0.5, -0.5, 0.0, 0.1])
    assert metrics.control_energy(u, 0.1) == pytest.approx(0.1 * (0.25 * 3 + 0.01))
    assert metrics.abs_control_integral(u, 0.1) == pytest.approx(0.16)
    assert metrics.time_at_limit(u, -0.5, 0.5, 0.1) == pytest.approx(0.3)


def test_speed_deviation_integral():
    t = np.linspace(0, 10, 101)
    w = np.c_[np.ones_like(t), 1 + 0.01 * np.ones_like(t)]
    assert metrics.speed_deviation_integral(t, w, 2.0, 10.0)[0] == pytest.approx(0.08)


def test_bad_shapes_raise():
    with pytest.raises(metrics.MetricsError):
        metrics.peak_deviation(np.arange(3), np.zeros(4), 0.0)


def test_matrix_pencil_with_offset_and_automatic_order():
    t = np.arange(0, 8, 1 / 60)
    y = 0.3 + np.exp(-0.2 * t) * np.cos(2 * math.pi * 1.0 * t)
    fit = metrics.matrix_pencil_modes(t, y)
    osc = [m for m in fit.modes if m.freq_hz > 0.05]
    assert len(osc) == 1
    assert osc[0].freq_hz == pytest.approx(1.0, rel=1e-3)
    assert osc[0].damping_ratio == pytest.approx(0.2 / math.hypot(0.2, 2 * math.pi), rel=1e-2)
    assert fit.residual < 1e-6


def test_tcsc_bus_voltages_band_after_clearing():
    from tcsc_sim.routines.metrics import tcsc_bus_voltages

    t = np.arange(6) * 0.1
    ph = np.zeros((6, 2, 4))
    ph[:, :, 0] = ph[:, :, 2] = 1.0
    ph[1, 0, 0] = 0.3                      # during the fault: not flagged
    r = tcsc_bus_voltages(t, ph, t_clear_s=0.2)
    assert r['min_pu'] == 0.3 and r['min_after_clearing_pu'] == 1.0 and not r['outside_band']
    ph[4, 1, 2] = 1.25                     # "to" bus of TCSC 2 after clearing
    r = tcsc_bus_voltages(t, ph.reshape(6, 8), t_clear_s=0.2)
    assert r['max_after_clearing_pu'] == 1.25 and r['outside_band']
    ph[4, 1, 2] = 1.0
    ph[5, 0, 2] = 0.79
    assert tcsc_bus_voltages(t, ph, t_clear_s=0.2)['outside_band']
    assert tcsc_bus_voltages(t, np.zeros((6, 0)), 0.2) == {}
    with pytest.raises(Exception, match='samples'):
        tcsc_bus_voltages(t[:5], ph, 0.2)


def test_tcsc_bus_voltages_stop_at_the_loss_of_synchronism():
    from tcsc_sim.routines.metrics import tcsc_bus_voltages

    t = np.arange(6) * 0.1
    ph = np.ones((6, 1, 4))
    ph[5, 0, 0] = 0.0                      # the pole slip
    assert tcsc_bus_voltages(t, ph, 0.2)['outside_band']
    assert not tcsc_bus_voltages(t, ph, 0.2, t_end_s=0.4)['outside_band']
