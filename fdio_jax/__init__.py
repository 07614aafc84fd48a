"""fdio_jax: Frequency Decomposed Inertial Odometry in JAX/Flax.

Layers, bottom up: `ops` (pure jnp kernels) -> `models` (Flax NNX modules and the model zoo) ->
`data` (readers, frames, windows, grain pipeline, simulator) -> `train` (configs, jitted step,
checkpoints) -> `eval` (integrator, metrics, reports) -> `cli` (the `fdio` command).
"""

__version__ = "0.1.0"
