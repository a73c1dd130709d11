# observer_node: the state observer between plant and controller (`flm table --extended --ros`
# runs its observer rows with it): it estimates [theta, alpha, theta_dot, alpha_dot] from the
# encoder and strain gauge (flm/measured_joint_states) and the applied voltage, and publishes
# flm/observer/joint_states, which a controller started with state_topic:=flm/observer/joint_states
# feeds back.
#
# Every key is a parameter observer_node declares (`flm param describe observer_node NAME` or
# `ros2 param describe /observer_node NAME`); the values are the defaults, written out so this
# file documents the configuration (`flm table --extended --ros` gives each row's values on top).
observer_node:
  ros__parameters:
    rate: 1000.0                # Hz: must be the plant's rate
    diagnostics_period: 1.0     # wall s
    live_rate: 20.0             # samples per sim second copied to flm/live/* for viewers
    observer:
      type: kalman              # kalman (steady-state, ZOH model) or super_twisting
      # kalman
      encoder_noise_std: 0.0004428221104087446   # rad: q/sqrt(12) of 4096 counts/rev
      gauge_noise_std: 0.0005   # rad: the bench preset's strain gauge
      process_noise: [0.001, 0.001]   # rad/s^2/sqrt(Hz) on [theta_ddot, alpha_ddot]
      disturbance_state: true   # estimate a lumped input disturbance (V) as a random walk
      disturbance_noise: 0.001  # V/sqrt(s)
      # super_twisting
      st_lipschitz: [0.3, 0.3]  # rad/s^2: bound on the unexplained acceleration of [theta, alpha]
      st_lambda1: 1.5           # gain on |e|^(1/2) sgn(e) = st_lambda1 sqrt(L)
      st_lambda0: 1.1           # gain on sgn(e) = st_lambda0 L
      st_model: true            # the nominal model as drift (false: model-free differentiator)
    # nominal model: Table 1
    j_eq: 0.0026                # kg m^2
    j_link: 0.0038              # kg m^2
    b_eq: 0.004                 # N m s/rad
    eta_g: 0.9
    eta_m: 0.69
    k_g: 70.0
    k_t: 0.00767                # N m/A
    k_m: 0.00767                # V s/rad
    r_m: 2.6                    # ohm
    k_stiff: 1.3522             # N m/rad
    link_mass: 0.065            # kg
    link_length: 0.42           # m
