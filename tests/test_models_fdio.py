"""FDIO and its ablations: shapes, finiteness, no retracing, train/eval modes.

Also the FDE block's band routing, checked against its definition.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from baselines_helpers import abstract_model, abstract_output
from flax import nnx

from fdio_jax import ops
from fdio_jax.errors import ConfigError
from fdio_jax.models import MODEL_NAMES, build_model
from fdio_jax.models.fdio import FDE, FDIOConfig, silence_branch
from fdio_jax.models.summary import count_params

FDIO_NAMES = ("fdio", "fdio_conv_only", "fdio_mamba_only")
# Two stages (the paper has four: test_models_full_width.py runs them) hold every part of the model,
# a stage transition included, at a fraction of the eager tests' op-by-op compilation.
SMALL = dict(widths=(8, 16), depths=(1, 1))


@nnx.jit
def apply(model, x):
  """Jitted forward that carries state updates (BatchNorm statistics, dropout RNG) back."""
  return model(x)


def windows(b=3, t=200, seed=0):
  return jnp.asarray(np.random.default_rng(seed).normal(size=(b, t, 6)), jnp.float32)


def test_registry_lists_fdio_and_ablations():
  assert set(FDIO_NAMES) <= set(MODEL_NAMES)


@pytest.mark.parametrize("name", FDIO_NAMES)
def test_full_width_model_has_the_papers_widths_and_output_shape(name):
  model = abstract_model(name)
  assert model.config.widths == (64, 128, 256, 512)
  y = abstract_output(model)
  assert y.shape == (2, 2) and y.dtype == jnp.float32


def test_ablations_drop_the_other_branch():
  n_full, n_conv, n_mamba = (count_params(abstract_model(n, **SMALL)) for n in FDIO_NAMES)
  assert n_conv < n_full and n_mamba < n_full
  assert abstract_model("fdio_conv_only", **SMALL).stages[0].layers[0].fde.mixer is None
  assert abstract_model("fdio_mamba_only", **SMALL).stages[0].layers[0].fde.msc is None


@pytest.mark.parametrize("name", FDIO_NAMES)
def test_forward_and_backward_are_finite(name):
  # The values are the PyTorch twins' (test_models_torch_twins.py); here, that both passes run.
  model = build_model(name, **SMALL)
  model.eval()
  x = windows()
  y = apply(model, x)
  assert y.shape == (3, 2) and np.all(np.isfinite(y)) and float(jnp.abs(y).max()) > 0

  model.train()
  target = jnp.ones((3, 2))
  grads = nnx.jit(nnx.grad(lambda m: m.loss(x, target)[0]))(model)
  leaves = jax.tree.leaves(grads)
  assert leaves and all(np.all(np.isfinite(g)) for g in leaves)
  assert sum(float(jnp.abs(g).sum()) for g in leaves) > 0


def test_no_retracing_for_a_repeated_shape():
  model = build_model("fdio", **SMALL)
  model.eval()
  graphdef, state = nnx.split(model)
  traces = []

  @jax.jit
  def forward(state, x):
    traces.append(x.shape)
    return nnx.merge(graphdef, state)(x)

  for seed in range(3):
    forward(state, windows(seed=seed)).block_until_ready()
  assert len(traces) == 1


def test_eval_is_deterministic_and_per_window():
  model = build_model("fdio", **SMALL)
  model.eval()
  x = windows(4)
  np.testing.assert_array_equal(apply(model, x), apply(model, x))
  # Eval-mode BatchNorm uses running statistics: a window's output ignores its batch-mates.
  np.testing.assert_allclose(apply(model, x[:1]), apply(model, x)[:1], atol=1e-5)


def test_train_mode_differs_only_through_dropout_and_batch_statistics():
  # Without dropout and with LayerNorm, nothing depends on the mode.
  model = build_model("fdio", norm="layer", dropout=0.0, **SMALL)
  x = windows()
  model.train()
  y_train = apply(model, x)
  model.eval()
  np.testing.assert_allclose(apply(model, x), y_train, atol=1e-6)

  # With dropout, two training calls differ; eval calls do not.
  model = build_model("fdio", norm="layer", dropout=0.5, **SMALL)
  model.train()
  assert not np.allclose(apply(model, x), apply(model, x))
  model.eval()
  np.testing.assert_array_equal(apply(model, x), apply(model, x))

  # With BatchNorm, a training call updates the running statistics; an eval call does not.
  model = build_model("fdio", dropout=0.0, **SMALL)
  stats = lambda m: jax.tree.leaves(nnx.state(m, nnx.BatchStat))
  before = [np.asarray(s) for s in stats(model)]
  model.eval()
  apply(model, x)
  assert all(np.array_equal(a, b) for a, b in zip(before, stats(model)))
  model.train()
  apply(model, x)
  assert not all(np.array_equal(a, b) for a, b in zip(before, stats(model)))


def test_unknown_model_and_field_are_clear_errors():
  from fdio_jax.errors import ConfigError

  with pytest.raises(ConfigError, match="unknown model"):
    build_model("fdio_xl")
  with pytest.raises(ConfigError, match="no config field"):
    build_model("fdio", width=3)


def test_mambavision_quirks_reproduce_the_public_code():
  from fdio_jax.models.mamba import MambaVisionMixer

  quirky = MambaVisionMixer(16, mambavision_quirks=True, rngs=nnx.Rngs(0))
  assert quirky.conv_x.bias is None and quirky.conv_z.bias is None
  np.testing.assert_array_equal(quirky.dt_proj.bias[...], 0.0)  # the dt initialisation is undone
  assert float(jnp.std(quirky.dt_proj.kernel[...])) < 0.03  # trunc_normal(0.02)
  quirky.dt_proj.bias[...] = jnp.full((8,), 0.3)
  # The intended form with the same weights, zero conv biases and the dt bias doubled.
  intended = MambaVisionMixer(16, rngs=nnx.Rngs(1))
  for name in ("in_proj", "x_proj", "out_proj"):
    getattr(intended, name).kernel[...] = getattr(quirky, name).kernel[...]
  for name in ("conv_x", "conv_z"):
    getattr(intended, name).kernel[...] = getattr(quirky, name).kernel[...]
    getattr(intended, name).bias[...] = jnp.zeros((8,))
  intended.dt_proj.kernel[...] = quirky.dt_proj.kernel[...]
  intended.dt_proj.bias[...] = jnp.full((8,), 0.6)
  x = windows(2, 20)[..., :6].repeat(3, axis=-1)[..., :16]
  np.testing.assert_allclose(quirky(x), intended(x), atol=1e-5)
  assert not np.allclose(quirky(x), MambaVisionMixer(16, rngs=nnx.Rngs(0))(x), atol=1e-3)


def test_fde_routes_the_high_band_to_msc_and_the_low_band_to_the_mixer():
  # FDE(X) = Conv(Concat[MSC(X_H), Mamba(LayerNorm(X_L))]), rebuilt from the ops and the block's
  # own sub-modules: a block that swapped the bands (or the concat order) would not match.
  config = FDIOConfig()
  fde = FDE(16, config, rngs=nnx.Rngs(0))
  x = jnp.asarray(np.random.default_rng(0).normal(size=(2, 50, 16)), jnp.float32)
  kernel = fde.fusion.conv.kernel[...]
  assert kernel.shape == (1, 32, 16)  # the pointwise fusion conv: one matmul over channels

  @nnx.jit  # both sides compiled (one program) instead of op by op
  def block_and_definition(fde, x):
    low, high = ops.laplacian_split(x, kernel_size=config.lp_kernel, stride=config.lp_stride)
    mean, var = jnp.mean(low, -1, keepdims=True), jnp.var(low, -1, keepdims=True)
    low_normed = (low - mean) / jnp.sqrt(var + 1e-5)  # the fresh LayerNorm: scale 1, bias 0
    fused = jnp.concatenate([fde.msc(high), fde.mixer(low_normed)], axis=-1)
    return fde(x), fused @ fde.fusion.conv.kernel[0] + fde.fusion.conv.bias[None, None]

  got, expected = block_and_definition(fde, x)
  assert float(jnp.abs(expected).max()) > 0.1
  np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("frame", ["heading_agnostic", "canonical"])
@pytest.mark.parametrize("branch, part", [("conv", "msc"), ("mamba", "mixer")])
def test_a_silenced_branch_no_longer_reaches_the_output(branch, part, frame):
  model = build_model("fdio", frame=frame, frame_width=8, **SMALL)
  model.eval()
  x = windows()
  full = np.asarray(apply(model, x))
  quiet = silence_branch(model, branch)
  silenced = np.asarray(apply(quiet, x))
  np.testing.assert_array_equal(apply(model, x), full)  # the original is untouched
  assert np.abs(silenced - full).max() > 1e-4
  # Whatever the silenced branch computes inside no longer matters: scrambling its first layer
  # (the MSC depthwise bank, the mixer's in_proj) leaves the output as it was.
  for stage in (quiet.backbone if frame == "canonical" else quiet).stages:
    for block in stage.layers:
      first = block.fde.msc.convs[0] if part == "msc" else block.fde.mixer.in_proj
      first.kernel[...] = first.kernel[...] * 3.0 + 1.0
  np.testing.assert_allclose(apply(quiet, x), silenced, rtol=1e-6, atol=1e-7)


def test_silencing_a_branch_an_ablation_lacks_is_a_config_error():
  with pytest.raises(ConfigError, match="no conv branch"):
    silence_branch(build_model("fdio_mamba_only", **SMALL), "conv")
  with pytest.raises(ConfigError, match="only FDIO-family"):
    silence_branch(build_model("ronin_resnet18"), "mamba")
