"""Using a trained model without its training workdir: weights-only exports (`weights`) and the
serialised eval-mode forward (`export`)."""

from fdio_jax.inference.export import export_forward, load_exported
from fdio_jax.inference.weights import export_weights, load_weights

__all__ = ["export_forward", "export_weights", "load_exported", "load_weights"]
