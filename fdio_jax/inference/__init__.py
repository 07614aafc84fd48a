"""Using a trained model without its training workdir: weights-only exports (`weights`)."""

from fdio_jax.inference.weights import export_weights, load_weights

__all__ = ["export_weights", "load_weights"]
