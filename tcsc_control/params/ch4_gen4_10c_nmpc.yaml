# Chapter 4 contingency gen4_10c (10-cycle fault at generator 4 terminals, no line switching),
# controller policy 'nmpc'; the dissertation's controller settings on the bundled TCSC (line 3-7, u in [-0.5, 1/3], h = 1 cycle).
# ros2 run tcsc_wac tcsc_simulator --ros-args --params-file <this file>   (and the controller, recorder)
tcsc_simulator:
  ros__parameters:
    case: four_machine
    fault_bus: 4
    fault_cycles: 10.0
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
    fault_bus: 4
    fault_cycles: 10.0
    fault_at_s: 0.0
    trip_line: ''
    duration_s: 10.0
    h_s: 0.0
    policy: nmpc
    use_sim_time: true
    rho: 0.025
    v:
    - 1.0
    - 1.0
    - 10.0
    w:
    - 100.0
    - 100.0
    - 100.0
    horizon: 4
    max_iter: 10
    minimizer_mode: clip
tcsc_recorder:
  ros__parameters:
    use_sim_time: true
    output: bags/ch4_gen4_10c_nmpc
    overwrite: false
