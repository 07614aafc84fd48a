"""The study tooling behind ``fdio compare --results`` and ``fdio compare --cross``.

Kept apart from the library's evaluation (`fdio_jax.eval`): it reads the committed run folders of a
study (results/<study>/<run>/), groups them by model over seeds (`reproduction`: the paper's Table I
beside this project's runs) or by training data and held-out split (`cross_dataset`), and writes the
study's tables and figures.
"""
