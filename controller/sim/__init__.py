"""Offline runs: scenarios (TOML), scripted obstacle motions, the kinematic plant, the run."""
