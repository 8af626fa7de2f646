# The four-machine system with the TCSC of the first package version: on the weak tie 6-7
# (r = 2.5, x = 20 p.u.) with u in [-0.5, 0.5] p.u. added to its series admittance (2.62). This range
# over-compensates the line: at u = +0.049 its net series susceptance vanishes and at u = +0.5 the
# line is capacitive (X_net = -2.2 p.u.); at u = -0.5 it is compensated by 91 %. No TCSC does that;
# the case is kept, explicitly, to compare with the results of that version (docs/tcsc-placement.md).
base_case: four_machine
name: four_machine_tcsc67
description: Appendix B four-machine system, TCSC on line 6-7 with the over-compensating +-0.5 p.u. range of the first version.
tcscs:
  - line: [6, 7]
    u_min: -0.5
    u_max: 0.5
    nominal_compensation_pu: 0.0
    allow_overcompensation: true
    overcompensation_reason: >-
      comparison with the first package version, whose placement on the weak tie 6-7 was chosen
      by control authority, not by physics
