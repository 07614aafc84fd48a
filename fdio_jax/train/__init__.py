"""Training: typed configs, the jitted data-parallel step, orbax checkpoints, the resumable loop."""
