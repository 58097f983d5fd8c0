# Flexible-joint preset: a single-link robot with a flexible joint (n = 4) and an actuator fault
# (docs/presets.md, docs/models.md). Draft constants; see the header of the found file.
/**:
  ros__parameters:
    use_sim_time: true
    dt: 0.001
    order: 4
    lockstep: true
    duration: 40.0
    ftc_enabled: true
    gamma0: 1.0
    l: 1.0
    kappa: [16.7, 6.0, 4.0, 1.0, 0.1]
    theta_max: 1.1
    state_bound: 1.0e+6

plant_sim:
  ros__parameters:
    model: flexible_joint
    link_inertia: 1.0
    motor_inertia: 1.0
    joint_stiffness: 1.0
    link_mgl: 1.0
    torque_fault_bias: 1.0
    torque_fault_amplitude: 0.3
    fault_rise_time: 0.2
    initial_state: [0.5, 0.0, -0.479425538604203, 0.0]     # at rest, q1 = q2 = 0.5 rad
    noise_amplitude: 0.1
    noise_frequency: 500.0
    noise_phase: 0.0
    disturbance_amplitude: [0.05, 0.05, 0.1, 0.2]
    disturbance_frequency: [500.0, 450.0, 450.0, 400.0]
    disturbance_phase: [1.5707963267948966, 0.0, 0.0, 0.0]
    fault_enabled: true
    fault_time: 20.0
    fault_bias: 0.0               # unused by this model (its fault is torque_fault_*)
    fault_amplitude: 0.0

observer:
  ros__parameters:
    initial_filter: 0.0
    initial_estimate: [0.0, 0.0, 0.0, 0.0, 0.0]
    theta_amplitude: [0.1, 0.1, 0.05, 0.05]
    theta_frequency: [1.0, 1.0, 1.0, 1.0]
    theta_phase: [1.5707963267948966, 0.0, 1.5707963267948966, 0.0]
    lambda_1: [1.5, 1.5, 1.5, 1.5]
    lambda_2: [3.0, 3.0, 3.0, 3.0]
    lambda_3: [0.5, 0.5, 0.5, 0.5, 0.5]
    lambda_4: [10.0, 10.0, 10.0, 10.0, 10.0]
    chi_1: 0.01
    chi_2: 1000.0
    rbf_centers: [4.0, 3.0, 2.0, 1.0, 0.0, -1.0, -2.0, -3.0, -4.0, -5.0]
    rbf_width: [0.1, 0.1, 0.1, 0.1]
    fault_rbf_width: 3.0

diagnoser:
  ros__parameters:
    window: 1.0
    max_window: 10.0
    arm_time: 8.0
    threshold: 0.01
    raw_threshold: 0.5

controller:
  ros__parameters:
    rho: [1.05, 0.4, 5.0, 5.0, 0.1]
    dsc_lambda: [0.25, 0.15, 0.1, 0.075]
