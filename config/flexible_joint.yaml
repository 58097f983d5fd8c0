# Flexible-joint preset: a single-link robot with a flexible joint (n = 4) and an actuator fault
# (docs/presets.md, docs/models.md). l, kappa, rho, the DSC lambdas, lambda_1, lambda_3/4 and the psi
# width were found by ftc-design --search (docs/design-search.md), in rounds starting from a
# hand-written draft (--trials 100 --seed 1 --duration 10, then 300/2/20, 300/3/20, 200/4/24,
# 200/5/24, 120/6/40), and last, with the |u| limit of the model's torque_limit (100 N m), from the
# previous preset:
#   ftc-design --params config/flexible_joint.yaml --search --trials 150 --seed 1 --duration 40
/**:
  ros__parameters:
    use_sim_time: true
    dt: 0.001
    order: 4
    lockstep: true
    duration: 40.0
    ftc_enabled: true
    gamma0: 1.0
    l: 1.775
    kappa: [2.284, 3.56, 5.259, 0.6218, 0.008036]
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
    lambda_1: [1.05, 1.678, 1.05, 1.364]
    lambda_2: [3.0, 3.0, 3.0, 3.0]
    lambda_3: [0.5952, 0.1272, 0.1088, 0.9082, 0.6752]
    lambda_4: [411.6, 204.3, 1939.0, 113.5, 1016.0]
    chi_1: 0.01
    chi_2: 3000.0                 # fault-network gain: with 1000 FTC barely moves x1 here
    rbf_centers: [4.0, 3.0, 2.0, 1.0, 0.0, -1.0, -2.0, -3.0, -4.0, -5.0]
    rbf_width: [0.1, 0.1, 0.1, 0.1]
    fault_rbf_width: 17.6          # a wide psi: with 3 the FTC law (51) changes nothing here

diagnoser:
  ros__parameters:
    window: 1.0
    max_window: 10.0
    arm_time: 8.0
    # P_th = sup of P after arm_time over 100 randomised fault-free runs, plus 25 % (P has a longer
    # tail here than for the one-link robot), produced by
    #   ftc-calibrate --params config/flexible_joint.yaml --runs 100 --seed 1 --margin 0.25
    # (the calibration runs keep law (30) whatever the file's threshold; the tests check fresh draws
    # with other seeds)
    threshold: 0.0781116
    raw_threshold: 0.407322

controller:
  ros__parameters:
    rho: [0.7209, 1.017, 37.96, 138.0, 0.01618]
    dsc_lambda: [0.3974, 0.5168, 0.3225, 0.002631]
