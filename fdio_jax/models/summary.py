"""Size and cost of a model: trainable parameters and FLOPs per window from XLA's cost analysis."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax.models.base import eval_copy
from fdio_jax.models.registry import MODEL_NAMES, build_model, build_model_from_config, model_config


def count_params(model: nnx.Module) -> int:
  """Number of trainable parameters (nnx.Param leaves; batch statistics are not counted)."""
  return int(sum(p.size for p in jax.tree.leaves(nnx.state(model, nnx.Param))))


def mflops_per_window(name: str, **overrides) -> float:
  """MFLOPs of one eval-mode forward pass of the named model on one (1, window, in_channels) window.

  `forward_mflops` of the model built from ``model_config(name, **overrides)``.

  `overrides` are fields of the model's config, ``window`` among them (200 by default). Loops are
  unrolled for the count (`scan_unroll=True` where the model has it: FDIO's selective scans, the
  LSTMs of RNIN-VIO, CTIN and Tartan IMU) because the cost analysis counts a while-loop body once,
  whatever its trip count.
  """
  fields = {f.name for f in dataclasses.fields(model_config(name))}
  if "scan_unroll" in fields:
    overrides.setdefault("scan_unroll", True)
  config = model_config(name, **overrides)
  return forward_mflops(build_model_from_config(config), config.window, config.in_channels)


def forward_mflops(model: nnx.Module, window: int, in_channels: int) -> float:
  """MFLOPs of one eval-mode forward pass of `model` on one (1, window, in_channels) window.

  Counted by XLA's cost analysis of the compiled forward (CPU here). For a model as it is rather
  than as its config builds it, e.g. RepViT's fused inference form (`repvit.reparameterize`). A
  loop the model does not unroll (``scan_unroll``) is counted once, whatever its trip count.
  """
  graphdef, state = nnx.split(eval_copy(model))
  forward = lambda state, x: nnx.merge(graphdef, state)(x)
  x = jax.ShapeDtypeStruct((1, window, in_channels), jnp.float32)
  cost = jax.jit(forward).lower(state, x).compile().cost_analysis()
  if isinstance(cost, (list, tuple)):  # older jax returned one dict per computation
    cost = cost[0]
  return float(cost["flops"]) / 1e6


def model_table(names: tuple[str, ...] = MODEL_NAMES) -> list[dict]:
  """One row per model: name, trainable parameters, MFLOPs per (1, 200, 6) window."""
  return [
    {"name": n, "params": count_params(build_model(n)), "mflops": mflops_per_window(n)}
    for n in names
  ]
