# Four-machine, eight-bus system of the dissertation's Appendix B; Chapter 4 and §5.9.4.
# "Main features of the Northwest American power system" (ref. [32]). Per-unit on the system base.
#
# Fields (model: multimachine_classical, loaded by tcsc_sim.case.ClassicalMultimachineCase):
#   buses:       list of bus numbers (or {bus, name}).
#   lines:       {from, to, r_pu (>= 0, default 0), x_pu (> 0), b_pu (total charging, default 0)};
#                one entry per circuit (ckt, default '1'; parallel circuits are separate entries;
#                transformers, end shunts, bus shunts and the other real-grid fields: docs/grid-models.md).
#                The printed data are the network as
#                operated, i.e. with the TCSC at its nominal compensation (nominal_compensation_pu: 0).
#   loads:       {bus, p_pu, q_pu} consumed power (the power-flow schedule). The dynamics use constant
#                admittances y = -conj(S)/|V|^2 with S the injection the network gives at the
#                initialization voltages (for Appendix B these differ from the printed loads by
#                <= 7e-5 p.u.), so the initial state is an exact equilibrium.
#   generators:  in machine order (machine 1 first): {bus, M (= 2H, s), D, xd_prime, p_pu (scheduled,
#                PV buses), v_pu (scheduled terminal voltage)}.
#   reference_machine: 1-based; the reference of the relative angles (and the power-flow slack bus
#                unless slack_bus is given).
#   tcscs:       {line: [from, to], rating, nominal_compensation_pu}. u is the incremental series
#                susceptance of (2.62): Yr4(u) = Yr4(0) + j u Fr4, i.e. the branch admittance of the line
#                becomes y_line + j u (u < 0 = capacitive compensation, u > 0 inductive; at u = -B_line
#                the net series reactance would reach zero). The rating is either
#                compensation: {capacitive_max, inductive_max} (fractions of the line reactance,
#                converted to u bounds) or u_min, u_max; bounds that over-compensate the line are
#                refused unless allow_overcompensation: true with an overcompensation_reason
#                (tcsc_sim/grid/tcsc_rating.py, docs/tcsc-placement.md). "from"/"to" fix the order of
#                the TCSC bus phasors.
#   powerflow:   optional solution {bus, v_pu, angle_deg}; with initialization: given (the default when
#                present) E and Pm are computed from it (E = V + j x'd conj(S/V), Pm = Re S).
#   initialization: given | solved (Newton-Raphson power flow of the schedule).
#   stability_region: Omega_x, {rel_angle_deg: [lo, hi] (delta_i - delta_ref), speed_pu: [lo, hi]
#                (1 + omega_i - omega_ref)}, checked on the non-reference machines.
#   omega_b (rad/s), f_hz.
model: multimachine_classical
name: four_machine
description: Appendix B four-machine eight-bus system; TCSC in line 3-7 (gen 3's link), rated 20 % capacitive / 20 % inductive.
omega_b: 377.0
f_hz: 60.0
buses: [1, 2, 3, 4, 5, 6, 7, 8]
lines:
  - {from: 1, to: 5, r_pu: 0.0, x_pu: 0.25}
  - {from: 2, to: 6, r_pu: 0.9, x_pu: 3.65}
  - {from: 3, to: 7, r_pu: 0.0, x_pu: 0.5}
  - {from: 4, to: 8, r_pu: 0.0, x_pu: 0.1}     # OCR ".0000E+00+11000E+00"; X = 0.1 fits the flows
  - {from: 5, to: 6, r_pu: 1.0, x_pu: 2.4}
  - {from: 6, to: 7, r_pu: 2.5, x_pu: 20.0}
  - {from: 7, to: 8, r_pu: 1.12, x_pu: 4.368}
  - {from: 6, to: 8, r_pu: 1.0, x_pu: 1.0}
loads:                                          # printed injections S = -(p + j q)
  - {bus: 5, p_pu: 0.816, q_pu: 0.0}
  - {bus: 6, p_pu: 0.089, q_pu: -0.089}
  - {bus: 7, p_pu: 0.711, q_pu: 0.0}
  - {bus: 8, p_pu: 0.222, q_pu: -0.05}
generators:
  - {bus: 1, M: 290.0, D: 10.0, xd_prime: 0.3236, v_pu: 1.0}
  - {bus: 2, M: 2.95, D: 0.5, xd_prime: 0.3236, p_pu: 0.03, v_pu: 0.9999809}
  - {bus: 3, M: 5.0, D: 2.0, xd_prime: 0.3236, p_pu: 0.698, v_pu: 1.0}
  - {bus: 4, M: 3.95, D: 1.0, xd_prime: 0.346, p_pu: 0.1319998, v_pu: 1.0}
reference_machine: 1
tcscs:                                          # the TCSC on line 3-7 (docs/tcsc-placement.md)
  - line: [3, 7]
    compensation: {capacitive_max: 0.2, inductive_max: 0.2}   # u in [-0.5, +0.3333] p.u.
    nominal_compensation_pu: 0.0
initialization: given
powerflow:                                      # Appendix B printed solution
  - {bus: 1, v_pu: 1.0, angle_deg: 0.0}
  - {bus: 2, v_pu: 0.9999809, angle_deg: -52.7222}
  - {bus: 3, v_pu: 1.0, angle_deg: -50.3162}
  - {bus: 4, v_pu: 1.0, angle_deg: -71.6452}
  - {bus: 5, v_pu: 0.9627064, angle_deg: -16.2619}
  - {bus: 6, v_pu: 0.9772128, angle_deg: -59.1333}
  - {bus: 7, v_pu: 0.9334257, angle_deg: -72.2792}
  - {bus: 8, v_pu: 0.9905243, angle_deg: -72.4146}
stability_region:                               # Omega_x of Chapter 4
  rel_angle_deg: [-150.0, 50.0]
  speed_pu: [0.99, 1.01]
