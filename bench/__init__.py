"""flm_ros benchmark suite: each figure against the plain baseline a user would write, same run."""
