"""fdio_jax: Frequency Decomposed Inertial Odometry in JAX/Flax.

Layers, bottom up; each imports only those before it:
`ops` (pure jnp kernels: depthwise convs, the Laplacian split, the selective scan, O(2) frames,
quaternions and SO(3)) ->
`models` (Flax NNX modules and the model zoo) ->
`data` (readers, frames, windows, grain pipeline, simulator; the config's data section, splits) ->
`filter` (the stochastic-cloning EKF after TLIO, as pure functions; its config section) ->
`eval` (integrator, metrics, alignments, a model scored on a split, reports; the eval section) ->
`config` (the experiment config: every section, presets, overrides) ->
`inference` (weights folders, jax.export, predict, the Streamer) ->
`train` (state, jitted step, checkpoints, the loop, a workdir) ->
`studies` (the committed studies' tables) ->
`cli` (the `fdio` command). `errors`, `array_types`, `choices`, `config_fields` and
`metrics_log` sit beside them all.
"""

import importlib.metadata

# The version is pyproject.toml's, read from the installed distribution's metadata.
__version__ = importlib.metadata.version("fdio_jax")
