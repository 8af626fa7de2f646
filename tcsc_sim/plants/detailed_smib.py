"""Detailed SMIB plant of Chapter 5: 11-state machine + IEEE Type I AVR, two parallel TCSC lines.

Network (Sec. 2.2, Appendix A): bus 1 is the generator terminal, bus 2 the infinite bus. Two
parallel lines 1-2, each re + j(xe - xc0) = 0.04 + j(1.0 - 0.4). Line 0 carries the TCSC and stays
in service; line 1 is the one a ``trip_line: (1, 2)`` opens. The line di/dt and capacitor transients
are neglected (assumptions 5-6), so (2.35)-(2.38) give the terminal voltage algebraically:

    vd = re_eq id - x_eq iq + V∞ sin δ,   vq = x_eq id + re_eq iq + V∞ cos δ,

with re_eq + j x_eq the impedance of the lines in service (z0(u) ‖ z1 pre-fault, z0(u) after the trip).

TCSC command (the ROS topic's incremental series susceptance, Chapter 3 sign: u > 0 = more
compensation). The net series reactance of the TCSC line is

    x_net(u) = 1 / (1/(xe - xc0) + u),    TCSC reactance xc(u) = xe - x_net(u),

so u = 0 is the nominal 40 % compensation. The admissible range follows from the compensation
limits 0 <= xc <= c_max·xe (``tcsc.max_compensation``, default 0.7):
u_min = 1/xe - 1/(xe - xc0) = -0.6667, u_max = 1/((1 - c_max) xe) - 1/(xe - xc0) = +1.6667.

Faults: a bolted three-phase fault at bus 1 sets vd = vq = 0; at bus 2 it sets V∞ = 0 (the line
impedance then loads the machine). The state (currents are flux-like states) is continuous across
switching, so no re-initialization is needed.

Operating point: the dissertation does not give the Chapter 5 point (Sec. 5.9); the shipped case uses
a heavily loaded, lagging point (``smib_detailed.yaml``) chosen so that the 7-cycle terminal fault
cleared by opening line 1 loses synchronism without control (``critical_clearing_time``: 0.104 s).

Loss of synchronism: the rotor angle δ (q-axis w.r.t. the infinite bus) leaves (-π, π) (a pole slip).

Sample fields: rel_angles_rad = [δ], speeds_pu = [ω], tcsc_phasors = [[|Vt|, ∠Vt, V∞, 0]] (TCSC line
from bus 1 to bus 2, angles w.r.t. the infinite bus), electrical_power_pu = [Pe]; ``extra`` keys:
``delta_rad``, ``omega_pu``, ``It_pu`` (armature current magnitude (2.11)), ``Vt_pu`` (2.39),
``I_line_pu`` (current magnitude in the TCSC line), ``EF_pu`` (field voltage), ``x_tcsc_pu`` (TCSC
reactance xc(u)), ``Te_pu``, ``Pe_pu``, ``Qe_pu``, ``VR_pu``, ``id_pu``, ``iq_pu``, ``iF_pu``.
Algebraic outputs of sample k are those of the network configuration in force during the interval
that ends at t_k (for sample 0: the pre-event configuration). ``fault_on`` is True when a fault was on
at any time in (t_{k-1}, t_k].
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from tcsc_sim.case import CaseError, _keys, _num
from tcsc_sim.routines.cct import bisect_clearing_time
from tcsc_sim.plants.detailed_base import DetailedPlantBase
from tcsc_sim.events import (Fault, MechanicalPowerModulation, Scenario, ScenarioError, Topology,
                             VoltageModulation, require_no_circuit)
from tcsc_sim.plants.machine_detailed import (DELTA, EF, ID, IF, IQ, OMEGA, STATE_NAMES, VR, AvrParams,
                                       DetailedMachine, MachineDataError, MachineParams,
                                       avr_from_dict, machine_from_dict)
from tcsc_sim.routines.modes import Mode, eigen_modes
from tcsc_sim.sample import Sample
from tcsc_sim.plants.stiff import batched_fd_jacobian

TERMINAL_BUS = 1
INFINITE_BUS = 2


@dataclass(frozen=True)
class SmibEquilibrium:
    x0: np.ndarray
    Tm: float
    Vref: float
    Vinf: float
    vt: complex          # terminal voltage phasor, infinite bus at angle 0
    it: complex          # armature current phasor


@dataclass
class DetailedSmibCase:
    """The Chapter 5 SMIB plant (see the module docstring for the conventions)."""

    name: str = 'smib_detailed'
    machine: MachineParams = field(default_factory=MachineParams)
    avr: AvrParams = field(default_factory=AvrParams)
    line_r_pu: float = 0.04
    line_x_pu: float = 1.0
    line_xc_pu: float = 0.4
    max_compensation: float = 0.7
    p_pu: float = 0.8
    q_pu: float = 0.1
    vt_pu: float = 1.0
    substeps: int = 16
    description: str = ''
    source: str = '<dict>'
    model: str = 'smib_detailed'

    # ---- construction ------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict, source: str = '<dict>') -> 'DetailedSmibCase':
        _keys(source, 'case', data, {'model'},
              {'name', 'description', 'machine', 'avr', 'lines', 'tcsc', 'operating_point',
               'integration'})
        if data['model'] != 'smib_detailed':
            raise CaseError(f'{source}: model: expected smib_detailed, got {data["model"]!r}')
        try:
            machine = machine_from_dict(data.get('machine'))
            avr = avr_from_dict(data.get('avr'))
        except MachineDataError as exc:
            raise CaseError(f'{source}: machine/avr: {exc}') from None
        lines = _keys(source, 'lines', data.get('lines') or {}, set(),
                      {'r_pu', 'x_pu', 'xc_pu'})
        tcsc = _keys(source, 'tcsc', data.get('tcsc') or {}, set(), {'max_compensation'})
        op = _keys(source, 'operating_point', data.get('operating_point') or {}, set(),
                   {'p_pu', 'q_pu', 'vt_pu'})
        integ = _keys(source, 'integration', data.get('integration') or {}, set(), {'substeps'})
        case = cls(
            name=str(data.get('name', 'smib_detailed')), machine=machine, avr=avr,
            line_r_pu=_num(source, 'lines.r_pu', lines.get('r_pu', 0.04), nonneg=True),
            line_x_pu=_num(source, 'lines.x_pu', lines.get('x_pu', 1.0), positive=True),
            line_xc_pu=_num(source, 'lines.xc_pu', lines.get('xc_pu', 0.4), nonneg=True),
            max_compensation=_num(source, 'tcsc.max_compensation',
                                  tcsc.get('max_compensation', 0.7), nonneg=True),
            p_pu=_num(source, 'operating_point.p_pu', op.get('p_pu', 0.8)),
            q_pu=_num(source, 'operating_point.q_pu', op.get('q_pu', 0.1)),
            vt_pu=_num(source, 'operating_point.vt_pu', op.get('vt_pu', 1.0), positive=True),
            substeps=int(_num(source, 'integration.substeps', integ.get("substeps", 16),
                              positive=True)),
            description=str(data.get('description', '')), source=source)
        case._validate()
        return case

    def _validate(self) -> None:
        s = self.source
        if self.line_xc_pu >= self.line_x_pu:
            raise CaseError(f'{s}: lines.xc_pu ({self.line_xc_pu}) must be < lines.x_pu '
                            f'({self.line_x_pu}) (net inductive line)')
        if not self.line_xc_pu / self.line_x_pu <= self.max_compensation < 1.0:
            raise CaseError(f'{s}: tcsc.max_compensation must be in [xc/xe = '
                            f'{self.line_xc_pu / self.line_x_pu:.3f}, 1), got {self.max_compensation}')
        if self.substeps < 1:
            raise CaseError(f'{s}: integration.substeps must be >= 1, got {self.substeps}')
        try:
            self.equilibrium()
        except (MachineDataError, ValueError) as exc:
            raise CaseError(f'{s}: operating_point: no valid equilibrium: {exc}') from None

    def with_operating_point(self, p_pu: float, q_pu: float, vt_pu: float | None = None
                             ) -> 'DetailedSmibCase':
        new = replace(self, p_pu=p_pu, q_pu=q_pu, vt_pu=self.vt_pu if vt_pu is None else vt_pu)
        new._validate()
        return new

    # ---- TCSC mapping ------------------------------------------------------------------------
    @property
    def x_net0(self) -> float:
        return self.line_x_pu - self.line_xc_pu

    @property
    def u_min(self) -> float:
        """u at zero compensation (xc = 0)."""
        return 1.0 / self.line_x_pu - 1.0 / self.x_net0

    @property
    def u_max(self) -> float:
        """u at the maximum compensation xc = max_compensation·xe."""
        return 1.0 / ((1.0 - self.max_compensation) * self.line_x_pu) - 1.0 / self.x_net0

    def tcsc_reactance(self, u: float) -> float:
        """xc(u) = xe - 1/(1/(xe - xc0) + u)."""
        return self.line_x_pu - 1.0 / (1.0 / self.x_net0 + u)

    def susceptance_for_reactance(self, xc: float) -> float:
        """Inverse map: the u that gives TCSC reactance xc, u = 1/(xe - xc) - 1/(xe - xc0)."""
        if not 0.0 <= xc < self.line_x_pu:
            raise ValueError(f'TCSC reactance must be in [0, xe = {self.line_x_pu}), got {xc}')
        return 1.0 / (self.line_x_pu - xc) - 1.0 / self.x_net0

    def line_impedances(self, u: float) -> tuple[complex, complex]:
        """(z0(u), z1): the TCSC line and the plain parallel line."""
        return (complex(self.line_r_pu, 1.0 / (1.0 / self.x_net0 + u)),
                complex(self.line_r_pu, self.x_net0))

    # ---- equilibrium -------------------------------------------------------------------------
    def equilibrium(self, machine: MachineParams | None = None,
                    avr: AvrParams | None = None) -> SmibEquilibrium:
        """Steady state from the terminal P + jQ and |Vt| with both lines in and u = 0 (Sec. 2.2).

        It = conj(S/Vt); the q-axis along Vt + (ra + j xq) It; V∞ = Vt - z_eq It; angles are then
        rotated so that V∞ is the reference (δ = q-axis angle w.r.t. V∞); Vref = Vt + KE EF/KA.
        """
        mach = DetailedMachine(machine or self.machine, avr or self.avr)
        vt = complex(self.vt_pu, 0.0)
        it = (complex(self.p_pu, self.q_pu) / vt).conjugate()
        z0, z1 = self.line_impedances(0.0)
        zeq = z0 * z1 / (z0 + z1)
        vinf = vt - zeq * it
        rot = complex(math.cos(-math.atan2(vinf.imag, vinf.real)),
                      math.sin(-math.atan2(vinf.imag, vinf.real)))
        vt, it, vinf = vt * rot, it * rot, vinf * rot
        x0, tm, vref, _ = mach.steady_state(vt, it)
        return SmibEquilibrium(x0=x0, Tm=tm, Vref=vref, Vinf=abs(vinf), vt=vt, it=it)

    # ---- simulator ---------------------------------------------------------------------------
    def make_simulator(self, scenario: Scenario | None = None, h_s: float = 1 / 60,
                       **options) -> 'DetailedSmibSimulator':
        return DetailedSmibSimulator(self, scenario if scenario is not None else Scenario(),
                                     h_s=h_s, **options)


@dataclass(frozen=True)
class _Config:
    fault_bus: int | None
    tripped: int          # how many times line 1-2 was opened (0 or 1)

    @property
    def fault_on(self) -> bool:
        return self.fault_bus is not None


_PRE_FAULT = _Config(None, 0)


class DetailedSmibSimulator(DetailedPlantBase):
    """Step API (tcsc_sim.simulator.Simulator) for ``DetailedSmibCase``.

    options: ``substeps`` (integration steps per control sample, default the case's),
    ``newton_tol`` (default 1e-8).
    """

    machine_ids = (1,)
    n_tcsc = 1
    n_machines = 1
    plant_label = 'detailed SMIB'
    batched_linearization = False

    def __init__(self, case: DetailedSmibCase, scenario: Scenario, h_s: float = 1 / 60,
                 substeps: int | None = None, newton_tol: float = 1e-8):
        super().__init__(case, scenario, h_s, substeps, newton_tol)
        self.u_min = np.array([case.u_min])
        self.u_max = np.array([case.u_max])
        (machine,), (avr,) = self._overridden([case.machine], [case.avr])
        self.machine = DetailedMachine(machine, avr)
        self.eq = case.equilibrium(machine, avr)
        self._vmods = scenario.of_type(VoltageModulation)
        self._pmods = scenario.of_type(MechanicalPowerModulation)
        #: added to the equilibrium rotor angles at reset (round-off ensembles, tcsc_sim.routines.ensemble)
        self.angle_offset_rad = np.zeros(1)
        self._start()

    # ---- scenario ----------------------------------------------------------------------------
    def _check_machine(self, where: str, machine: int | None) -> None:
        if machine not in (None, 1):
            raise ScenarioError(f'{where}: the SMIB has machine 1 only, got {machine}')

    def _check_fault_bus(self, bus: int) -> None:
        if bus not in (TERMINAL_BUS, INFINITE_BUS):
            raise ScenarioError(f'Fault.bus must be {TERMINAL_BUS} (generator terminal) or '
                                f'{INFINITE_BUS} (infinite bus) in smib_detailed, got {bus}')

    def _check_line_trip(self, where: str, a: int, b: int, circuit: str | None) -> None:
        if tuple(sorted((a, b))) != (TERMINAL_BUS, INFINITE_BUS):
            raise ScenarioError(f'{where}: smib_detailed has only the parallel lines 1-2, got '
                                f'{a}-{b}')
        require_no_circuit(f'{where} {a}-{b}', circuit, 'smib_detailed')

    def _check_other_events(self) -> None:
        if len(self.scenario.line_trips()) > 1:
            raise ScenarioError('smib_detailed: line 1-2 can be opened once (the TCSC line stays '
                                'in service)')

    def _config(self, topo: Topology) -> _Config:
        """The faulted bus (with both buses faulted the terminal short dominates) and whether the
        plain line 1-2 is open."""
        fb = TERMINAL_BUS if TERMINAL_BUS in topo.faulted else (
            INFINITE_BUS if topo.faulted else None)
        return _Config(fb, 1 if topo.lines_out else 0)

    # ---- network -----------------------------------------------------------------------------
    def _network(self, cfg: _Config, u: float) -> tuple[float, float, bool, bool]:
        """(re_eq, x_eq, terminal shorted, V∞ grounded)."""
        z0, z1 = self.case.line_impedances(u)
        z = z0 if cfg.tripped else z0 * z1 / (z0 + z1)
        return z.real, z.imag, cfg.fault_bus == TERMINAL_BUS, cfg.fault_bus == INFINITE_BUS

    def _vinf(self, t: float) -> float:
        v = self.eq.Vinf
        for m in self._vmods:
            v += m.value(t)
        return v

    def _tm(self, t: float) -> float:
        tm = self.eq.Tm
        for m in self._pmods:
            if m.machine in (None, 1):
                tm += m.value(t)
        return tm

    def _make_rhs(self, cfg: _Config, u: float, hold: bool = False):
        re, xn, short, vgnd = self._network(cfg, u)
        mach, vref = self.machine, self.eq.Vref
        has_mod = bool(self._vmods or self._pmods)
        tm0, vinf0 = self.eq.Tm, (0.0 if vgnd else self.eq.Vinf)

        def rhs(t: float, x: np.ndarray) -> np.ndarray:
            if short:
                vd = vq = 0.0 * x[ID]
            else:
                vinf = (0.0 if vgnd else self._vinf(t)) if has_mod else vinf0
                if x.ndim == 1:
                    d, i_d, i_q = float(x[DELTA]), float(x[ID]), float(x[IQ])
                    vd = re * i_d - xn * i_q + vinf * math.sin(d)
                    vq = xn * i_d + re * i_q + vinf * math.cos(d)
                else:
                    d = x[DELTA]
                    vd = re * x[ID] - xn * x[IQ] + vinf * np.sin(d)
                    vq = xn * x[ID] + re * x[IQ] + vinf * np.cos(d)
            tm = self._tm(t) if has_mod else tm0
            return mach.derivatives(x, vd, vq, tm, vref, hold)

        def jac(t: float, x: np.ndarray, fx: np.ndarray) -> np.ndarray:
            return batched_fd_jacobian(rhs, t, x, fx)

        return rhs, jac

    # ---- step API hooks ----------------------------------------------------------------------
    def _initial_state(self) -> np.ndarray:
        x = self.eq.x0.copy()
        x[DELTA] += float(self.angle_offset_rad[0])
        return x

    def _zero_command(self) -> float:
        return 0.0

    def _command(self, u) -> float:
        u_arr = np.asarray(u, dtype=float).reshape(-1)
        if u_arr.size != 1 or not np.isfinite(u_arr[0]):
            raise ValueError(f'smib_detailed takes one finite command u (p.u.), got {u!r}')
        uc = float(min(max(u_arr[0], self.u_min[0]), self.u_max[0]))
        if uc != u_arr[0]:
            self.clamped_commands += 1
        return uc

    def _limiter_hold(self, x: np.ndarray) -> tuple[bool, bool]:
        hold = self.machine.limiter_hold(x, self.eq.Vref)
        return hold, hold

    def _no_hold(self) -> bool:
        return False

    def _clamp_limits(self, x: np.ndarray) -> bool:
        return self.machine.clamp_limits(x)

    # ---- outputs -----------------------------------------------------------------------------
    def outputs(self, cfg: _Config | None = None) -> dict[str, float]:
        """Algebraic signals at the current state (configuration ``cfg``, default: in force now)."""
        if cfg is None:
            cfg = self._config_at(self.t_s)
        x = self.x
        re, xn, short, vgnd = self._network(cfg, self.u)
        vinf = 0.0 if vgnd else self._vinf(self.t_s)
        i_d, i_q, d = float(x[ID]), float(x[IQ]), float(x[DELTA])
        if short:
            vd = vq = 0.0
        else:
            vd = re * i_d - xn * i_q + vinf * math.sin(d)
            vq = xn * i_d + re * i_q + vinf * math.cos(d)
        vt_net = complex(vd, vq) * complex(math.sin(d), -math.cos(d))   # ·e^{j(δ-π/2)}
        z0, _ = self.case.line_impedances(self.u)
        i_line = abs((vt_net - vinf) / z0)
        te = float(self.machine.electrical_torque(x))
        pe = vd * i_d + vq * i_q
        qe = vq * i_d - vd * i_q
        return {
            'delta_rad': d, 'omega_pu': float(x[OMEGA]), 'It_pu': math.hypot(i_d, i_q),
            'Vt_pu': math.hypot(vd, vq), 'I_line_pu': i_line, 'EF_pu': float(x[EF]),
            'x_tcsc_pu': self.case.tcsc_reactance(self.u), 'Te_pu': te, 'Pe_pu': pe, 'Qe_pu': qe,
            'VR_pu': float(x[VR]), 'id_pu': i_d, 'iq_pu': i_q, 'iF_pu': float(x[IF]),
            'theta_vt_rad': math.atan2(vt_net.imag, vt_net.real), 'vinf_pu': vinf,
        }

    def _sample(self, cfg: _Config, fault_seen: bool) -> Sample:
        out = self.outputs(cfg)
        d = out['delta_rad']
        if self.lost_at is None and not -math.pi < d < math.pi:
            self.lost_at = self.t_s
        return Sample(
            k=self.k, t_s=self.t_s, rel_angles_rad=np.array([d]), speeds_pu=np.array([out['omega_pu']]),
            tcsc_phasors=np.array([[out['Vt_pu'], out['theta_vt_rad'], out['vinf_pu'], 0.0]]),
            u_pu=np.array([self.u]), electrical_power_pu=np.array([out['Pe_pu']]),
            lost_synchronism=self.lost_at is not None, fault_on=fault_seen, extra=out)

    # ---- analysis helpers --------------------------------------------------------------------
    def state_derivative(self, x: np.ndarray | None = None, u: float = 0.0,
                         cfg: _Config | None = None) -> np.ndarray:
        """dx/dt at x (default: the current state), pre-fault network unless cfg is given."""
        rhs, _ = self._make_rhs(cfg or _PRE_FAULT, u)
        return rhs(self.t_s, self.x if x is None else x)


# ---- analysis --------------------------------------------------------------------------------

#: the rotor states ω, δ (participation shares of ``small_signal``)
ROTOR_STATES = (OMEGA, DELTA)


def linearize(case: DetailedSmibCase, u: float = 0.0, eps: float = 1e-6) -> np.ndarray:
    """A = ∂f/∂x at the equilibrium (central differences, pre-fault network)."""
    return case.make_simulator(Scenario()).state_matrix(u, eps)


def _modes(a: np.ndarray) -> list[Mode]:
    return eigen_modes(a, STATE_NAMES[:a.shape[0]], min_freq_hz=1e-9 / (2 * math.pi),
                       rotor_states=ROTOR_STATES, order='frequency')


def small_signal(case: DetailedSmibCase) -> dict:
    """Eigenvalues of the detailed SMIB with the AVR, and with EF held constant (AVR removed).

    Returns
    -------
    dict
        'with_avr', 'without_avr': lists of ``tcsc_sim.routines.modes.Mode`` by frequency;
        'rotor_with_avr', 'rotor_without_avr': the oscillatory mode with the largest ω/δ
        participation; 'eigenvalues_with_avr', 'eigenvalues_without_avr': all eigenvalues.
    """
    a = linearize(case)
    a7 = a[:DELTA + 1, :DELTA + 1]      # EF constant: the AVR states drop out exactly
    m_avr, m_free = _modes(a), _modes(a7)
    pick = lambda ms: max(ms, key=lambda m: m.rotor_participation)
    return {'with_avr': m_avr, 'without_avr': m_free, 'rotor_with_avr': pick(m_avr),
            'rotor_without_avr': pick(m_free), 'eigenvalues_with_avr': np.linalg.eigvals(a),
            'eigenvalues_without_avr': np.linalg.eigvals(a7)}


def loses_synchronism(case: DetailedSmibCase, fault_s: float, duration_s: float = 5.0,
                      trip: bool = True, bus: int = TERMINAL_BUS, **options) -> bool:
    """Uncontrolled run (u = 0) of a fault at t = 0 lasting fault_s, optionally opening line 1-2."""
    sc = Scenario(events=(Fault(bus, 0.0, fault_s, trip_line=(1, 2) if trip else None),),
                  duration_s=duration_s)
    sim = case.make_simulator(sc, **options)
    sim.reset()
    for _ in range(int(round(duration_s / sim.h_s))):
        if sim.step(0.0).lost_synchronism:
            return True
    return False


def critical_clearing_time(case: DetailedSmibCase, tol_s: float = 1e-3, t_max_s: float = 0.5,
                           **kw) -> float | None:
    """Largest stable fault duration by the ``tcsc_sim.routines.cct`` bisection to ``tol_s`` over
    [0, t_max_s]; None if t_max_s is still stable. ``kw`` go to ``loses_synchronism``."""
    res = bisect_clearing_time(lambda t: not loses_synchronism(case, t, **kw), 0.0, t_max_s, tol_s,
                               check_lower=False)
    return None if res.bracket_hit == 'upper' else res.cct_s
