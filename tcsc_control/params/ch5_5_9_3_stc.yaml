# Chapter 5.9.3: STC with rotor-speed feedback, published settings.
# ros2 run tcsc_wac tcsc_simulator --ros-args --params-file <this file>   (and tcsc_stc_controller, tcsc_recorder)
tcsc_simulator:
  ros__parameters:
    case: smib_detailed
    fault_bus: 1
    fault_cycles: 7.0
    fault_at_s: 0.0
    trip_line: 1-2
    duration_s: 10.0
    h_s: 0.0
    mode: lockstep
    command_timeout_s: 2.0
    watchdog_samples: 30
tcsc_stc_controller:
  ros__parameters:
    case: smib_detailed
    fault_bus: 1
    fault_cycles: 7.0
    fault_at_s: 0.0
    trip_line: 1-2
    duration_s: 10.0
    h_s: 0.0
    policy: stc
    use_sim_time: true
    signals:
    - speed:0
    order: 2
    theta0:
    - 0.0
    - 0.0
    - 1.0
    - 0.0
    - -1.5
    - 0.0
    q0: 100.0
    param_bounds:
    - b1:0.1:2
    - c1:-3:-0.1
    controller: two_step
    horizon: 2
    rho1: 0.025
    compensation: 10.0
    deadzone_eps: 0.0001
    yref:
    - 1.0
tcsc_recorder:
  ros__parameters:
    use_sim_time: true
    output: bags/ch5_5_9_3_stc
    overwrite: false
