"""Chapter 3 design numbers: (3.23) coefficients, LQR and DFL gains/eigenvalues, bad input."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tcsc_control.interface import ControllerConfigError, ControllerInputError
from tcsc_control.smib.dfl import SmibDFL
from tcsc_control.smib.gpc import SmibGPC
from tcsc_control.smib.lqr import SmibLQR
from tcsc_control.smib.model import SmibDesignModel
from tcsc_sim.case import load_case
from tcsc_sim.sample import Sample


@pytest.fixture(scope='module')
def model() -> SmibDesignModel:
    return SmibDesignModel.from_case(load_case('smib_classical'), h_s=0.01)


def sample(angle: float, speed: float = 1.0) -> Sample:
    return Sample(k=0, t_s=0.0, rel_angles_rad=np.array([angle]), speeds_pu=np.array([speed]),
                  tcsc_phasors=np.zeros((1, 4)), u_pu=np.zeros(1))


def test_coefficients_reproduce_published_digits(model):
    # Published (h = 0.01 s, D = 0.5) to 5 decimals: compare after rounding to the printed digits.
    published = {'a1': 1.99846, 'a2': -0.99846, 'b1': -0.00382, 'c1': -0.01147, 'd': 0.00293}
    got = model.coefficients()
    for key, value in published.items():
        assert round(got[key], 5) == value, (key, got[key])
    # The text's relation d = -d' (without /a0') would give d = 29.3: not the printed value.
    assert abs(model.omega_b * model.Tm / model.M - published['d']) > 1.0


def test_linearization_constants(model):
    lin = model.linearization()
    assert round(lin['a'], 3) == 0.154 and round(lin['b'], 2) == 24.61 and round(lin['c'], 2) == -87.97
    A, b = model.state_space()
    assert round(b[1, 0], 5) == -0.23335
    ev = np.linalg.eigvals(A)
    assert np.allclose(sorted(ev.imag), [-4.95984, 4.95984], atol=1e-5)
    assert np.allclose(ev.real, -0.0769231, atol=1e-6)
    unstable = np.linalg.eigvals(model.with_(D=-1.91).state_space()[0])
    assert np.allclose(unstable.real, 0.293846, atol=1e-6)  # 3.7.3 is dynamically unstable


def test_lqr_gains_and_eigenvalues(model):
    lqr = SmibLQR(model)
    # Sign convention: u = -Kx with the physical b; the text prints -K (its b has the other sign).
    # Printed 0.758679 / 48.8674; computed 0.7586796 / 48.86736: agree to one unit in the last
    # printed digit (the text appears to truncate rather than round the first gain).
    assert abs(-lqr.K[0] - 0.758679) <= 1e-6 and abs(-lqr.K[1] - 48.8674) <= 1e-4
    ev = sorted(lqr.eigenvalues, key=lambda z: z.imag)
    assert round(ev[1].real, 4) == -5.7785 and round(ev[1].imag, 3) == 7.613
    assert ev[0] == pytest.approx(np.conj(ev[1]))
    # Same closed loop as the book's convention (b -> -b, K -> -K).
    A, b = model.state_space()
    np.testing.assert_allclose(np.linalg.eigvals(A - (-b) @ (-lqr.K[None, :])), lqr.eigenvalues)


def test_dfl_gains_and_eigenvalues(model):
    dfl = SmibDFL(model)
    assert round(dfl.K[0], 6) == 1.0 and round(dfl.K[1], 4) == 49.5126
    ev = max(dfl.eigenvalues, key=lambda z: z.imag)
    # Printed: -7.76173 ± j7.6142. Computed: -7.6173 ± j7.6142 -> the printed real part has a
    # doubled digit (a typo): -k2/(2M) = -49.5126/6.5 = -7.6173.
    assert round(ev.real, 4) == -7.6173 and round(ev.imag, 4) == 7.6142
    assert ev.real == pytest.approx(-dfl.K[1] / (2 * model.M), rel=1e-12)
    assert abs(ev.real - (-7.76173)) > 0.1


def test_dfl_linearizes_the_model_exactly(model):
    # Applied to its own model without saturation, M dω/dt = a + b u equals v = -Kx.
    dfl = SmibDFL(model.with_(u_min=-10.0, u_max=10.0))
    for delta, omega in ((0.3, 0.004), (-0.5, -0.002), (1.2, 0.01)):
        u, singular = dfl.law(delta, omega)
        s = math.sin(model.delta_e_rad + delta)
        m_wdot = model.Tm - model.E * model.V * s * (model.Be + u) - model.D * omega
        assert not singular
        assert m_wdot == pytest.approx(-dfl.K[0] * delta - dfl.K[1] * omega, rel=1e-12)


def test_dfl_singularity_guard(model):
    dfl = SmibDFL(model)
    dfl.reset()
    delta_sing = math.pi - model.delta_e_rad  # sin(δe + δ) = 0  (3.35)
    u = dfl.compute(sample(model.delta_e_rad + delta_sing, 1.01))
    assert dfl.diagnostics()['singular'] and dfl.singular_events == 1
    assert np.isfinite(u).all() and model.u_min <= u[0] <= model.u_max


def test_controllers_clip_to_the_tcsc_range(model):
    for ctl in (SmibGPC(model), SmibDFL(model), SmibLQR(model)):
        ctl.reset()
        u = ctl.compute(sample(model.delta_e_rad + 1.0, 1.01))
        assert u.shape == (1,) and u[0] == pytest.approx(model.u_max)
        assert ctl.diagnostics()['clipped']


@pytest.mark.parametrize('kwargs, match', [
    (dict(horizon=0), 'horizon'),
    (dict(horizon=2.5), 'horizon'),
    (dict(rho1=-1.0), 'rho1'),
    (dict(rho2=-0.1), 'rho2'),
    (dict(max_iter=0), 'max_iter'),
    (dict(tol=0.0), 'tol'),
    (dict(tol=-1.0), 'tol'),
    (dict(tol=float('inf')), 'tol'),     # used to build, then raise MinimizerError in compute()
    (dict(tol=float('nan')), 'tol'),
    (dict(max_iter=10.0), 'max_iter'),
    (dict(rho1=float('nan')), 'rho1'),
])
def test_gpc_bad_settings(model, kwargs, match):
    with pytest.raises(ControllerConfigError, match=match):
        SmibGPC(model, **kwargs)


def test_bad_models_raise(model):
    with pytest.raises(ControllerConfigError, match='u_min < u_max'):
        model.with_(u_min=0.1, u_max=0.1)
    with pytest.raises(ControllerConfigError, match='singular'):
        model.with_(D=-model.M / model.h_s)  # a0' = 0
    with pytest.raises(ControllerConfigError, match='control'):
        model.with_(E=0.0)
    with pytest.raises(ControllerConfigError, match='sin'):
        model.with_(delta_e_rad=0.0)
    with pytest.raises(ControllerConfigError, match='M'):
        model.with_(M=0.0)
    with pytest.raises(ControllerConfigError, match='unknown parameter'):
        model.with_(Xe=1.0)
    with pytest.raises(ControllerConfigError, match='negative'):
        SmibLQR(model, Q=(-1.0, 1.0))
    with pytest.raises(ControllerConfigError, match='R must'):
        SmibDFL(model, R=0.0)


def test_bad_measurements_raise(model):
    for ctl in (SmibGPC(model), SmibDFL(model), SmibLQR(model)):
        with pytest.raises(ControllerInputError):
            ctl.compute(sample(float('nan')))
        bad = Sample(k=0, t_s=0.0, rel_angles_rad=np.zeros(2), speeds_pu=np.ones(2),
                     tcsc_phasors=np.zeros((1, 4)), u_pu=np.zeros(1))
        with pytest.raises(ControllerInputError, match='one angle'):
            ctl.compute(bad)


def test_registry_factories():
    from tcsc_control.smib.factory import make_dfl, make_gpc, make_lqr
    from tcsc_sim.events import Scenario

    sim = load_case('smib_classical').make_simulator(Scenario())
    gpc = make_gpc(sim, horizon=4, model={'Be': 0.8 / 3})
    assert gpc.horizon == 4 and gpc.model.Be == pytest.approx(0.8 / 3)
    assert isinstance(make_dfl(sim), SmibDFL) and isinstance(make_lqr(sim), SmibLQR)
    with pytest.raises(ControllerConfigError, match='smib_gpc'):
        make_gpc(sim, bogus=1)

    class Other:
        case = object()
        h_s = 0.01

    with pytest.raises(ControllerConfigError, match='smib_classical'):
        make_lqr(Other())
