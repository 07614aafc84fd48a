"""Using a trained model without its training workdir.

Weights-only exports (`weights`), the serialised eval-mode forward (`export`), tracks of whole
recordings with or without ground truth (`predict`) and real-time inference (`streaming`).
"""

from fdio_jax.inference.export import export_forward, load_exported
from fdio_jax.inference.predict import PredictedTrack, predict_record, predict_to_folder
from fdio_jax.inference.streaming import Emitted, Streamer
from fdio_jax.inference.weights import convert_weights, export_weights, load_weights

__all__ = [
  "Emitted",
  "PredictedTrack",
  "Streamer",
  "convert_weights",
  "export_forward",
  "export_weights",
  "load_exported",
  "load_weights",
  "predict_record",
  "predict_to_folder",
]
