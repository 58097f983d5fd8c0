# Paper-searched preset: the paper's example (config/paper.yaml: plant, noise, disturbances, gain
# perturbations, fault, lambda_2, chi, the RBF centres) with l, kappa, rho, the DSC lambdas, lambda_1,
# lambda_3/4 and the psi width found by ftc-design --search from the paper's printed constants, in one
# run (docs/design-search.md), rounded to four significant digits:
#   ftc-design --params config/paper.yaml --search --trials 150 --seed 1 --duration 20 --out found.yaml
# It fails the first inequality after (37) (no set that runs can meet it) and lambda_3i lambda_4i > (n + 7)/4
# (docs/design-search.md).
/**:
  ros__parameters:
    use_sim_time: true
    dt: 0.001
    order: 3
    lockstep: true
    duration: 40.0
    ftc_enabled: true
    gamma0: 1.0
    l: 1.0
    kappa: [7.207, 14.98, 6.8, 7.41]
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
    lambda_1: [1.813, 2.518, 1.05]                # the paper's 2/3 fails (18), lambda_1i > 1
    lambda_2: [3.0, 3.0, 3.0]
    lambda_3: [0.8151, 0.4631, 1.395, 1.658]
    lambda_4: [1.352, 0.8358, 1.484, 0.3131]
    chi_1: 0.01
    chi_2: 1000.0
    rbf_centers: [4.0, 3.0, 2.0, 1.0, 0.0, -1.0, -2.0, -3.0, -4.0, -5.0]
    rbf_width: [0.1, 0.1, 0.1]
    fault_rbf_width: 4.59                         # the paper's 0.1: the FTC law (51) changes nothing

diagnoser:
  ros__parameters:
    window: 1.0
    max_window: 10.0
    arm_time: 5.0
    # P_th = sup of P after arm_time over 100 randomised fault-free runs, plus 25 %, produced by
    #   ftc-calibrate --params config/paper_searched.yaml --runs 100 --seed 1 --margin 0.25
    # (the tests check fresh draws with other seeds)
    threshold: 0.0192542
    # the comparison detector (P of y - xhat1, no output filter), calibrated by the same command
    raw_threshold: 0.675919

controller:
  ros__parameters:
    rho: [1.809, 4.323, 1.808, 0.6566]
    dsc_lambda: [0.6982, 0.4711, 0.0005746]
