# Four-machine system of Appendix B with every machine as the detailed 11-state model + IEEE Type I
# AVR (44 states; Sec. 2.3, §5.9.4). Loaded by tcsc_sim.plants.detailed_multimachine.DetailedMultimachineCase.
#
# Fields (all optional except model):
#   network_case: the classical case that supplies the network, loads, power flow, M, D, x'd and the
#             TCSC (line, u range, sign of u): default four_machine (TCSC in line 3-7, u in [-0.5, 0.3333],
#             u added to the line's series admittance as j*u, (2.62)). Bus numbers are Appendix B's.
#   machine / avr: overrides of the Appendix A machine / AVR data (before scaling).
#   scale_to_xd_prime: true = multiply every Appendix A reactance and resistance of machine i by
#             x'd_i / x'd_A (x'd_A = 0.24482) so that x'd_i is Appendix B's and the time constants
#             stay Appendix A's.
#   damping:  appendix_b (D_i (omega_i - 1) added to (2.30)) | none.
#   integration: substeps = implicit-trapezoid steps per control sample.
#   loss_of_synchronism: max_angle_excursion_deg: a relative (q-axis) angle moving more than this
#             from its pre-fault value is a loss of synchronism.
model: multimachine_detailed
name: four_machine_detailed
description: Appendix B network and power flow, Appendix A machines scaled to Appendix B x'd, IEEE Type I AVRs.
network_case: four_machine
machine: {}
avr: {VRmax: 5.0, VRmin: -5.0}   # Appendix A: +-2.0 leaves machine 1 (EF0 = 2.95) no equilibrium
scale_to_xd_prime: true
damping: appendix_b
integration: {substeps: 16}
loss_of_synchronism: {max_angle_excursion_deg: 180.0}
