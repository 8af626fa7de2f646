# The IEEE 39-bus (New England) system on the bundled PSS/E files, classical model, with three
# TCSCs on provisionally chosen lines.
#
# Sources of every value:
#   network and solved operating point: psse/ieee39.raw (MATPOWER data/case39.m, BSD-3-Clause;
#     branches with a tap ratio are CW = CZ = CM = 1 transformers); machine data psse/ieee39.dyr
#     and the RAW MBASE / ZSORCE (IEEE PES TR-18 (2015) as transcribed in OpenIPSL, BSD-3-Clause,
#     NewEngland39 machine data; on 100 MVA they give Athay et al. (1979) H and x'd). Provenance
#     details: the block after the RAW file's Q record, each DYR record's comment and
#     docs/psse-import.md. Converted by tcsc_sim.psse.convert: machines 1..10 in RAW generator
#     order (buses 30..39), the swing bus 31 is the slack and its machine (2) the reference;
#     Newton-Raphson from the RAW set-points (PG, VS), loads as constant admittances at the
#     solved voltages (equal to MATPOWER's solution within 1e-7 p.u., test/test_real_grids.py).
#   TCSCs: PROVISIONAL placement by a quick sensitivity check, not by the placement study (which
#     will rank the candidate lines by their authority over the critical contingencies and may
#     move them). Check: on every non-transformer line a TCSC rated 50 % capacitive / 20 %
#     inductive (docs/tcsc-placement.md), and the largest change of a machine's accelerating power
#     relative to the centre of inertia at the equilibrium when the TCSC goes to its full
#     capacitive bound (max_i |dPe_i - M_i sum(dPe)/sum(M)|, p.u. on 100 MVA). Ranking (top 6):
#     16-19 0.370, 1-2 0.369, 23-24 0.280, 26-29 0.267, 21-22 0.258, 8-9 0.182. The three first,
#     in three different corridors, are used: 16-19 (gens 33/34 into bus 16), 1-2 (the tie of the
#     New York equivalent, gen 39, to the system) and 23-24 (gens 35/36 into bus 16).
#     Nominal compensation 0 (the published network is the operating point).
# The DYR holds GENROU records; the bundled case runs the classical reduction (H, D, X'd), the
# model its TCSC ratings and studies were written for (`--dynamics full`: the standard models).
dynamics: classical
psse:
  raw: psse/ieee39.raw
  dyr: psse/ieee39.dyr
name: ieee39
description: IEEE 39-bus New England system, classical machines, provisional TCSCs on lines 16-19, 1-2 and 23-24 rated 50 % capacitive / 20 % inductive.
tcscs:
  - line: 16-19
    compensation: {capacitive_max: 0.5, inductive_max: 0.2}
  - line: 1-2
    compensation: {capacitive_max: 0.5, inductive_max: 0.2}
  - line: 23-24
    compensation: {capacitive_max: 0.5, inductive_max: 0.2}
