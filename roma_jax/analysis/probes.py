"""Linear probes of object-patch encoders (paper Table 1) and their controls.

Metrics (NumPy only): `average_precision` (as sklearn's average_precision_score),
`mean_average_precision` (one-vs-rest over the classes present), `accuracy`, and
`exact_duplicate_rate` (held-out patches with a byte-identical training patch).

Probes (optax L-BFGS, or Adam): a softmax probe for the category and a logistic probe per binary
state; the weight decay (an L2 penalty 0.5 wd |W|^2) is chosen from a small grid on a
validation part carved out of the training part by episode. "State given type": for each
state, only the samples whose type can have the state and shows both values in the
training part; the probe sees the type one-hot next to the features.

Feature maps (`FEATURE_MAPS`): mean patch brightness (and its std), raw pixels / 255,
the agent's object encoder (agent.networks.ConvEncoder of a network preset) and a small
CNN at random initialisation, and a small CNN / MLP trained with supervision (category
and states) on the training part, early-stopped on the validation part: the learnable
ceiling. `probe_all` runs them all on a (train, test) split of a PatchDataset.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Optional, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from roma_jax.agent import networks
from roma_jax.analysis import patch_data
from roma_jax.analysis.patch_data import PatchDataset
from roma_jax.env import objects as O


# ---------------------------------------------------------------------------- metrics
def average_precision(scores, labels) -> float:
  """Binary AP = sum_n (R_n - R_{n-1}) P_n over the distinct score thresholds, highest
  first (sklearn's average_precision_score). NaN when there is no positive."""
  scores = np.asarray(scores, np.float64).reshape(-1)
  labels = np.asarray(labels).reshape(-1).astype(bool)
  if scores.shape != labels.shape:
    raise ValueError(f"scores {scores.shape} and labels {labels.shape} differ in shape")
  positives = labels.sum()
  if positives == 0:
    return float("nan")
  order = np.argsort(-scores, kind="stable")
  s, y = scores[order], labels[order]
  tp = np.cumsum(y)
  # The last index of each run of equal scores: one threshold per distinct score.
  last = np.r_[np.nonzero(np.diff(s))[0], len(s) - 1]
  tp = tp[last]
  precision = tp / (last + 1)
  recall = tp / positives
  return float(np.sum(np.diff(np.r_[0.0, recall]) * precision))


def per_class_average_precision(scores, labels, classes: Optional[Sequence[int]] = None):
  """{class: AP} one-vs-rest, scores [M, C], labels int [M]; over `classes` (default the
  classes with a positive in `labels`)."""
  scores = np.asarray(scores)
  labels = np.asarray(labels)
  if classes is None:
    classes = np.unique(labels)
  return {int(c): average_precision(scores[:, c], labels == c) for c in classes}


def mean_average_precision(scores, labels, classes: Optional[Sequence[int]] = None,
                           weighted: bool = False) -> float:
  """Mean one-vs-rest AP over the classes with a positive in `labels` (or `classes`);
  `weighted`: each class weighted by its number of positives (sklearn's "weighted")."""
  labels = np.asarray(labels)
  per_class = {c: a for c, a in per_class_average_precision(scores, labels, classes).items()
               if np.isfinite(a)}
  if not per_class:
    return float("nan")
  weights = [np.sum(labels == c) if weighted else 1.0 for c in per_class]
  return float(np.average(list(per_class.values()), weights=weights))


def accuracy(scores, labels) -> float:
  """Fraction of rows whose highest score is at the label, scores [M, C], labels [M]."""
  return float(np.mean(np.argmax(np.asarray(scores), axis=1) == np.asarray(labels)))


def _row_keys(patches) -> np.ndarray:
  a = np.ascontiguousarray(np.asarray(patches).reshape(len(patches), -1))
  return a.view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).reshape(-1)


def exact_duplicate_rate(train_patches, test_patches) -> float:
  """Fraction of `test_patches` with a byte-identical patch among `train_patches`."""
  if len(test_patches) == 0:
    return float("nan")
  if np.asarray(train_patches).shape[1:] != np.asarray(test_patches).shape[1:]:
    raise ValueError(f"patch shapes differ: {np.asarray(train_patches).shape[1:]} vs "
                     f"{np.asarray(test_patches).shape[1:]}")
  return float(np.mean(np.isin(_row_keys(test_patches), _row_keys(train_patches))))


def distinct_count(patches) -> int:
  """Number of distinct (byte-identical) patches."""
  return int(len(np.unique(_row_keys(patches))))


# ---------------------------------------------------------------------------- probes
@dataclasses.dataclass(frozen=True)
class ProbeConfig:
  """How a linear probe is fitted. L-BFGS by default: on raw legacy pixels full-batch Adam
  needed ~5000 steps to reach the test accuracy (0.95) that 300 L-BFGS steps reach, and
  400 minibatch Adam steps stopped at 0.84 (the probe under-fitted, not the data)."""
  optimizer: str = "lbfgs"         # "lbfgs" (full batch) | "adam"
  steps: int = 300                 # optimizer steps per fit
  learning_rate: float = 5e-2      # adam only, cosine-decayed to 0 over `steps`
  batch_size: Optional[int] = None  # adam only: minibatch size (None: full batch)
  weight_decays: tuple = (0.0, 1e-5, 1e-4, 1e-3)   # the grid (L2 coefficient)
  validation_fraction: float = 0.2  # of the training episodes

  def __post_init__(self):
    if self.optimizer not in OPTIMIZERS:
      raise ValueError(f"Unknown probe optimizer {self.optimizer!r}; valid optimizers: "
                       f"{', '.join(OPTIMIZERS)}")


OPTIMIZERS = ("lbfgs", "adam")


@functools.partial(jax.jit, static_argnames=("kind", "num_out", "optimizer", "steps",
                                             "learning_rate", "batch_size"))
def _fit_grid(x, y, w, wds, key, kind: str, num_out: int, optimizer: str, steps: int,
              learning_rate: float, batch_size: int):
  """Linear maps fitted for every row of weight decays `wds` [G, C] (one per output
  column) at once: (W [G, D, C], b [G, C])."""
  m, d = x.shape

  def loss_fn(params, xb, yb, wb, wd):
    logits = xb @ params["W"] + params["b"]
    if kind == "softmax":
      data = jnp.mean(optax.softmax_cross_entropy_with_integer_labels(logits, yb))
    else:   # independent logistic regressions, one per column, weighted per sample
      bce = optax.sigmoid_binary_cross_entropy(logits, yb)
      data = jnp.sum(jnp.sum(wb * bce, 0) / jnp.maximum(jnp.sum(wb, 0), 1.0))
    return data + 0.5 * jnp.sum(wd * params["W"] ** 2)   # wd [C]: one per column

  def fit_lbfgs(wd):
    f = lambda p: loss_fn(p, x, y, w, wd)
    # Backtracking (Armijo) line search: on raw legacy pixels as accurate as optax's
    # default zoom search and ~1.4x faster.
    opt = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(
        max_backtracking_steps=15, store_grad=True))
    value_and_grad = optax.value_and_grad_from_state(f)

    def step(carry, _):
      params, state = carry
      value, grad = value_and_grad(params, state=state)
      updates, state = opt.update(grad, state, params, value=value, grad=grad, value_fn=f)
      return (optax.apply_updates(params, updates), state), None

    params = dict(W=jnp.zeros((d, num_out)), b=jnp.zeros((num_out,)))
    (params, _), _ = jax.lax.scan(step, (params, opt.init(params)), None, length=steps)
    return params["W"], params["b"]

  def fit_adam(wd):
    opt = optax.adam(optax.cosine_decay_schedule(learning_rate, steps))

    def step(carry, k):
      params, state = carry
      if batch_size >= m:
        xb, yb, wb = x, y, w
      else:
        rows = jax.random.choice(k, m, (batch_size,), replace=False)
        xb, yb, wb = x[rows], y[rows], w[rows]
      grads = jax.grad(loss_fn)(params, xb, yb, wb, wd)
      updates, state = opt.update(grads, state, params)
      return (optax.apply_updates(params, updates), state), None

    params = dict(W=jnp.zeros((d, num_out)), b=jnp.zeros((num_out,)))
    (params, _), _ = jax.lax.scan(step, (params, opt.init(params)),
                                  jax.random.split(key, steps))
    return params["W"], params["b"]

  return jax.vmap(fit_lbfgs if optimizer == "lbfgs" else fit_adam)(wds)


def _standardize(train_x, *others):
  mean = train_x.mean(0)
  std = train_x.std(0)
  std = np.where(std > 1e-6, std, 1.0)
  return [((a - mean) / std).astype(np.float32) for a in (train_x,) + others]


def fit_linear(x, y, kind: str, num_out: int, config: ProbeConfig = ProbeConfig(),
               weights=None, seed: int = 0, weight_decays=None):
  """Linear maps (W [G, D, C], b [G, C]), one per weight decay of config's grid, or per row
  of `weight_decays` [G, C] (a decay per output column).

  kind "softmax": y int [M] in 0..num_out-1; "logistic": y [M, num_out] in {0, 1} with
  optional per-sample weights [M, num_out] (0 drops a sample from that column)."""
  if kind not in ("softmax", "logistic"):
    raise ValueError(f"Unknown probe kind {kind!r}; valid kinds: softmax, logistic")
  x = jnp.asarray(x, jnp.float32)
  if kind == "softmax":
    y = jnp.asarray(y, jnp.int32)
    w = jnp.ones((len(x), 1), jnp.float32)
  else:
    y = jnp.asarray(y, jnp.float32)
    w = jnp.ones_like(y) if weights is None else jnp.asarray(weights, jnp.float32)
  if weight_decays is None:
    weight_decays = np.repeat(np.asarray(config.weight_decays, np.float32)[:, None],
                              num_out, 1)
  return _fit_grid(x, y, w, jnp.asarray(weight_decays, jnp.float32),
                   jax.random.PRNGKey(seed), kind, num_out, config.optimizer, config.steps,
                   config.learning_rate, min(config.batch_size or len(x), len(x)))


def _scores(params, x, index=None):
  w, b = params
  if index is None:
    return np.asarray(jnp.einsum("md,gdc->gmc", x, w) + b[:, None, :])
  return np.asarray(x @ w[index] + b[index])


def _log_softmax(logits):
  """Log class probabilities: one-vs-rest APs rank by these, not by raw logits (a logit
  of class c is not monotone in p(c) across samples)."""
  return np.asarray(jax.nn.log_softmax(jnp.asarray(logits), axis=-1))


def eligible_types(category, state, num_types: int = O.NUM_TYPES, type_mask=None):
  """bool [num_types]: the types (of `type_mask`, if given) for which the state takes both
  values among the samples."""
  category = np.asarray(category)
  state = np.asarray(state, bool)
  pos = np.bincount(category[state], minlength=num_types) > 0
  neg = np.bincount(category[~state], minlength=num_types) > 0
  ok = pos & neg
  return ok if type_mask is None else ok & np.asarray(type_mask, bool)


def probe_features(train: PatchDataset, test: PatchDataset, train_x, test_x,
                   config: ProbeConfig = ProbeConfig(), seed: int = 0) -> dict:
  """Linear probes of the features `train_x` [M, D] / `test_x` of `train` / `test`.

  Returns category accuracy and mAP on `test`, per-state AP given type, their mean
  (state_given_type_map) and the chosen weight decays. The weight decay is chosen on a
  validation part of `train` (by episode); the probe is then refitted on all of `train`
  at the chosen decay (per state for the states).
  """
  train_x = np.asarray(train_x, np.float32).reshape(len(train), -1)
  test_x = np.asarray(test_x, np.float32).reshape(len(test), -1)
  fit_mask = patch_data.episode_split_mask(train.episode, 1.0 - config.validation_fraction,
                                           seed)
  val_mask = ~fit_mask
  num_types = O.NUM_TYPES
  out = dict(feature_dim=int(train_x.shape[1]))

  # Category: softmax over the types.
  xf, xv = _standardize(train_x[fit_mask], train_x[val_mask])
  grid = fit_linear(xf, train.category[fit_mask], "softmax", num_types, config, seed=seed)
  val_scores = _log_softmax(_scores(grid, xv))
  val_map = [mean_average_precision(s, train.category[val_mask]) for s in val_scores]
  best = int(np.nanargmax(val_map))
  xt, xs = _standardize(train_x, test_x)
  full = fit_linear(xt, train.category, "softmax", num_types, config, seed=seed,
                    weight_decays=np.full((1, num_types), config.weight_decays[best]))
  test_scores = _log_softmax(_scores(full, xs, 0))
  out.update(category_accuracy=accuracy(test_scores, test.category),
             category_map=mean_average_precision(test_scores, test.category),
             category_weighted_map=mean_average_precision(test_scores, test.category,
                                                          weighted=True),
             category_ap={O.ObjType(c).name: a for c, a in
                          per_class_average_precision(test_scores, test.category).items()},
             category_weight_decay=float(config.weight_decays[best]),
             category_validation_map=[float(v) for v in val_map])

  # States given type: type one-hot + features, per state its eligible types.
  names = train.state_names
  onehot = lambda c: np.eye(num_types, dtype=np.float32)[c]
  elig = np.stack([eligible_types(train.category, train.state(n), num_types,
                                  patch_data.STATE_TYPE_MASKS.get(n)) for n in names], 1)
  w_train = elig[train.category].astype(np.float32)         # [M, S]
  w_test = elig[test.category]
  y_train = train.states.astype(np.float32)
  xf, xv = _standardize(train_x[fit_mask], train_x[val_mask])
  xf = np.concatenate([onehot(train.category[fit_mask]), xf], 1)
  xv = np.concatenate([onehot(train.category[val_mask]), xv], 1)
  grid = fit_linear(xf, y_train[fit_mask], "logistic", len(names), config,
                    weights=w_train[fit_mask], seed=seed)
  val_scores = _scores(grid, xv)                            # [G, Mv, S]
  chosen = np.zeros(len(names), int)
  for s, name in enumerate(names):
    rows_v = w_train[val_mask][:, s] > 0
    if rows_v.any():
      vals = [average_precision(val_scores[g, rows_v, s], y_train[val_mask][rows_v, s])
              for g in range(len(config.weight_decays))]
      chosen[s] = int(np.nanargmax(vals)) if np.isfinite(vals).any() else 0
  decays = np.asarray(config.weight_decays, np.float32)[chosen]
  xt, xs = _standardize(train_x, test_x)
  xt = np.concatenate([onehot(train.category), xt], 1)
  xs = np.concatenate([onehot(test.category), xs], 1)
  full = fit_linear(xt, y_train, "logistic", len(names), config, weights=w_train, seed=seed,
                    weight_decays=decays[None])
  test_state_scores = _scores(full, xs, 0)                  # [Mt, S]
  state_ap, state_wd, state_n = {}, {}, {}
  for s, name in enumerate(names):
    rows_t = w_test[:, s]
    if not elig[:, s].any() or not rows_t.any():
      state_ap[name], state_wd[name], state_n[name] = float("nan"), None, 0
      continue
    state_ap[name] = average_precision(test_state_scores[rows_t, s], test.states[rows_t, s])
    state_wd[name] = float(decays[s])
    state_n[name] = int(rows_t.sum())
  finite = [v for v in state_ap.values() if np.isfinite(v)]
  out.update(state_given_type_map=float(np.mean(finite)) if finite else float("nan"),
             state_ap=state_ap, state_weight_decay=state_wd, state_test_samples=state_n,
             state_eligible_types={n: [O.ObjType(t).name for t in np.nonzero(elig[:, s])[0]]
                                   for s, n in enumerate(names)})
  return out


# ---------------------------------------------------------------------- feature maps
class SmallCNN(nn.Module):
  """Two 3x3 stride-2 convs (16, 32 channels, SAME) and a dense layer, Leaky ReLU."""
  channels: tuple = (16, 32)
  out_dim: int = 128

  @nn.compact
  def __call__(self, images):
    x = images.astype(jnp.float32) / 255.0
    for c in self.channels:
      x = nn.leaky_relu(nn.Conv(c, (3, 3), (2, 2), padding="SAME")(x))
    return nn.leaky_relu(nn.Dense(self.out_dim)(x.reshape((x.shape[0], -1))))


class PixelMLP(nn.Module):
  """Dense layers on the flattened pixels / 255, Leaky ReLU after each."""
  widths: tuple = (256, 256)

  @nn.compact
  def __call__(self, images):
    x = images.reshape((images.shape[0], -1)).astype(jnp.float32) / 255.0
    for w in self.widths:
      x = nn.leaky_relu(nn.Dense(w)(x))
    return x


class _Supervised(nn.Module):
  encoder: nn.Module
  num_types: int
  num_states: int

  @nn.compact
  def __call__(self, images):
    z = self.encoder(images)
    return z, nn.Dense(self.num_types)(z), nn.Dense(self.num_states)(z)


def brightness(patches) -> np.ndarray:
  """[M, 1]: mean pixel value / 255."""
  p = np.asarray(patches, np.float32).reshape(len(patches), -1) / 255.0
  return p.mean(1, keepdims=True)


def brightness_std(patches) -> np.ndarray:
  """[M, 2]: mean and standard deviation of the pixels / 255."""
  p = np.asarray(patches, np.float32).reshape(len(patches), -1) / 255.0
  return np.stack([p.mean(1), p.std(1)], 1)


def raw_pixels(patches) -> np.ndarray:
  """[M, P*P]: the pixels / 255."""
  return np.asarray(patches, np.float32).reshape(len(patches), -1) / 255.0


def _apply_in_chunks(fn, patches, chunk: int = 8192) -> np.ndarray:
  return np.concatenate([np.asarray(fn(jnp.asarray(patches[i:i + chunk])))
                         for i in range(0, len(patches), chunk)])


def random_encoder(module: nn.Module, patches, seed: int = 0) -> np.ndarray:
  """Features of `module` at its random initialisation (PRNGKey(seed))."""
  params = module.init(jax.random.PRNGKey(seed), jnp.asarray(patches[:1]))
  return _apply_in_chunks(jax.jit(lambda x: module.apply(params, x)), patches)


def agent_encoder(network_preset: str = "cpu") -> nn.Module:
  """The agent's object encoder (ConvEncoder with the preset's patch convs and obj_dim)."""
  if network_preset not in networks.NETWORK_PRESETS:
    raise ValueError(f"Unknown network preset {network_preset!r}; valid presets: "
                     f"{', '.join(sorted(networks.NETWORK_PRESETS))}")
  c = networks.NETWORK_PRESETS[network_preset]
  return networks.ConvEncoder(c.patch_conv_specs, c.obj_dim, c.conv_padding)


@dataclasses.dataclass(frozen=True)
class SupervisedConfig:
  batch_size: int = 256
  learning_rate: float = 1e-3
  eval_every: int = 100           # steps between validation checks
  patience: int = 8               # checks without a better validation loss before stopping
  max_steps: int = 10_000         # the cap
  validation_fraction: float = 0.2  # of the training episodes
  balanced: bool = False          # batches draw a type uniformly, then one of its patches


def make_sampler(category: np.ndarray):
  """(rows sorted by type, each present type's first index there, its count): int32."""
  order = np.argsort(category, kind="stable")
  _, starts, counts = np.unique(category[order], return_index=True, return_counts=True)
  return tuple(jnp.asarray(a, jnp.int32) for a in (order, starts, counts))


def draw_rows(key, num_rows: int, sampler, batch_size: int, balanced: bool):
  """[batch_size] row indices: uniform over the rows, or (balanced) a present type drawn
  uniformly, then one of its rows uniformly."""
  if not balanced:
    return jax.random.randint(key, (batch_size,), 0, num_rows)
  order, starts, counts = sampler
  kc, kr = jax.random.split(key)
  c = jax.random.randint(kc, (batch_size,), 0, starts.shape[0])
  within = jnp.floor(jax.random.uniform(kr, (batch_size,)) * counts[c]).astype(jnp.int32)
  return order[starts[c] + jnp.minimum(within, counts[c] - 1)]


def score_head(category_logits, test: PatchDataset) -> dict:
  """A supervised model's own category head on `test`: accuracy, mAP and per-type AP."""
  logits = _log_softmax(category_logits(test.patches))
  return dict(accuracy=accuracy(logits, test.category),
              map=mean_average_precision(logits, test.category),
              per_class=per_class_average_precision(logits, test.category))


@functools.partial(jax.jit, static_argnames=("model", "tx", "steps", "batch_size",
                                             "balanced"))
def _train_chunk(params, opt_state, x, y_cat, y_state, w_state, sampler, key, model, tx,
                 steps, batch_size, balanced):
  def loss_fn(p, xb, yc, ys, ws):
    _, cat, st = model.apply(p, xb)
    ce = jnp.mean(optax.softmax_cross_entropy_with_integer_labels(cat, yc))
    bce = jnp.sum(ws * optax.sigmoid_binary_cross_entropy(st, ys)) / jnp.maximum(
        jnp.sum(ws), 1.0)
    return ce + bce

  def step(carry, k):
    p, s = carry
    rows = draw_rows(k, x.shape[0], sampler, batch_size, balanced)
    g = jax.grad(loss_fn)(p, x[rows], y_cat[rows], y_state[rows], w_state[rows])
    u, s = tx.update(g, s, p)
    return (optax.apply_updates(p, u), s), None

  (params, opt_state), _ = jax.lax.scan(step, (params, opt_state), jax.random.split(key, steps))
  return params, opt_state


@functools.partial(jax.jit, static_argnames=("model",))
def _val_loss(params, x, y_cat, y_state, w_state, model):
  _, cat, st = model.apply(params, x)
  ce = jnp.mean(optax.softmax_cross_entropy_with_integer_labels(cat, y_cat))
  bce = jnp.sum(w_state * optax.sigmoid_binary_cross_entropy(st, y_state)) / jnp.maximum(
      jnp.sum(w_state), 1.0)
  return ce + bce


def train_supervised(encoder: nn.Module, train: PatchDataset,
                     config: SupervisedConfig = SupervisedConfig(), seed: int = 0):
  """`encoder` with a category head and a state head trained on `train` (cross-entropy +
  logistic loss on the states each type can have), early-stopped on the validation loss
  of a by-episode validation part. Returns (features function: patches -> [M, D], info)."""
  model = _Supervised(encoder, O.NUM_TYPES, len(train.state_names))
  fit = patch_data.episode_split_mask(train.episode, 1.0 - config.validation_fraction, seed)
  type_ok = np.stack([patch_data.STATE_TYPE_MASKS[n] for n in train.state_names], 1)
  arrays = lambda rows: (jnp.asarray(train.patches[rows]),
                         jnp.asarray(train.category[rows], jnp.int32),
                         jnp.asarray(train.states[rows], jnp.float32),
                         jnp.asarray(type_ok[train.category[rows]], jnp.float32))
  xf, xv = arrays(fit), arrays(~fit)
  # Balanced batches: rare types (a potato is in 2 of the 9 tasks) drawn as often as others.
  sampler = make_sampler(train.category[fit])
  key = jax.random.PRNGKey(seed)
  k_init, key = jax.random.split(key)
  params = model.init(k_init, xf[0][:1])
  tx = optax.adam(config.learning_rate)
  opt_state = tx.init(params)
  best, best_params, best_step, since, step = np.inf, params, 0, 0, 0
  history = []
  while step < config.max_steps and since < config.patience:
    key, k = jax.random.split(key)
    n = min(config.eval_every, config.max_steps - step)
    params, opt_state = _train_chunk(params, opt_state, *xf, sampler, k, model, tx, n,
                                     config.batch_size, config.balanced)
    step += n
    loss = float(_val_loss(params, *xv, model))
    history.append((step, loss))
    if loss < best:
      best, best_params, best_step, since = loss, params, step, 0
    else:
      since += 1
  apply = jax.jit(lambda x: model.apply(best_params, x))
  features = lambda patches: _apply_in_chunks(lambda x: apply(x)[0], patches)
  heads = lambda patches: _apply_in_chunks(lambda x: apply(x)[1], patches)
  info = dict(steps=step, best_step=best_step, best_validation_loss=best,
              stopped="cap" if since < config.patience else "validation",
              history=history, category_logits=heads)
  return features, info


# Controls in report order: name -> how its features are made ("random" / "supervised").
FEATURE_MAPS = ("brightness", "brightness+std", "raw pixels", "random agent encoder",
                "random CNN", "supervised MLP", "supervised CNN")


def probe_all(train: PatchDataset, test: PatchDataset, network_preset: str = "cpu",
              controls: Sequence[str] = FEATURE_MAPS, config: ProbeConfig = ProbeConfig(),
              supervised: SupervisedConfig = SupervisedConfig(), seed: int = 0,
              progress: Optional[Callable[[str], None]] = None) -> dict:
  """{control: probe_features(...) result} for every control of FEATURE_MAPS asked for.
  Supervised rows also report their own category head on `test` (head_category_*) and
  their training (steps, best step, why it stopped). `progress` gets one line per control."""
  unknown = [c for c in controls if c not in FEATURE_MAPS]
  if unknown:
    raise ValueError(f"Unknown controls {unknown}; valid controls: {', '.join(FEATURE_MAPS)}")
  say = progress or (lambda line: None)
  results = {}
  for name in controls:
    extra = {}
    if name == "brightness":
      maps = brightness
    elif name == "brightness+std":
      maps = brightness_std
    elif name == "raw pixels":
      maps = raw_pixels
    elif name == "random agent encoder":
      encoder = agent_encoder(network_preset)
      maps = functools.partial(random_encoder, encoder, seed=seed)
      extra["encoder"] = f"ConvEncoder({network_preset}: convs={encoder.convs}, " \
                         f"out={encoder.out_dim}, {encoder.padding})"
    elif name == "random CNN":
      maps = functools.partial(random_encoder, SmallCNN(), seed=seed)
    else:
      encoder = SmallCNN() if name == "supervised CNN" else PixelMLP()
      maps, info = train_supervised(encoder, train, supervised, seed=seed)
      head = score_head(info.pop("category_logits"), test)
      extra.update(training={k: v for k, v in info.items() if k != "history"},
                   head_category_accuracy=head["accuracy"], head_category_map=head["map"])
    train_x, test_x = maps(train.patches), maps(test.patches)
    if train_x.reshape(len(train_x), -1).shape[1] == 0:
      results[name] = dict(error="the encoder gives no features at this patch size")
      say(f"{name}: skipped (no features at patch size {train.patch_size})")
      continue
    r = probe_features(train, test, train_x, test_x, config, seed)
    r.update(extra)
    results[name] = r
    say(f"{name}: category accuracy {r['category_accuracy']:.3f}, mAP "
        f"{r['category_map']:.3f}, state-given-type mAP {r['state_given_type_map']:.3f}")
  return results
