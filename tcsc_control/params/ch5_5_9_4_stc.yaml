# Chapter 5.9.4: four-machine detailed model, 2-cycle fault at generator 4, relative-angle feedback, 4th-order models, one-step controller (yref = first measurement = pre-fault point).
# ros2 run tcsc_wac tcsc_simulator --ros-args --params-file <this file>   (and tcsc_stc_controller, tcsc_recorder)
tcsc_simulator:
  ros__parameters:
    case: four_machine_detailed
    fault_bus: 4
    fault_cycles: 2.0
    fault_at_s: 0.0
    trip_line: ''
    duration_s: 15.0
    h_s: 0.0
    mode: lockstep
    command_timeout_s: 2.0
    watchdog_samples: 30
tcsc_stc_controller:
  ros__parameters:
    case: four_machine_detailed
    fault_bus: 4
    fault_cycles: 2.0
    fault_at_s: 0.0
    trip_line: ''
    duration_s: 15.0
    h_s: 0.0
    policy: stc
    use_sim_time: true
    signals:
    - rel_angle:0
    - rel_angle:1
    - rel_angle:2
    order: 4
    theta0:
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 1.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    - 0.0
    q0: 10.0
    controller: one_step
    horizon: 1
    rho1: 0.5
    compensation: 1.0
    deadzone_eps: 0.0001
tcsc_recorder:
  ros__parameters:
    use_sim_time: true
    output: bags/ch5_5_9_4_stc
    overwrite: false
