# ismc_node: the integral sliding-mode controller (I-SMC, eq 26 of the paper)
# with the paper's settings: K = 5, lambda = 2, exponent (the paper's alpha) = 0.5, tracking
# eq 28, y_d = 0.3 sin(0.5 t) + 0.2 cos(0.5 t); sliding surface s = e_dot + 2 lambda e + lambda^2 int e.
#
# Every key is a parameter ismc_node declares (`flm param describe ismc_node NAME` or
# `ros2 param describe /ismc_node NAME`); the values are the defaults, written out so this file
# documents the configuration of the paper's runs. Gains and reference can be changed while the
# node runs: `ros2 param set /ismc_node switching_gain 8.0` (a double: write 8.0, not 8).
ismc_node:
  ros__parameters:
    use_sim_time: true          # follow the plant's /clock
    state_topic: flm/joint_states   # feed back the true state (flm/observer/joint_states: estimate)
    diagnostics_period: 1.0     # wall s
    live_rate: 20.0             # samples per sim second copied to flm/live/* for viewers
    switching_gain: 5.0         # K
    lambda: 2.0                 # rad/s
    exponent: 0.5               # |s|^exponent sgn(s)
    law: model                  # equivalent control derived from the model (paper: as printed)
    switching: power            # the paper's K |s|^alpha sgn(s)
    voltage_limit: 1000.0       # V: output clamp (never reached in the paper's cases)
    anti_windup: true
    reference:
      type: paper               # eq 28
      sin_amplitude: 0.3        # rad
      cos_amplitude: 0.2        # rad
      frequency: 0.5            # rad/s
    # nominal model of the equivalent control: Table 1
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
