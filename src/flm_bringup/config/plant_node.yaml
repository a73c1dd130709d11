# plant_node: the simulated Quanser SRV02 rotary flexible link with the paper's settings.
#
# Every key is a parameter plant_node declares (`flm param describe plant_node NAME` or
# `ros2 param describe /plant_node NAME` for its meaning and allowed range); the values are the
# defaults, written out so this file documents the configuration of the paper's runs (Table 1 of
# Kumar & Ohri for the model, eq 27 for the disturbance, x(0) = [0.1, 0, 0, 0]), except
# command_timeout: 2.0 s here, against the node's default of 0.5 s (why: at the key).
# Floats are written with a decimal point: a double parameter refuses an integer value.
plant_node:
  ros__parameters:
    # sensors and amplifier: ideal sensors, a 1000 V limit the paper's controllers never reach
    preset: paper
    rate: 1000.0                # Hz: the plant's sample rate (ZOH period 1 ms)
    mode: lockstep              # step only when the command for the current sample is in
    # wall s without a valid command -> 0 V (watchdog). Generous for experiments: in lockstep a
    # trip means coasting at 0 V, so an overloaded machine must not trip it (seen at load 20 on
    # 2 cores with 0.5 s). On a real-time rig use 0.05-0.5.
    command_timeout: 2.0
    resend_period: 0.2          # lockstep: re-send the waiting sample after this long (wall s)
    stop_time: 0.0              # sim s; 0 = run until shut down
    start_paused: false
    diagnostics_period: 1.0     # wall s
    live_rate: 20.0             # samples per sim second copied to flm/live/* for viewers
    initial_state: [0.1, 0.0, 0.0, 0.0]   # [theta, alpha, theta_dot, alpha_dot] (rad, rad/s)
    noise_seed: 0
    deflection_limit: 1.5       # rad: interlock latches 0 V above this
    encoder:
      counts_per_rev: 0         # 0 = ideal encoder
    strain_gauge:
      gain: 1.0
      noise_std: 0.0
    amplifier:
      voltage_limit: 1000.0
    # the simulated link: lumped (the paper's eqs 7-15) or beam (Euler-Bernoulli, assumed modes,
    # docs/beam.md); the beam's settings do nothing for the lumped link. Controllers and observers
    # design on the lumped model whatever the plant simulates, as on a real bench.
    link_model: lumped
    link_modes: 5               # beam: bending modes N (1-8)
    modal_damping: 0.0          # beam: damping ratio zeta of every mode
    gauge_position: 0.0         # beam: strain gauge at x_g from the hub (m), [0, link_length)
    # Table 1: SRV02 with the rotary flexible link, high gear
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
    # eq 27: d_i(t) = 0.02 sin(t) added to each state derivative; `disturbance:=true` in the
    # launch file (or `flm run --disturbance`) switches it on
    disturbance:
      enabled: false
      amplitude: [0.02, 0.02, 0.02, 0.02]
      frequency: [1.0, 1.0, 1.0, 1.0]
      phase: [0.0, 0.0, 0.0, 0.0]
      bias: [0.0, 0.0, 0.0, 0.0]
