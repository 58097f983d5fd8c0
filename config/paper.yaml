# Paper preset: the one-link robot example's numbers exactly as printed (docs/presets.md).
# It cannot run: the observer error matrix l*A of (14) is not Hurwitz and the control gains
# l^(2i+2) kappa_i^2 theta_max^2 reach about 1e8. `ftc-design --params config/paper.yaml` says why,
# and `ftc-sim` stops it with the divergence guard (exit code 3).
/**:
  ros__parameters:
    use_sim_time: true
    dt: 0.001
    order: 3
    lockstep: true
    duration: 40.0
    ftc_enabled: true
    gamma0: 1.0
    l: 5.0
    kappa: [5.0, 8.0, 10.0, 15.0]
    theta_max: 1.1
    state_bound: 1.0e+6

plant_sim:
  ros__parameters:
    model: one_link_robot
    initial_state: [2.0, -0.2, 0.3]
    noise_amplitude: 0.5          # d_sigma0 = gamma0 * 0.5 sin(500 t)
    noise_frequency: 500.0
    noise_phase: 0.0
    disturbance_amplitude: [1.0, 1.0, 0.5]        # cos(500 t), sin(450 t), 0.5 sin(450 t)
    disturbance_frequency: [500.0, 450.0, 450.0]
    disturbance_phase: [1.5707963267948966, 0.0, 0.0]
    fault_enabled: true
    fault_time: 20.0
    fault_bias: 5.0               # eta = 5 + 0.3 sin(x1 + x2 + x3)
    fault_amplitude: 0.3

observer:
  ros__parameters:
    initial_filter: 0.0
    initial_estimate: [0.5, 0.5, -0.2, 0.3]
    theta_amplitude: [0.1, 0.1, 0.05]             # 1 + 0.1 cos t, 1 + 0.1 sin t, 1 + 0.05 cos t
    theta_frequency: [1.0, 1.0, 1.0]
    theta_phase: [1.5707963267948966, 0.0, 1.5707963267948966]
    lambda_1: [0.6666666666666666, 0.6666666666666666, 0.6666666666666666]   # 2/3 as printed; (18) asks > 1
    lambda_2: [3.0, 3.0, 3.0]
    lambda_3: [1.0, 1.0, 1.0, 1.0]               # not given in the paper (docs/scheme.md, our reading of the gaps)
    lambda_4: [3.0, 3.0, 3.0, 3.0]
    chi_1: 0.01
    chi_2: 1000.0
    rbf_centers: [4.0, 3.0, 2.0, 1.0, 0.0, -1.0, -2.0, -3.0, -4.0, -5.0]
    rbf_width: [0.1, 0.1, 0.1]
    fault_rbf_width: 0.1

diagnoser:
  ros__parameters:
    window: 1.0
    max_window: 10.0
    arm_time: 5.0
    threshold: 0.04
    raw_threshold: 0.04

controller:
  ros__parameters:
    rho: [5.0, 6.0, 3.0, 2.0]
    dsc_lambda: [0.8, 0.5, 0.001]
