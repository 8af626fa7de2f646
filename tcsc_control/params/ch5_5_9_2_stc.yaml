# Chapter 5.9.2: STC with armature-current feedback (retuned bounds b1 in [0.1, 0.5], c1 in [-3, -1], compensation 2; the published settings lose synchronism on this plant, see docs/chapter5-stc.md).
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
    - extra:It_pu
    order: 2
    theta0:
    - 0.0
    - 0.0
    - 1.0
    - 0.0
    - -1.5
    - 0.0
    q0: 2.0
    param_bounds:
    - b1:0.1:0.5
    - c1:-3:-1
    controller: two_step
    horizon: 2
    rho1: 6.0
    compensation: 2.0
    deadzone_eps: 0.0001
    prefilter:
    - 0.2
    - 0.05
    yref:
    - 0.8193517588234307
tcsc_recorder:
  ros__parameters:
    use_sim_time: true
    output: bags/ch5_5_9_2_stc
    overwrite: false
