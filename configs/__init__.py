"""The training presets, installed with the package as `fdio_jax.presets`.

Each ``NAME.py`` defines ``get_config()`` (an `fdio_jax.config.ExperimentConfig`) and states
its command, hardware and expected result; ``fdio train --config NAME`` finds one by name from
anywhere, and ``--config path/to/file.py`` runs any other file.
"""
