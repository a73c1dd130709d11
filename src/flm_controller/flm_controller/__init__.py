"""flm_controller."""
