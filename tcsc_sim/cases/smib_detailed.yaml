# Detailed SMIB of Chapter 5 (Sec. 2.2, Appendix A): 11-state current-space machine + IEEE Type I
# AVR, two parallel lines to the infinite bus, the TCSC in line 0 (the one that stays in service).
# Loaded by tcsc_sim.plants.detailed_smib.DetailedSmibCase. Bus 1 = generator terminal, bus 2 = infinite bus;
# `trip_line: [1, 2]` opens the plain parallel line.
#
# Fields (all optional except model):
#   machine:  overrides of Appendix A machine data (xd, xq, xF, xad, xaq, xkD, xkQ, ra, rF, rkD, rkQ,
#             M, D, omega_b). D (default 0) adds D(omega - 1) to (2.30); the text has none.
#   avr:      overrides of Appendix A AVR data (KA, KE, KF, TA, TE, TF, TR, VRmax, VRmin). Vref is not
#             an input: it is computed so that the operating point is an exact equilibrium,
#             Vref = Vt0 + KE*EF0/KA (Appendix A prints 1.0; here 1.0045).
#   lines:    each line re + j(xe - xc0): r_pu, x_pu (xe), xc_pu (nominal series capacitor xc0).
#   tcsc:     max_compensation c_max: xc in [0, c_max*xe]. u (incremental series susceptance of the
#             TCSC line, u > 0 = more compensation) maps to x_net = 1/(1/(xe - xc0) + u), so
#             u in [1/xe - 1/(xe - xc0), 1/((1 - c_max) xe) - 1/(xe - xc0)] = [-0.6667, +1.6667].
#   operating_point: terminal p_pu, q_pu (lagging > 0), vt_pu with both lines in service, u = 0.
#             The dissertation does not print the Chapter 5 point. This one is heavily loaded for the
#             Appendix A exciter (EF0 = 1.79 of the VRmax = 2.0 ceiling; delta0 = 62.4 deg, q-axis) and makes
#             the 7-cycle terminal fault cleared by opening line 1-2 lose synchronism without control
#             (CCT 0.1047 s = 6.28 cycles, see docs/detailed-machines.md).
#   integration: substeps = implicit-trapezoid steps per control sample (default 16, i.e. 1.04 ms at
#             h = 1/60 s).
model: smib_detailed
name: smib_detailed
description: Chapter 5 SMIB, Appendix A 10 kVA laboratory machine with IEEE Type I AVR, two TCSC lines.
machine: {}
avr: {}
lines: {r_pu: 0.04, x_pu: 1.0, xc_pu: 0.4}
tcsc: {max_compensation: 0.7}
operating_point: {p_pu: 0.8, q_pu: 0.1, vt_pu: 1.0}
integration: {substeps: 16}
