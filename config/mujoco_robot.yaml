# The practical preset's scheme on the MuJoCo one-link robot, through ros2_control-shaped topics
# (docs/robot.md): mujoco_plant publishes /joint_states and takes /effort_controller/commands, and
# robot_adapter stands in the plant's place for the observer, diagnoser and controller.
# Offline (ftc-sim, ftc-calibrate, ftc-montecarlo) the same plant_sim section gives the same robot.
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
    kappa: [16.7, 4.9, 2.8, 0.15]
    theta_max: 1.1
    state_bound: 1.0e+6
    loop_nodes: [robot_adapter, observer, diagnoser, controller]

plant_sim:
  ros__parameters:
    model: mujoco_one_link
    mjcf: one_link_other.xml      # its own friction (viscous and dry), armature and motor: not (52)'s
    joint: joint1
    initial_state: [2.0, -0.2, 0.3]
    noise_amplitude: 0.5          # on the position, as plant_sim: 0.5 sin(500 t)
    noise_frequency: 500.0
    noise_phase: 0.0
    fault_enabled: true
    fault_time: 20.0
    actuator_bias: 5.0            # from t = 20 s the joint gets 5 N m more than the motor's torque
    actuator_loss: 0.0
    joint_states_topic: /joint_states
    command_topic: /effort_controller/commands

robot_adapter:
  ros__parameters:
    joint_states_topic: /joint_states
    joint: joint1
    measurement_field: position
    measurement_scale: 1.0
    command_topic: /effort_controller/commands
    command_joints: [joint1]
    command_scale: 1.0            # the motor's input v per unit of u (u = v / W, W = 1)
    publish_clock: false          # the simulator publishes /clock

observer:
  ros__parameters:
    initial_filter: 0.0
    initial_estimate: [0.5, 0.5, -0.2, 0.3]
    theta_amplitude: [0.1, 0.1, 0.05]             # 1 + 0.1 cos t, 1 + 0.1 sin t, 1 + 0.05 cos t
    theta_frequency: [1.0, 1.0, 1.0]
    theta_phase: [1.5707963267948966, 0.0, 1.5707963267948966]
    lambda_1: [1.5, 1.5, 1.5]
    lambda_2: [3.0, 3.0, 3.0]
    lambda_3: [0.5, 0.5, 0.5, 0.5]
    lambda_4: [10.0, 10.0, 10.0, 10.0]
    chi_1: 0.01
    chi_2: 1000.0
    rbf_centers: [4.0, 3.0, 2.0, 1.0, 0.0, -1.0, -2.0, -3.0, -4.0, -5.0]
    rbf_width: [0.1, 0.1, 0.1]
    fault_rbf_width: 3.0

diagnoser:
  ros__parameters:
    window: 1.0
    max_window: 10.0
    arm_time: 5.0
    # P_th = sup of P after arm_time over 40 randomised fault-free runs, produced by
    #   ftc-calibrate --params config/practical.yaml --runs 40 --seed 1
    # (the tests check fresh draws with other seeds). The paper's 0.04 is on another scale of e0.
    threshold: 0.001962
    # the comparison detector (P of y - xhat1, no output filter), calibrated by the same command
    raw_threshold: 0.52939

controller:
  ros__parameters:
    rho: [1.05, 0.4, 55.0, 0.1]
    dsc_lambda: [0.25, 0.15, 0.075]
