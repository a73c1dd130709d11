"""The plain baselines: what a user would write without flm_ros (solve_ivp loop, bare rclpy)."""
