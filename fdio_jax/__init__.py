"""fdio_jax: Frequency Decomposed Inertial Odometry in JAX/Flax.

Layers, bottom up; each imports only those before it:
`ops` (pure jnp kernels: depthwise convs, the Laplacian split, the selective scan) ->
`models` (Flax NNX modules and the model zoo) ->
`data` (readers, frames, windows, grain pipeline, simulator) ->
`eval` (integrator, metrics, alignments, reports; it scores velocities and never imports the
trainer) ->
`train` (configs, state, jitted step, checkpoints, the loop, a workdir's evaluation) ->
`cli` (the `fdio` command). `errors` and `array_types` sit beside them all.
"""

import importlib.metadata

# The version is pyproject.toml's, read from the installed distribution's metadata.
__version__ = importlib.metadata.version("fdio_jax")
