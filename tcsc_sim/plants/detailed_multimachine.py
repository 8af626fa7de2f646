"""Detailed multimachine plant (Sec. 2.3, (2.40)-(2.48)): every machine with the 11-state model.

Network and operating point come from a classical multimachine case (``network_case``, default
``four_machine`` = Appendix B): lines, loads as constant admittances at the initialization voltages,
the printed power flow, M, D, x'd and the TCSC placement/range. The network is Kron-reduced to the
generator terminal buses (2.43)-(2.44): V_G = Z I_G, Z = (Y_GG - Y_GL Y_LL⁻¹ Y_LG)⁻¹ (nG × nG).

* Frames (2.45)-(2.48): the common D-Q frame is the network's synchronously rotating phasor frame;
  machine i's q-axis is at the absolute angle δ_i in it, and F = (f_d + j f_q)·e^{j(δ_i - π/2)}
  (i.e. α_i = δ_i - π/2 in (2.45)). dδ_i/dt = ωb(ω_i - 1) with (2.30) for every machine, the
  reference included (a reconstruction: the printed text holds ω_ref fixed).
* Machine data: Appendix A's per-unit machine with every reactance *and* resistance multiplied by
  s_i = x'd_i(Appendix B) / x'd(Appendix A) = x'd_i / 0.24482 (1.3218 for x'd = 0.3236, 1.4133 for
  0.346), so that each machine's transient reactance is Appendix B's and all its time constants stay
  Appendix A's. Everything is then on the system base (no further base conversion). M from Appendix B;
  D from Appendix B as a damping torque D(ω_i - 1) in (2.30) (``damping: appendix_b``, the default,
  as the issue asks) or none (``damping: none``; the dampers are explicit in the model). AVR:
  Appendix A for every machine, Vref_i from the exact equilibrium.
* TCSC: as in the classical case, u_k is the incremental series susceptance added to its line's
  branch admittance, Y(u) = Y(0) + j u_k (e_a - e_b)(e_a - e_b)ᵀ (2.62), so the reduced network is
  exact for any u. Z(u) is recomputed when u or the topology changes (once per control sample in
  closed loop: an 8-bus reduction, tens of µs).
* Faults: a bolted fault grounds its bus (V = 0; a faulted generator terminal bus gives that machine
  vd = vq = 0). Line trips remove the circuit (F-T:CKT) or every circuit between F and T (F-T);
  a TCSC circuit cannot be tripped.
* Equilibrium: terminal voltages from the power flow, currents I_G = Y_red V_G from the network (the
  printed Appendix B injections leave ~1e-3 p.u. mismatch at bus 4; the network values make the
  initial state exact), then each machine's steady state (machine_detailed.DetailedMachine).

State vector: 44 = 11 × 4 entries, flat index = state_kind·nG + machine (the (11, nG) array
flattened row-major; state kinds as machine_detailed.STATE_NAMES).

Loss of synchronism: some relative angle δ_i - δ_ref moves more than ``max_angle_excursion_deg``
(default 180°) from its pre-fault value (a pole slip). Relative angles are q-axis angles; they differ
from the classical model's internal-EMF angles by each machine's (E_q, E') angle difference.

Sample: rel_angles_rad = δ_i - δ_ref (non-reference machines), speeds_pu = ω_i, tcsc_phasors =
[|V_from|, ∠V_from, |V_to|, ∠V_to] per TCSC (angles relative to δ_ref), electrical_power_pu = Pe_i
(terminal); extra keys per machine i (1-based): ``delta_rad_<i>`` (absolute q-axis angle),
``It_pu_<i>``, ``Vt_pu_<i>``, ``EF_pu_<i>``, ``VR_pu_<i>``, ``Te_pu_<i>``; per TCSC k (1-based):
``I_line_pu_<k>`` (current magnitude in the TCSC line), ``x_tcsc_pu_<k>`` (net series reactance
change of the line equivalent to u: Im(1/(y_line + j u)) - Im(1/y_line)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from tcsc_sim.case import CaseError, _keys, _num, load_case
from tcsc_sim.plants.detailed_base import DetailedPlantBase
from tcsc_sim.events import (MechanicalPowerModulation, Scenario, ScenarioError, Topology,
                             VoltageModulation)
from tcsc_sim.plants.machine_detailed import (DELTA, EF, ID, IQ, N_STATES, OMEGA, STATE_NAMES, VR,
                                       AvrParams, DetailedMachine, MachineBank, MachineDataError,
                                       MachineParams, avr_from_dict, machine_from_dict)
from tcsc_sim.routines.modes import eigen_modes
from tcsc_sim.grid.multimachine_case import ClassicalMultimachineCase
from tcsc_sim.grid.network import operating_conditions
from tcsc_sim.grid.powerflow import build_ybus
from tcsc_sim.sample import Sample
from tcsc_sim.plants.stiff import batched_fd_jacobian


@dataclass
class MultimachineEquilibrium:
    x0: np.ndarray           # (11, nG)
    Tm: np.ndarray
    Vref: np.ndarray
    vt: np.ndarray           # complex terminal voltages
    it: np.ndarray           # complex terminal currents


@dataclass
class DetailedMultimachineCase:
    """Detailed machines on a classical case's network (see the module docstring)."""

    name: str
    network: ClassicalMultimachineCase
    machines: list[MachineParams]
    avrs: list[AvrParams]
    substeps: int = 16
    max_angle_excursion_deg: float = 180.0
    damping: str = 'appendix_b'
    description: str = ''
    source: str = '<dict>'
    model: str = 'multimachine_detailed'

    @classmethod
    def from_dict(cls, data: dict, source: str = '<dict>') -> 'DetailedMultimachineCase':
        _keys(source, 'case', data, {'model'},
              {'name', 'description', 'network_case', 'machine', 'avr', 'damping',
               'scale_to_xd_prime', 'integration', 'loss_of_synchronism'})
        if data['model'] != 'multimachine_detailed':
            raise CaseError(f'{source}: model: expected multimachine_detailed, got {data["model"]!r}')
        net_name = data.get('network_case', 'four_machine')
        if not isinstance(net_name, str):
            raise CaseError(f'{source}: network_case must be a case name or path, got {net_name!r}')
        network = load_case(net_name)
        if not isinstance(network, ClassicalMultimachineCase):
            raise CaseError(f'{source}: network_case: {net_name!r} is not a multimachine_classical '
                            'case')
        damping = data.get('damping', 'appendix_b')
        if damping not in ('appendix_b', 'none'):
            raise CaseError(f"{source}: damping must be 'appendix_b' or 'none', got {damping!r}")
        scale = data.get('scale_to_xd_prime', True)
        if not isinstance(scale, bool):
            raise CaseError(f'{source}: scale_to_xd_prime must be true or false, got {scale!r}')
        try:
            base = machine_from_dict(data.get('machine'))
            avr = avr_from_dict(data.get('avr'))
        except MachineDataError as exc:
            raise CaseError(f'{source}: machine/avr: {exc}') from None
        machines = []
        for g in network.generators:
            p = base.scaled_to_transient_reactance(g.xd_prime) if scale else base
            machines.append(replace(p, M=g.M, D=g.D if damping == 'appendix_b' else 0.0,
                                    omega_b=network.omega_b))
        integ = _keys(source, 'integration', data.get('integration') or {}, set(), {'substeps'})
        los = _keys(source, 'loss_of_synchronism', data.get('loss_of_synchronism') or {}, set(),
                    {'max_angle_excursion_deg'})
        case = cls(name=str(data.get('name', 'four_machine_detailed')), network=network,
                   machines=machines, avrs=[avr] * len(machines),
                   substeps=int(_num(source, 'integration.substeps', integ.get('substeps', 16),
                                     positive=True)),
                   max_angle_excursion_deg=_num(source, 'loss_of_synchronism.max_angle_excursion_deg',
                                                los.get('max_angle_excursion_deg', 180.0),
                                                positive=True),
                   damping=damping, description=str(data.get('description', '')), source=source)
        try:
            case.equilibrium()
        except (MachineDataError, ValueError) as exc:
            raise CaseError(f'{source}: no valid detailed equilibrium: {exc}') from None
        return case

    @property
    def n_gen(self) -> int:
        return len(self.machines)

    @property
    def machine_ids(self) -> tuple[int, ...]:
        return self.network.machine_ids

    @property
    def u_min(self) -> np.ndarray:
        return self.network.u_min

    @property
    def u_max(self) -> np.ndarray:
        return self.network.u_max

    def equilibrium(self, machines: list[MachineParams] | None = None,
                    avrs: list[AvrParams] | None = None) -> MultimachineEquilibrium:
        machines = machines or self.machines
        avrs = avrs or self.avrs
        net = self.network
        op = operating_conditions(net)
        idx = net.bus_index
        vt = np.array([op.V[idx[g.bus]] for g in net.generators])
        it = np.conj(op.S_gen / vt)
        x0 = np.zeros((N_STATES, self.n_gen))
        tm = np.zeros(self.n_gen)
        vref = np.zeros(self.n_gen)
        for i, (p, a) in enumerate(zip(machines, avrs)):
            try:
                x0[:, i], tm[i], vref[i], _ = DetailedMachine(p, a).steady_state(vt[i], it[i])
            except MachineDataError as exc:
                raise MachineDataError(f'machine {i + 1}: {exc}') from None
        return MultimachineEquilibrium(x0=x0, Tm=tm, Vref=vref, vt=vt, it=it)

    def make_simulator(self, scenario: Scenario | None = None, h_s: float = 1 / 60,
                       **options) -> 'DetailedMultimachineSimulator':
        return DetailedMultimachineSimulator(self, scenario if scenario is not None else Scenario(),
                                             h_s=h_s, **options)


@dataclass
class _Reduced:
    Z: np.ndarray            # nG x nG: V_G = Z I_G (zero rows/cols of faulted generator buses)
    K: np.ndarray            # (n_tcsc_bus_refs, nG): TCSC bus voltages = K V_G
    y_line: list[complex]    # TCSC line admittances incl. j u


#: the network configuration: the scenario topology with lines as (min, max) (no circuit ids)
_PRE_FAULT = Topology()


class DetailedMultimachineSimulator(DetailedPlantBase):
    """Step API (tcsc_sim.simulator.Simulator) for ``DetailedMultimachineCase``.

    options: ``substeps`` (integration steps per control sample), ``newton_tol``.
    """

    plant_label = 'detailed multimachine plant'

    def __init__(self, case: DetailedMultimachineCase, scenario: Scenario, h_s: float = 1 / 60,
                 substeps: int | None = None, newton_tol: float = 1e-8):
        super().__init__(case, scenario, h_s, substeps, newton_tol)
        net = case.network
        self.net = net
        self.n_gen = case.n_gen
        self.n_tcsc = len(net.tcscs)
        self.machine_ids = case.machine_ids
        self.ref = net.reference
        self.u_min = case.u_min.copy()
        self.u_max = case.u_max.copy()
        machines, avrs = self._overridden(case.machines, case.avrs)
        self.bank = MachineBank(machines, avrs)
        self.eq = case.equilibrium(machines, avrs)
        op = operating_conditions(net)
        self._loads = op.load_admittance
        self._idx = net.bus_index
        self._gen_buses = [g.bus for g in net.generators]
        self._pmods = scenario.of_type(MechanicalPowerModulation)
        self._reduced_cache: dict = {}
        self._rel0 = self.eq.x0[DELTA] - self.eq.x0[DELTA, self.ref]
        #: added to the equilibrium rotor angles at reset (round-off ensembles, tcsc_sim.routines.ensemble)
        self.angle_offset_rad = np.zeros(self.eq.x0.shape[1])
        self._start()

    # ---- scenario ----------------------------------------------------------------------------
    @property
    def n_machines(self) -> int:
        return self.n_gen

    def _check_fault_bus(self, bus: int) -> None:
        if bus not in self._idx:
            raise ScenarioError(f'Fault.bus: unknown bus {bus}; buses: {self.net.bus_numbers}')

    def _check_line_trip(self, where: str, a: int, b: int, circuit: str | None) -> None:
        """(a, b, circuit) opens that circuit, (a, b, None) every circuit between a and b."""
        what = f'{a}-{b}' if circuit is None else f'{a}-{b}:{circuit}'
        if not self.net.circuits(a, b):
            raise ScenarioError(f'{where}: no line {what} in {self.net.name}')
        try:
            keys = self.net.circuit_keys((a, b) if circuit is None else (a, b, circuit))
        except ValueError:
            raise ScenarioError(f'{where}: {self.net.name} has no circuit {circuit!r} between {a} '
                                f'and {b}; circuits: {[ln.ckt for ln in self.net.circuits(a, b)]}') \
                from None
        if {t.circuit_key for t in self.net.tcscs} & set(keys):
            raise ScenarioError(f'{where}: line {what} carries a TCSC and cannot be opened')

    def _check_other_events(self) -> None:
        if self.scenario.of_type(VoltageModulation):
            raise ScenarioError(f'{self.net.name}: VoltageModulation needs an infinite bus; the '
                                'multimachine detailed plant has none')

    def _config(self, topo: Topology) -> Topology:
        out: set[tuple[int, int, str]] = set()
        for key in topo.lines_out:
            out.update(self.net.circuit_keys(key))
        return Topology(topo.faulted, frozenset(out))

    # ---- network (2.40)-(2.44) ---------------------------------------------------------------
    def reduced(self, cfg: Topology, u: np.ndarray) -> _Reduced:
        """Terminal-bus reduction for a topology and TCSC command (cached)."""
        key = (cfg, tuple(float(v) for v in u))
        hit = self._reduced_cache.get(key)
        if hit is not None:
            return hit
        net, idx = self.net, self._idx
        y = build_ybus(net, out_of_service=tuple(cfg.lines_out), shunts=self._loads)
        y_line = []
        for k, t in enumerate(net.tcscs):
            a, b = idx[t.line[0]], idx[t.line[1]]
            du = 1j * u[k]
            y[a, a] += du
            y[b, b] += du
            y[a, b] -= du
            y[b, a] -= du
            y_line.append(1.0 / net.tcsc_line_impedance(net.tcsc_branch(k)) + du)
        grounded = {idx[b] for b in cfg.faulted}
        gen = [idx[b] for b in self._gen_buses]
        live = [i for i, gi in enumerate(gen) if gi not in grounded]
        keep = [gen[i] for i in live]
        drop = [i for i in range(len(idx)) if i not in gen and i not in grounded]
        ykk = y[np.ix_(keep, keep)]
        ydd = y[np.ix_(drop, drop)]
        ydk = y[np.ix_(drop, keep)]
        x_dk = np.linalg.solve(ydd, ydk) if drop else np.zeros((0, len(keep)))
        yred = ykk - y[np.ix_(keep, drop)] @ x_dk
        z = np.zeros((self.n_gen, self.n_gen), dtype=complex)
        z[np.ix_(live, live)] = np.linalg.inv(yred)
        # Voltage of any bus from V_G: generator buses directly, eliminated buses = -x_dk V_keep.
        refs = [b for t in net.tcscs for b in t.line]
        kmat = np.zeros((len(refs), self.n_gen), dtype=complex)
        for r, bus in enumerate(refs):
            bi = idx[bus]
            if bi in grounded:
                continue
            if bi in gen:
                kmat[r, gen.index(bi)] = 1.0
            else:
                kmat[r, live] = -x_dk[drop.index(bi)]
        red = _Reduced(Z=z, K=kmat, y_line=y_line)
        if len(self._reduced_cache) > 64:
            self._reduced_cache.clear()
        self._reduced_cache[key] = red
        return red

    # ---- dynamics ----------------------------------------------------------------------------
    def _tm(self, t: float) -> np.ndarray:
        tm = self.eq.Tm.copy()
        for m in self._pmods:
            if m.machine is None:
                tm += m.value(t)
            else:
                tm[m.machine - 1] += m.value(t)
        return tm

    def _make_rhs(self, cfg: Topology, u: np.ndarray, hold: np.ndarray):
        z = self.reduced(cfg, u).Z
        bank, vref, ng = self.bank, self.eq.Vref, self.n_gen
        tm0 = self.eq.Tm
        has_mod = bool(self._pmods)
        hold = hold.copy()

        def rhs(t: float, x: np.ndarray) -> np.ndarray:
            xs = x.reshape((N_STATES, ng) + x.shape[1:])
            rot = np.exp(1j * (xs[DELTA] - 0.5 * math.pi))
            i_net = (xs[ID] + 1j * xs[IQ]) * rot
            v_dq = (z @ i_net) * np.conj(rot)
            tm = self._tm(t) if has_mod else tm0
            dx = bank.derivatives(xs, v_dq.real, v_dq.imag, tm, vref, hold)
            return dx.reshape(x.shape)

        def jac(t: float, x: np.ndarray, fx: np.ndarray) -> np.ndarray:
            return batched_fd_jacobian(rhs, t, x, fx)

        return rhs, jac

    # ---- step API hooks ----------------------------------------------------------------------
    def _initial_state(self) -> np.ndarray:
        x0 = self.eq.x0.copy()
        x0[DELTA] += self.angle_offset_rad
        return x0.reshape(-1)

    def _zero_command(self) -> np.ndarray:
        return np.zeros(self.n_tcsc)

    def _command(self, u) -> np.ndarray:
        u_arr = np.asarray(u, dtype=float).reshape(-1)
        if u_arr.size != self.n_tcsc or not np.all(np.isfinite(u_arr)):
            raise ValueError(f'{self.case.name} takes {self.n_tcsc} finite command(s) u (p.u.), '
                             f'got {u!r}')
        uc = np.clip(u_arr, self.u_min, self.u_max)
        self.clamped_commands += int(np.any(uc != u_arr))
        return uc

    def _command_key(self, u: np.ndarray) -> tuple:
        return tuple(u)

    def _limiter_hold(self, x: np.ndarray) -> tuple[tuple, np.ndarray]:
        hold = self.bank.limiter_hold(x.reshape(N_STATES, self.n_gen), self.eq.Vref)
        return tuple(hold), hold

    def _no_hold(self) -> np.ndarray:
        return np.zeros(self.n_gen, dtype=bool)

    def _clamp_limits(self, x: np.ndarray) -> bool:
        return self.bank.clamp_limits(x.reshape(N_STATES, self.n_gen))

    # ---- outputs -----------------------------------------------------------------------------
    def outputs(self, cfg: Topology | None = None) -> dict[str, np.ndarray]:
        if cfg is None:
            cfg = self._config_at(self.t_s)
        red = self.reduced(cfg, self.u)
        xs = self.x.reshape(N_STATES, self.n_gen)
        rot = np.exp(1j * (xs[DELTA] - 0.5 * math.pi))
        i_net = (xs[ID] + 1j * xs[IQ]) * rot
        v_net = red.Z @ i_net
        v_tcsc = red.K @ v_net
        return {'i_net': i_net, 'v_net': v_net, 'v_tcsc': v_tcsc, 'y_line': red.y_line,
                'pe': (v_net * np.conj(i_net)).real, 'te': self.bank.electrical_torque(xs)}

    def _sample(self, cfg: Topology, fault_seen: bool) -> Sample:
        out = self.outputs(cfg)
        xs = self.x.reshape(N_STATES, self.n_gen)
        delta = xs[DELTA]
        dref = delta[self.ref]
        others = [i for i in range(self.n_gen) if i != self.ref]
        rel = delta - dref
        if self.lost_at is None and np.max(np.abs(rel - self._rel0)) > math.radians(
                self.case.max_angle_excursion_deg):
            self.lost_at = self.t_s
        ph = np.zeros((self.n_tcsc, 4))
        extra: dict[str, float] = {}
        for k in range(self.n_tcsc):
            va, vb = out['v_tcsc'][2 * k], out['v_tcsc'][2 * k + 1]
            ph[k] = [abs(va), np.angle(va) - dref, abs(vb), np.angle(vb) - dref]
            y = out['y_line'][k]
            y0 = y - 1j * self.u[k]
            extra[f'I_line_pu_{k + 1}'] = float(abs((va - vb) * y))
            extra[f'x_tcsc_pu_{k + 1}'] = float((1.0 / y).imag - (1.0 / y0).imag)
        for i in range(self.n_gen):
            m = i + 1
            extra[f'delta_rad_{m}'] = float(delta[i])
            extra[f'It_pu_{m}'] = float(abs(out['i_net'][i]))
            extra[f'Vt_pu_{m}'] = float(abs(out['v_net'][i]))
            extra[f'EF_pu_{m}'] = float(xs[EF, i])
            extra[f'VR_pu_{m}'] = float(xs[VR, i])
            extra[f'Te_pu_{m}'] = float(out['te'][i])
        return Sample(k=self.k, t_s=self.t_s, rel_angles_rad=rel[others].copy(),
                      speeds_pu=xs[OMEGA].copy(), tcsc_phasors=ph, u_pu=self.u.copy(),
                      electrical_power_pu=out['pe'].copy(),
                      lost_synchronism=self.lost_at is not None, fault_on=fault_seen, extra=extra)

    def state_derivative(self, x: np.ndarray | None = None, u=None) -> np.ndarray:
        u = np.zeros(self.n_tcsc) if u is None else np.asarray(u, dtype=float)
        rhs, _ = self._make_rhs(_PRE_FAULT, u, self._no_hold())
        return rhs(self.t_s, self.x if x is None else x)


# ---- analysis --------------------------------------------------------------------------------

def linearize(case: DetailedMultimachineCase, u=None, eps: float = 1e-6) -> np.ndarray:
    """A = ∂f/∂x (44 × 44) at the equilibrium, pre-fault network, central differences."""
    sim = case.make_simulator(Scenario())
    u = np.zeros(sim.n_tcsc) if u is None else np.asarray(u, dtype=float)
    return sim.state_matrix(u, eps)


def electromechanical_modes(case: DetailedMultimachineCase, min_rotor_share: float = 0.3):
    """Oscillatory modes of the 44-state linearization whose participation is mostly in the
    machines' ω and δ (``tcsc_sim.routines.modes.Mode`` records, by frequency)."""
    ng = case.n_gen
    rotor = tuple(OMEGA * ng + m for m in range(ng)) + tuple(DELTA * ng + m for m in range(ng))
    names = [f'{s}_{m + 1}' for s in STATE_NAMES for m in range(ng)]
    return [m for m in eigen_modes(linearize(case), names, min_freq_hz=1e-9 / (2 * math.pi),
                                   rotor_states=rotor, order='frequency')
            if m.rotor_participation >= min_rotor_share]
