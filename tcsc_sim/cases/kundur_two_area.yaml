# Kundur's two-area, four-machine, eleven-bus system on the bundled PSS/E files, classical model,
# with two TCSCs in the tie corridor.
#
# Sources of every value:
#   network, operating point, machines: psse/kundur_two_area.raw and .dyr (P. Kundur, "Power System
#     Stability and Control", 1994, Example 12.6, pp. 813-814; the provenance block after the RAW
#     file's Q record and each DYR record's comment name the value's origin; cross-checked against
#     MATPOWER case11kundur.m, BSD). Converted by tcsc_sim.psse.convert (docs/psse-import.md):
#     machines 1..4 = G1..G4 in RAW generator order, H and D on 900 MVA -> M = 2 H * 9, D * 9 on
#     100 MVA, x'd = X'd of the GENROU record (0.3 on 900 MVA = 0.0333 p.u.); the swing bus 3
#     (G3) is the slack and machine 3 the reference; the power flow is Newton-Raphson from the RAW
#     set-points (PG, VS; VA = -6.8 deg at bus 3), loads as constant admittances at its voltages.
#     Example 12.6 has KD = 0: the classical machines have no damping (D = 0).
#   TCSCs: this package's choice, not Kundur's. One TCSC in circuit 1 of each tie double circuit
#     (7-8 and 8-9, 110 km each, r + jx = 0.011 + j0.11 p.u. per circuit), rated by the planner's
#     range of docs/tcsc-placement.md: up to 50 % of the circuit's reactance capacitive, 20 %
#     inductive (vernier), at nominal compensation 0 so that the network as published is the
#     operating point; tcsc_sim.grid.tcsc_rating converts this to u in [-8.48, 1.48] p.u.
#     (100 MVA base) per TCSC.
# The DYR holds GENROU records; the bundled case runs the classical reduction (H, D, X'd), the
# model its TCSC ratings and studies were written for (`--dynamics full`: the standard models).
dynamics: classical
psse:
  raw: psse/kundur_two_area.raw
  dyr: psse/kundur_two_area.dyr
name: kundur_two_area
description: Kundur two-area system (Example 12.6), classical machines, TCSCs in tie circuits 7-8:1 and 8-9:1 rated 50 % capacitive / 20 % inductive.
tcscs:
  - line: 7-8:1
    compensation: {capacitive_max: 0.5, inductive_max: 0.2}
  - line: 8-9:1
    compensation: {capacitive_max: 0.5, inductive_max: 0.2}
