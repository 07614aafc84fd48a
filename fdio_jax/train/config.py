"""Deprecated: the experiment config moved to `fdio_jax.config`.

It now sits below training, evaluation and inference, which all read it. This alias keeps presets
written against the old path loading for one release, with a DeprecationWarning; import from
`fdio_jax.config` instead.
"""

import warnings

from fdio_jax.config import *  # noqa: F403
from fdio_jax.config import __all__  # noqa: F401

warnings.warn(
  "fdio_jax.train.config is deprecated: import from fdio_jax.config",
  DeprecationWarning,
  stacklevel=2,
)
