# msbs parameters: preset paper-sim, scenario none, controller dfcf
# Written by msbs run --write-params (tests/test_nodes.py checks the shipped files
# in msbs_bringup/config against the core tables).
plant:
  ros__parameters:
    preset: paper-sim
    lockstep: false
    executor: events
    thread_priority: 0
    lock_memory: false
    cpu_dma_latency: -1
    lockstep_timeout: 0.5
    duration: 0.0
    wait_for: ''
    control_period: 0.0005
    mass: 0.071
    rod_length: 0.096
    rod_radius: 0.005
    remanence: 0.6
    turns: 250
    coil_radius: 0.2
    coil_distance: 0.24
    coil_mode: anti-series
    inductance: 0.048
    resistance: 0.5
    u_max: 110.0
    i_max: 50.0
    x0: 0.125
    substeps: 2
    disturbance: none
    disturbance_amplitude: 0.3
    disturbance_start: 1.0
    disturbance_period: 2.0
    disturbance_duty: 0.5
    disturbance_hold: 0.005
    disturbance_seed: 7
    aero_ramp: 0.5
    aero_buffet: 0.05
    aero_buffet_hz: 20.0
    current_noise: 0.01
    sensor_seed: 1
ccd_sensor:
  ros__parameters:
    preset: paper-sim
    lockstep: false
    executor: events
    thread_priority: 0
    lock_memory: false
    cpu_dma_latency: -1
    ccd_noise: 2.0e-06
    ccd_resolution: 2.5e-06
    ccd_latency: 0
    ccd_dropout: 0.0
    sensor_seed: 1
    control_period: 0.0005
disturbance_estimator:
  ros__parameters:
    preset: paper-sim
    lockstep: false
    executor: events
    thread_priority: 0
    lock_memory: false
    cpu_dma_latency: -1
    estimator: td
    r0: 2000.0
    h: 0.0005
    h0_factor: 1.0
    accel_cutoff: 5.0
    leso_bandwidth: 400.0
    leso_filter_cutoff: 0.0
    control_period: 0.0005
    mass: 0.071
    rod_length: 0.096
    rod_radius: 0.005
    remanence: 0.6
    turns: 250
    coil_radius: 0.2
    coil_distance: 0.24
    coil_mode: anti-series
controller:
  ros__parameters:
    preset: paper-sim
    lockstep: false
    executor: events
    thread_priority: 0
    lock_memory: false
    cpu_dma_latency: -1
    stale_timeout: 2.0
    target: 0.12
    k_p: 500.0
    k_i: 150.0
    k_d: 50.0
    k_c: 4.5
    r_hat: 0.5
    d_cutoff: 100.0
    i_ref_limit: 50.0
    compensation: voltage
    k_m: 90.0
    k_m_current: 1.0
    control_period: 0.0005
    u_max: 110.0
    mass: 0.071
    rod_length: 0.096
    rod_radius: 0.005
    remanence: 0.6
    turns: 250
    coil_radius: 0.2
    coil_distance: 0.24
    coil_mode: anti-series
