"""flm_plant."""
