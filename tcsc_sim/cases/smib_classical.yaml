# Chapter 3 classical single-machine infinite-bus system with a series TCSC (Sec. 2.4, Sec. 3.7).
# E∠δ --jX'd-- [1] --jXt-- [2] --TCSC (-jXc)-- [3] --jXe-- [4] infinite bus V∠0.
# Be = 1/(X'd + Xt + Xe - Xc_nominal) = 1/3; the TCSC range 0-100 % of Xe gives
# u ∈ [-0.04762, 0.06667] p.u.; Tm = E V Be sin(δe) = 0.252795 (computed when Tm is omitted).
name: smib_classical
model: smib_classical
description: Chapter 3 SMIB (Sec 3.7), classical model (3.12)-(3.13); D varies per study
omega_b: 377.0
network:
  xd_prime: 2.0     # X'd, direct-axis transient reactance
  xt: 0.5           # transformer
  xe: 1.0           # line
  xc_nominal: 0.5   # equilibrium capacitor reactance (50 % of Xe)
machine:
  M: 3.25           # inertia, s
  D: 0.5            # damping (3.7.1, 3.7.2, 3.7.4); 3.7.3 overrides it to -1.91
  E: 1.0            # internal voltage
  delta_e_deg: 50.0
infinite_bus:
  V: 0.99
tcsc:
  compensation_min: 0.0   # fraction of Xe
  compensation_max: 1.0
