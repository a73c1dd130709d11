# dcsmc_node: the link-damping conventional sliding-mode controller (D-CSMC: C-SMC, eq 23, with
# the link's poles placed on the sliding surface),
# with the paper's gains: K = 5, lambda = 2, exponent 0.5, tracking eq 28.
#
# Every key is a parameter dcsmc_node declares (`flm param describe dcsmc_node NAME` or
# `ros2 param describe /dcsmc_node NAME`); the values are the defaults, written out so this file
# documents the configuration (`flm table --extended --ros` gives each row's values on top).
# Gains and reference can be changed while the node runs:
# `ros2 param set /dcsmc_node switching_gain 8.0` (a double: write 8.0, not 8).
dcsmc_node:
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
    damping:
      link_frequency: 0.0       # rad/s of the link poles on the surface; 0 = open-loop sqrt(D - A)
      link_damping: 0.7         # damping ratio of the link poles on the surface
      start_on_surface: true    # dismc: s = 0 at the first sample (no reaching phase)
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
