# Chapter 4 contingency gen3_3c (3-cycle fault at generator 3 terminals, no line switching),
# controller policy 'none'; the dissertation's controller settings on the bundled TCSC (line 3-7, u in [-0.5, 1/3], h = 1 cycle).
# ros2 run tcsc_wac tcsc_simulator --ros-args --params-file <this file>   (and the controller, recorder)
tcsc_simulator:
  ros__parameters:
    case: four_machine
    fault_bus: 3
    fault_cycles: 3.0
    fault_at_s: 0.0
    trip_line: ''
    duration_s: 10.0
    h_s: 0.0
    mode: lockstep
    command_timeout_s: 2.0
    watchdog_samples: 30
tcsc_coordinated_controller:
  ros__parameters:
    case: four_machine
    fault_bus: 3
    fault_cycles: 3.0
    fault_at_s: 0.0
    trip_line: ''
    duration_s: 10.0
    h_s: 0.0
    policy: none
    use_sim_time: true
tcsc_recorder:
  ros__parameters:
    use_sim_time: true
    output: bags/ch4_gen3_3c_none
    overwrite: false
