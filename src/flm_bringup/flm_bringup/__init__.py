"""flm_bringup."""
