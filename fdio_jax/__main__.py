import sys

from fdio_jax.cli import main

sys.exit(main())
