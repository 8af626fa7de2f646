# The detailed four-machine system (four_machine_detailed) on the network of the first package
# version: the TCSC on line 6-7 with the over-compensating +-0.5 p.u. range (four_machine_tcsc67).
# Kept to compare the Chapter 5 four-machine study (Sec 5.9.4) with that version.
base_case: four_machine_detailed
name: four_machine_detailed_tcsc67
description: four_machine_detailed on the first version's network (TCSC on 6-7, +-0.5 p.u., over-compensating).
network_case: four_machine_tcsc67
