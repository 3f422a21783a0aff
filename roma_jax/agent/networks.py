"""Relational Object-DQN (paper section 4.1, App. C.2) and ROMA's object model (eqs. 7-8).

One Flax module serves the three agents that share the backbone:
  "roma"  : patch CNN encoder; the object model is trained with the contrastive loss;
  "rodqn" : the same network, trained without an auxiliary task;
  "gt"    : the patch CNN is replaced by an encoder of the 14 ground-truth features.

Table 2's flatten sizes and head widths do not add up (docs/agent.md), so every input width
is inferred by Flax from the real inputs; only output widths are configured.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence, Tuple

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from roma_jax.env.objects import NUM_INTERACTIONS, NUM_NAV
from roma_jax.env.types import Observation, checked_replace

AGENTS = ("roma", "rodqn", "gt")
ATTENTION_NORMS = ("none", "qk_layer_norm", "logit_soft_cap")
LAYER_NORM_EPS = 1e-6
LOC_POSITION_SCALE = 5.0   # metres: x, y, z are divided by this
LOC_ANGLE_SCALE = 180.0    # degrees: pitch, yaw, roll are divided by this
GT_DISTANCE_SCALE = 5.0    # metres: gt distance feature is divided by this

ConvSpec = Tuple[Tuple[int, int, int], ...]  # ((features, kernel, stride), ...)


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
  """Static widths of the Relational Object-DQN (hashable: changing it recompiles)."""
  patch_channels: Tuple[int, ...] = (16, 32)  # used when patch_convs is None: 3x3 stride 2
  ego_channels: Tuple[int, ...] = (16, 32)    # used when ego_convs is None: 3x3 stride 2
  patch_convs: Optional[ConvSpec] = None      # explicit ((features, kernel, stride), ...)
  ego_convs: Optional[ConvSpec] = None
  conv_padding: str = "SAME"   # SAME keeps the tiny cpu images from collapsing to 1x1
  loc_hidden: int = 64
  obj_dim: int = 64            # d_o
  key_dim: int = 64            # d_k of the attention (eq. 2)
  ctx_dim: int = 64            # default output width of the ego and of the loc branch
  ego_dim: Optional[int] = None  # ego branch output width (None: ctx_dim)
  loc_dim: Optional[int] = None  # loc branch output width (None: ctx_dim)
  q_hidden: int = 128
  q_layers: int = 2            # hidden layers of f_int and f_nav
  model_hidden: int = 128      # hidden width of f_model (eq. 8)
  action_dim: int = 64         # d_a (eq. 7)
  gt_embed: int = 16           # embedding width of the categorical gt features
  gt_num_types: int = 32       # object categories
  gt_max_instances: int = 64   # instance ids 0..63 (containing object: -2..63)
  # Beyond the paper: "qk_layer_norm" normalises eq. 2's queries and keys (parameter-free
  # LayerNorm, as QK-LayerNorm in Dehghani et al. 2023, ViT-22B, but without a gain), so
  # every attention logit q.k / sqrt(d_k) lies in [-sqrt(d_k), sqrt(d_k)] whatever the
  # encodings' scale. gt's logits grew to 1e9-1e13 with its object encodings and its
  # updates diverged; with the norm it learns toast_bread (docs/notebook/notebook.md,
  # sec. 59). Values are not normalised. "logit_soft_cap" keeps eq. 2 but passes each logit
  # through cap * tanh(logit / cap) (attention-logit soft-capping, as in Gemma 2, Gemma Team
  # 2024): logits well below the cap are nearly unchanged (roma's stable seeds reach 3.5-8.6),
  # a runaway one saturates at +-cap and its gradient vanishes. No new parameters.
  attention_norm: str = "none"
  attention_logit_cap: float = 15.0  # the cap of "logit_soft_cap" (unused otherwise)

  def __post_init__(self):
    if self.attention_norm not in ATTENTION_NORMS:
      raise ValueError(f"Unknown attention_norm {self.attention_norm!r}; valid: "
                       f"{', '.join(ATTENTION_NORMS)}")
    if not (math.isfinite(self.attention_logit_cap) and self.attention_logit_cap > 0):
      raise ValueError(f"attention_logit_cap must be a positive number, got "
                       f"{self.attention_logit_cap}")
    # Lists (e.g. from a CLI or JSON) become tuples so the config stays hashable.
    for name in ("patch_channels", "ego_channels"):
      object.__setattr__(self, name, tuple(getattr(self, name)))
    for name in ("patch_convs", "ego_convs"):
      if getattr(self, name) is not None:
        object.__setattr__(self, name, tuple(tuple(c) for c in getattr(self, name)))

  def normalize_qk(self, x):
    """eq. 2's queries or keys as the attention reads them (attention_norm)."""
    return layer_normalize(x) if self.attention_norm == "qk_layer_norm" else x

  @property
  def logit_cap(self) -> Optional[float]:
    """The soft cap on eq. 2's logits, None unless attention_norm is "logit_soft_cap"."""
    return self.attention_logit_cap if self.attention_norm == "logit_soft_cap" else None

  @property
  def patch_conv_specs(self) -> ConvSpec:
    if self.patch_convs is not None:
      return self.patch_convs
    return tuple((c, 3, 2) for c in self.patch_channels)

  @property
  def ego_conv_specs(self) -> ConvSpec:
    if self.ego_convs is not None:
      return self.ego_convs
    return tuple((c, 3, 2) for c in self.ego_channels)

  @property
  def ego_width(self) -> int:
    return self.ctx_dim if self.ego_dim is None else self.ego_dim

  @property
  def loc_width(self) -> int:
    return self.ctx_dim if self.loc_dim is None else self.loc_dim

  @property
  def context_dim(self) -> int:
    """Width of z^k = [f_enc^ego, f_enc^loc] (ctx_dim * 2 unless ego/loc_dim are set)."""
    return self.ego_width + self.loc_width

  def replace(self, **kw) -> "NetworkConfig":
    return checked_replace(self, **kw)


NETWORK_PRESETS = {
    # Fast CPU default for 16x16 ego images and 8x8 patches.
    # Dense encoders on the tiny cpu images: XLA:CPU convolutions (and their gradients)
    # made an update 5.6x slower (60.6 vs 10.9 ms at batch 50) and would not fit a
    # 500K-sample run into 15 minutes on 2 cores; the paper preset keeps Table 2's CNNs.
    "cpu": NetworkConfig(patch_convs=(), ego_convs=()),
    # Table 2 widths for 84x84 ego / 32x32 patches. VALID (Nature-DQN) padding: ego
    # 84->20->9->7 (flatten 3136), patches 32->15->6->2 (flatten 256); Table 2's 9216 and
    # 4096 are unreachable from these inputs. z^k = [ego 512, loc 256] = 768, the width
    # Table 2 gives W_2 (768-64) and Q_nav's first layer.
    "paper": NetworkConfig(
        patch_convs=((32, 4, 2), (64, 4, 2), (64, 4, 2)),
        ego_convs=((32, 8, 4), (64, 4, 2), (64, 3, 1)),
        conv_padding="VALID", loc_hidden=256, obj_dim=512, key_dim=64, ego_dim=512,
        loc_dim=256, q_hidden=256, q_layers=2, model_hidden=256, action_dim=64),
    # The cpu sizes on the varied appearance's 16x16 patches (env preset `varied`).
    "varied": NetworkConfig(patch_convs=(), ego_convs=()),
}


@struct.dataclass
class QOutput:
  q: chex.Array          # [B, num_nav + N * num_interactions]; padded slots are -inf
  z_obj: chex.Array      # [B, N, obj_dim]: z^{o,i} (padded slots are 0)
  relation: chex.Array   # [B, N, obj_dim]: R(z^{o,i}, Z^o)
  context: chex.Array    # [B, context_dim]: z^k
  mask: chex.Array       # [B, N]: valid (visible) slots


def layer_normalize(x):
  """Parameter-free LayerNorm over the last axis: zero mean, unit variance (a zero
  vector stays zero)."""
  mean = jnp.mean(x, axis=-1, keepdims=True)
  centred = x - mean
  variance = jnp.mean(centred ** 2, axis=-1, keepdims=True)
  return centred * jax.lax.rsqrt(variance + LAYER_NORM_EPS)


def attention_logits(queries, keys, logit_cap: Optional[float] = None):
  """eq. 2's logits q.k / sqrt(d_k) [B, Q, N]; with `logit_cap`, cap * tanh(logit / cap)."""
  logits = jnp.einsum("bqk,bnk->bqn", queries, keys) / jnp.sqrt(queries.shape[-1])
  if logit_cap is not None:
    logits = logit_cap * jnp.tanh(logits / logit_cap)
  return logits


def masked_attention(queries, keys, values, mask, logit_cap: Optional[float] = None):
  """Single-head dot-product attention over valid slots (eq. 2).

  queries [B, Q, d_k], keys [B, N, d_k], values [B, N, d], mask [B, N] -> [B, Q, d].
  Padded slots get weight exactly 0; with no valid slot every weight is 0, so the
  relation is 0 (an all-masked softmax would be 0/0). With `logit_cap` every logit is
  soft-capped to cap * tanh(logit / cap), inside (-cap, cap).
  """
  logits = attention_logits(queries, keys, logit_cap)
  valid = mask[:, None, :]
  max_logit = jnp.max(jnp.where(valid, logits, -jnp.inf), axis=-1, keepdims=True)
  max_logit = jax.lax.stop_gradient(jnp.where(jnp.isfinite(max_logit), max_logit, 0.0))
  # The inner where keeps masked logits out of exp (no overflow, no NaN gradients).
  unnormalised = jnp.where(valid, jnp.exp(jnp.where(valid, logits, max_logit) - max_logit),
                           0.0)
  # The largest valid term is exp(0) = 1, so the sum is >= 1 whenever a slot is valid and 0
  # when none is. `where`, not `maximum(total, 1)`: at one valid slot the sum is exactly 1,
  # where maximum's tie would send half its gradient to the constant (issue 69).
  total = jnp.sum(unnormalised, -1, keepdims=True)
  weights = unnormalised / jnp.where(total > 0.0, total, 1.0)
  return jnp.einsum("bqn,bnd->bqd", weights, values)


class ConvEncoder(nn.Module):
  """uint8 images [..., H, W, C] -> [..., out_dim]: convs, flatten, dense (Leaky ReLU)."""
  convs: ConvSpec
  out_dim: int
  padding: str

  @nn.compact
  def __call__(self, images):
    lead = images.shape[:-3]
    x = images.reshape((-1,) + images.shape[-3:]).astype(jnp.float32) / 255.0
    for features, kernel, stride in self.convs:
      x = nn.leaky_relu(nn.Conv(features, (kernel, kernel), (stride, stride),
                                padding=self.padding)(x))
    x = x.reshape((x.shape[0], -1))
    x = nn.leaky_relu(nn.Dense(self.out_dim)(x))
    return x.reshape(lead + (self.out_dim,))


class SharedInputDense(nn.Module):
  """nn.Dense on [x, broadcast(shared)] without building the broadcast: x [B, N, d_x],
  shared [B, d_s] -> [B, N, features] = x W_x + (shared W_s + b) per slot.

  The same maths and the same parameters (kernel [d_x + d_s, features], bias, Flax's
  Dense initialisers) as nn.Dense on the concatenation, but the shared part is multiplied
  once per sample instead of once per slot (issue 65)."""
  features: int

  @nn.compact
  def __call__(self, x, shared):
    width = x.shape[-1] + shared.shape[-1]
    kernel = self.param("kernel", nn.initializers.lecun_normal(), (width, self.features),
                        jnp.float32)
    bias = self.param("bias", nn.initializers.zeros_init(), (self.features,), jnp.float32)
    per_sample = shared @ kernel[x.shape[-1]:] + bias                     # [B, features]
    return x @ kernel[:x.shape[-1]] + per_sample[:, None, :]


class MLP(nn.Module):
  """Dense layers with Leaky ReLU between them; `activate_last` also after the last.

  `mlp(x)`, or `mlp(x, shared)` for per-slot inputs x [B, N, d] whose concatenation with
  shared [B, d_s] (the same for every slot) is the real input: the same function and
  parameters as `mlp(concat([x, broadcast(shared)]))`, with the first layer's shared
  part computed once per sample (SharedInputDense)."""
  widths: Sequence[int]
  activate_last: bool = False

  @nn.compact
  def __call__(self, x, shared=None):
    for i, width in enumerate(self.widths):
      last = i == len(self.widths) - 1
      if i == 0 and shared is not None:
        x = SharedInputDense(width, name="Dense_0")(x, shared)
      else:
        x = nn.Dense(width, name=f"Dense_{i}")(x)
      if not last or self.activate_last:
        x = nn.leaky_relu(x)
    return x


class GroundTruthEncoder(nn.Module):
  """The 14 App. C.2 features [..., 14] -> [..., obj_dim] (replaces the patch CNN).

  Category, instance id and containing object (shifted by +2: -2 held, -1 none) are
  embedded; liquid and temperature are one-hot (3 levels each); distance is divided
  by 5 m; the 8 flags are used as 0/1: 3 * gt_embed + 15 inputs to a 2-layer MLP.
  """
  config: NetworkConfig

  @nn.compact
  def __call__(self, features):
    c = self.config
    as_index = lambda x, n: jnp.clip(jnp.round(x).astype(jnp.int32), 0, n - 1)
    category = as_index(features[..., 0], c.gt_num_types)
    instance = as_index(features[..., 1], c.gt_max_instances)
    container = as_index(features[..., 2] + 2.0, c.gt_max_instances + 2)
    numeric = jnp.concatenate([
        features[..., 3:4] / GT_DISTANCE_SCALE,         # distance
        features[..., 4:7],                             # visible, toggled, broken
        jax.nn.one_hot(as_index(features[..., 7], 3), 3),   # liquid: none/water/coffee
        features[..., 8:13],                            # dirty, cooked, sliced, open, picked up
        jax.nn.one_hot(as_index(features[..., 13], 3), 3),  # temperature: cold/room/hot
    ], axis=-1)
    x = jnp.concatenate([
        nn.Embed(c.gt_num_types, c.gt_embed, name="category")(category),
        nn.Embed(c.gt_max_instances, c.gt_embed, name="instance")(instance),
        nn.Embed(c.gt_max_instances + 2, c.gt_embed, name="container")(container),
        numeric], axis=-1)
    return MLP((c.obj_dim, c.obj_dim), activate_last=True)(x)


class RelationalObjectDQN(nn.Module):
  """Q-values over [navigation, (slot, interaction)] actions and ROMA's object model.

  `model.apply(params, obs)` -> QOutput (obs batched over a leading axis);
  `model.apply(params, z_obj, relation, slot, interaction,
               method=RelationalObjectDQN.object_model)` -> F [B, N, obj_dim].
  `init` also creates the object-model parameters, for every agent.
  """
  config: NetworkConfig
  agent: str
  num_nav: int = NUM_NAV
  num_interactions: int = NUM_INTERACTIONS

  def setup(self):
    c = self.config
    if self.agent not in AGENTS:
      raise ValueError(f"Unknown agent {self.agent!r}; valid agents: {AGENTS}")
    if self.agent == "gt":
      self.object_encoder = GroundTruthEncoder(c)
    else:
      self.object_encoder = ConvEncoder(c.patch_conv_specs, c.obj_dim, c.conv_padding)
    self.ego_encoder = ConvEncoder(c.ego_conv_specs, c.ego_width, c.conv_padding)
    self.loc_encoder = MLP((c.loc_hidden, c.loc_width), activate_last=True)
    # eq. 2 has no biases; W_1 relates objects to objects, W_2 the context to objects.
    self.object_keys = nn.Dense(c.key_dim, use_bias=False)     # W_1^k
    self.object_queries = nn.Dense(c.key_dim, use_bias=False)  # W_1^q
    self.context_keys = nn.Dense(c.key_dim, use_bias=False)    # W_2^k
    self.context_queries = nn.Dense(c.key_dim, use_bias=False)  # W_2^q
    hidden = (c.q_hidden,) * c.q_layers
    self.f_int = MLP(hidden + (self.num_interactions,))
    self.f_nav = MLP(hidden + (self.num_nav,))
    # Object model (eqs. 7-8).
    self.action_object = nn.Dense(c.action_dim, use_bias=False)       # W^o
    self.action_interaction = nn.Dense(c.action_dim, use_bias=False)  # W^b
    self.f_model = MLP((c.model_hidden, c.obj_dim))

  def encode_objects(self, obs: Observation):
    """z^{o,i} [B, N, obj_dim]; padded slots are zeroed so their content never leaks."""
    if self.agent == "gt":
      z = self.object_encoder(obs.gt_features)
    else:
      z = self.object_encoder(obs.patches)
    return jnp.where(obs.patch_mask[..., None], z, 0.0)

  def encode_context(self, obs: Observation):
    """z^k = [f_enc^ego(s^ego), f_enc^loc(s^loc)] (App. C.2)."""
    if obs.ego is None:  # every agent, gt included, keeps the ego context (App. C.2)
      raise ValueError("Observation.ego is None (symbolic env path): every agent, gt "
                       "included, encodes the egocentric image; build the env with "
                       "pixels=True")
    scale = jnp.array([LOC_POSITION_SCALE] * 3 + [LOC_ANGLE_SCALE] * 3, jnp.float32)
    loc = obs.loc.astype(jnp.float32) / scale
    return jnp.concatenate([self.ego_encoder(obs.ego), self.loc_encoder(loc)], axis=-1)

  def __call__(self, obs: Observation) -> QOutput:
    mask = obs.patch_mask.astype(bool)
    z_obj = self.encode_objects(obs)                     # [B, N, d_o]
    z_ctx = self.encode_context(obs)                     # [B, d_ctx]
    # eq. 2: R(z^{o,i}, Z^o) for every slot, and R(z^k, Z^o) for the navigation head.
    qk, cap = self.config.normalize_qk, self.config.logit_cap
    relation = masked_attention(qk(self.object_queries(z_obj)), qk(self.object_keys(z_obj)),
                                z_obj, mask, cap)
    context_relation = masked_attention(qk(self.context_queries(z_ctx))[:, None, :],
                                        qk(self.context_keys(z_obj)), z_obj, mask, cap)[:, 0]
    # eq. 3: Q_int per slot from [z^{o,i}, R(z^{o,i}, Z^o), z^k]; Q_nav from [z^k, R(z^k, Z^o)].
    # z^k is the same for every slot: f_int's first layer multiplies it once per sample.
    q_int = self.f_int(jnp.concatenate([z_obj, relation], axis=-1), z_ctx)
    q_int = jnp.where(mask[..., None], q_int, -jnp.inf)  # padded slots: never chosen
    q_nav = self.f_nav(jnp.concatenate([z_ctx, context_relation], axis=-1))
    q = jnp.concatenate([q_nav, q_int.reshape(q_int.shape[0], -1)], axis=-1)
    if self.is_initializing():  # create the object-model parameters for every agent
      zeros = jnp.zeros(z_obj.shape[:1], jnp.int32)
      self.object_model(z_obj, relation, zeros, zeros)
    return QOutput(q=q, z_obj=z_obj, relation=relation, context=z_ctx, mask=mask)

  def object_model(self, z_obj, relation, chosen_slot, interaction):
    """F_i = f_model([z^{o,i}, R(z^{o,i}, Z^o), z^a]) for every slot i (eq. 8).

    z_obj, relation [B, N, d_o]; chosen_slot, interaction int [B] (clipped into range:
    navigation transitions carry no slot and are masked out by the loss).
    """
    num_slots = z_obj.shape[1]
    slot = jnp.clip(chosen_slot.astype(jnp.int32), 0, num_slots - 1)
    interaction = jnp.clip(interaction.astype(jnp.int32), 0, self.num_interactions - 1)
    z_chosen = jnp.take_along_axis(z_obj, slot[:, None, None], axis=1)[:, 0]  # z^{o,c}
    # eq. 7: z^a = W^o z^{o,c} (*) W^b b (multiplicative action encoding).
    z_action = self.action_object(z_chosen) * self.action_interaction(
        jax.nn.one_hot(interaction, self.num_interactions, dtype=z_obj.dtype))
    # z^a is the same for every slot: f_model's first layer multiplies it once per sample.
    return self.f_model(jnp.concatenate([z_obj, relation], axis=-1), z_action)


def make_network(agent: str, preset: str = "cpu", **overrides) -> RelationalObjectDQN:
  """The network of `agent` ('roma', 'rodqn', 'gt') with a preset ('cpu', 'paper').

  `overrides` replace NetworkConfig fields; `num_nav` / `num_interactions` are accepted too.
  """
  if agent not in AGENTS:
    raise ValueError(f"Unknown agent {agent!r}; valid agents: {AGENTS}")
  if preset not in NETWORK_PRESETS:
    raise ValueError(f"Unknown preset {preset!r}; valid presets: {sorted(NETWORK_PRESETS)}")
  module_fields = {k: overrides.pop(k) for k in ("num_nav", "num_interactions")
                   if k in overrides}
  config = NETWORK_PRESETS[preset]
  if overrides:
    config = config.replace(**overrides)
  return RelationalObjectDQN(config=config, agent=agent, **module_fields)
