"""Shared core of the detailed plants: 11-state machines (2.24)-(2.34) on a switched network.

``DetailedPlantBase`` holds what the detailed SMIB (Sec. 2.2, ``detailed_smib``) and the detailed
multimachine plant (Sec. 2.3, ``detailed_multimachine``) have in common:

* the scenario: parameter overrides of the machine and AVR data, the scenario's topology timeline
  (``Scenario.topology_timeline``) validated against the plant's network and mapped to the plant's
  network configuration;
* the step API: reset, command clamping, one control interval integrated in pieces split exactly at
  the configuration changes, with the implicit trapezoid rule (``stiff.ImplicitTrapezoid``) and the
  non-windup AVR limit (2.34) (limiter hold and projection after each step);
* the state matrix at the equilibrium (central differences, pre-event network).

A plant supplies the network solution and right-hand side (``_make_rhs``), its network
configuration (``_config``), the validation of its buses and lines, and its outputs (``_sample``).
The state is continuous across switching (the currents are flux-like states), so no
re-initialization is needed at an event.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, Hashable

import numpy as np

from tcsc_sim.events import (Fault, MechanicalPowerModulation, ParameterOverride, Scenario,
                             ScenarioError, Topology)
from tcsc_sim.plants.machine_detailed import AvrParams, MachineDataError, MachineParams
from tcsc_sim.sample import Sample
from tcsc_sim.plants.stiff import ImplicitTrapezoid, central_fd_jacobian
from tcsc_sim.plants.timeline import config_at, integrate_interval


class DetailedPlantBase:
    """Step API (tcsc_sim.simulator.Simulator) machinery shared by the detailed plants.

    Parameters
    ----------
    case
        The plant's case (``substeps`` gives the default integration steps per sample).
    scenario : Scenario
        Events; validated against the plant by ``_build_timeline``.
    h_s : float
        Control sample period (s).
    substeps : int, optional
        Integration steps per control sample (default: the case's).
    newton_tol : float
        Tolerance of the simplified Newton iterations of the implicit trapezoid rule.

    Notes
    -----
    Subclasses set ``eq`` (the equilibrium, with ``x0`` and ``Vref``), ``u_min``/``u_max`` and
    implement the hooks below; they call ``_start()`` at the end of their ``__init__``.
    """

    #: label of the plant in error messages
    plant_label = 'detailed plant'
    #: evaluate the right-hand side on an (n, n) batch for the state matrix
    batched_linearization = True

    def __init__(self, case: Any, scenario: Scenario, h_s: float = 1 / 60,
                 substeps: int | None = None, newton_tol: float = 1e-8):
        if not (h_s > 0.0 and math.isfinite(h_s)):
            raise ScenarioError(f'h_s must be a positive number of seconds, got {h_s!r}')
        self.case = case
        self.scenario = scenario
        self.h_s = float(h_s)
        self.substeps = int(substeps if substeps is not None else case.substeps)
        if self.substeps < 1:
            raise ScenarioError(f'substeps must be >= 1, got {substeps}')
        self.integrator = ImplicitTrapezoid(tol=newton_tol)

    def _start(self) -> None:
        """Last step of a subclass ``__init__``: the timeline, then ``reset``."""
        self._timeline = self._build_timeline()
        self.reset()

    # ---- hooks (plant specific) --------------------------------------------------------------
    @property
    def n_machines(self) -> int:
        raise NotImplementedError

    def _check_machine(self, where: str, machine: int | None) -> None:
        """Refuse a 1-based machine number that the plant does not have (None = all)."""
        if machine is not None and not 1 <= machine <= self.n_machines:
            raise ScenarioError(f'{where} must be in 1..{self.n_machines}, got {machine}')

    def _check_fault_bus(self, bus: int) -> None:
        raise NotImplementedError

    def _check_line_trip(self, where: str, a: int, b: int, circuit: str | None) -> None:
        raise NotImplementedError

    def _check_other_events(self) -> None:
        """Refuse events the plant cannot represent (default: none)."""

    def _config(self, topo: Topology) -> Hashable:
        """The plant's network configuration for a scenario topology (hashable)."""
        raise NotImplementedError

    @staticmethod
    def _fault_on(cfg: Any) -> bool:
        return cfg.fault_on

    def _make_rhs(self, cfg: Any, u: Any, hold: Any):
        """(rhs(t, x), jac(t, x, fx)) for a configuration, held command and limiter hold."""
        raise NotImplementedError

    def _initial_state(self) -> np.ndarray:
        raise NotImplementedError

    def _zero_command(self) -> Any:
        raise NotImplementedError

    def _command(self, u: Any) -> Any:
        """The clamped command (counts ``clamped_commands``); ValueError on a malformed one."""
        raise NotImplementedError

    def _command_key(self, u: Any) -> Hashable:
        return u

    def _limiter_hold(self, x: np.ndarray) -> tuple[Hashable, Any]:
        """(key, hold) of the non-windup AVR limit at state x."""
        raise NotImplementedError

    def _no_hold(self) -> Any:
        raise NotImplementedError

    def _clamp_limits(self, x: np.ndarray) -> bool:
        """Project the regulator outputs onto their limits in place; True if any was outside."""
        raise NotImplementedError

    def _sample(self, cfg: Any, fault_seen: bool) -> Sample:
        raise NotImplementedError

    # ---- scenario ----------------------------------------------------------------------------
    def _overridden(self, machines: list[MachineParams], avrs: list[AvrParams]
                    ) -> tuple[list[MachineParams], list[AvrParams]]:
        """Machine and AVR data with the scenario's ``ParameterOverride`` events applied."""
        mfields = set(MachineParams.__dataclass_fields__)
        afields = set(AvrParams.__dataclass_fields__)
        machines, avrs = list(machines), list(avrs)
        for ov in self.scenario.of_type(ParameterOverride):
            self._check_machine('ParameterOverride.machine', ov.machine)
            targets = range(len(machines)) if ov.machine is None else [ov.machine - 1]
            for i in targets:
                try:
                    if ov.name in mfields:
                        machines[i] = replace(machines[i], **{ov.name: ov.value})
                    elif ov.name in afields:
                        avrs[i] = replace(avrs[i], **{ov.name: ov.value})
                    else:
                        raise ScenarioError(f'ParameterOverride.name {ov.name!r} is not a parameter '
                                            f'of the {self.plant_label}; allowed: '
                                            f'{sorted(mfields | afields)}')
                except MachineDataError as exc:
                    raise ScenarioError(f'ParameterOverride: {exc}') from None
        return machines, avrs

    def _build_timeline(self) -> list[tuple[float, Hashable]]:
        """[(t, configuration in force from t)]: the scenario's topology timeline, validated
        against the plant's network and mapped to its configurations (the first at t = -inf is
        the pre-event network)."""
        for ev in self.scenario.of_type(Fault):
            self._check_fault_bus(ev.bus)
        for where, a, b, circuit in self.scenario.line_trips():
            self._check_line_trip(where, a, b, circuit)
        for ev in self.scenario.of_type(MechanicalPowerModulation):
            self._check_machine('MechanicalPowerModulation.machine', ev.machine)
        self._check_other_events()
        return [(t, self._config(topo)) for t, topo in self.scenario.topology_timeline()]

    def _config_at(self, t: float) -> Hashable:
        return config_at(self._timeline, t)

    # ---- step API ----------------------------------------------------------------------------
    def reset(self) -> Sample:
        self.k = 0
        self.t_s = 0.0
        self.clamped_commands = 0
        self.x = self._initial_state()
        self.u = self._zero_command()
        self.lost_at: float | None = None
        self.integrator.invalidate()
        self._key = None
        return self._sample(self._timeline[0][1], False)

    def step(self, u) -> Sample:
        uc = self._command(u)
        self.u = uc
        t0 = self.k * self.h_s
        t1 = (self.k + 1) * self.h_s
        cfg, fault_seen = integrate_interval(
            self._timeline, t0, t1, lambda c, ta, tb: self._integrate(c, uc, ta, tb),
            faulted=self._fault_on)
        self.k += 1
        self.t_s = t1
        return self._sample(cfg, fault_seen)

    def _integrate(self, cfg: Any, u: Any, ta: float, tb: float) -> None:
        """Integrate [ta, tb] in one configuration with the implicit trapezoid rule."""
        n = max(1, math.ceil((tb - ta) / (self.h_s / self.substeps) - 1e-9))
        h = (tb - ta) / n
        x, t, fx = self.x, ta, None
        ukey = self._command_key(u)
        for _ in range(n):
            hold_key, hold = self._limiter_hold(x)
            key = (cfg, ukey, hold_key)
            if key != self._key:
                self._rhs, self._jac = self._make_rhs(cfg, u, hold)
                # A new u alone keeps the iteration matrix: Newton still converges to the exact
                # step solution and the contraction test rebuilds it if it has become poor.
                if self._key is None or key[0] != self._key[0] or key[2] != self._key[2]:
                    self.integrator.invalidate()
                self._key = key
                fx = None
            if fx is None:
                fx = self._rhs(t, x)
            x, fx = self.integrator.step(self._rhs, self._jac, t, x, fx, h)
            if self._clamp_limits(x):
                # The regulator crossed its limit inside the step: stop it there.
                fx = self._rhs(t + h, x)
            t += h
        self.x = x

    # ---- analysis ----------------------------------------------------------------------------
    def state_matrix(self, u: Any = None, eps: float = 1e-6) -> np.ndarray:
        """A = ∂f/∂x at the equilibrium, pre-event network, command u (default 0).

        Central differences of step ``eps`` on the state vector of ``eq.x0``.
        """
        u = self._zero_command() if u is None else u
        rhs, _ = self._make_rhs(self._config(Topology()), u, self._no_hold())
        x0 = np.asarray(self.eq.x0, dtype=float).reshape(-1)
        return central_fd_jacobian(rhs, 0.0, x0, eps, batched=self.batched_linearization)
