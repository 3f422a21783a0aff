"""A PyTorch peer of ONE gradient update of the default setting, for benchmarks only.

    python -m launch.bench.torch_peer [--agent=roma] [--check] [--threads=1,2] [--calls=50]

It mirrors, in torch and float32, what `roma_jax.train`'s update scan does per step once
the replay batch is drawn (roma_jax.agent.learner's `make_loss` and `make_gradient_step`):

  * `TorchNetwork`: roma_jax.agent.networks.RelationalObjectDQN for "roma", "rodqn" and
    "gt" with the "cpu" preset's dense encoders (uint8 / 255 -> flatten -> Dense -> Leaky
    ReLU), the loc MLP, eq. 2's masked attention (padded slots weigh exactly 0; the
    attention_norm's soft cap or QK-LayerNorm), f_int / f_nav (padded Q slots -inf) and
    the object model f_model with its multiplicative action encoding (eqs. 7-8). Every
    width is read from the Flax parameter tree; `load_flax_params` copies the values.
  * `TorchUpdate`: L = L_DQN + beta L_model (eq. 9): objectives.double_dqn_loss (n-step
    Double DQN from batch.multi_step, advantage learning on Q_old(s_t, .), value_bounds
    clip, importance weights) and, for roma, objectives.contrastive_object_loss with the
    same kernel, tau and clip on explicit negatives (`negative_index`, so both frameworks
    score the same ones); then backward, optax.clip_by_global_norm, AdamW and
    optax.incremental_update (the soft target update).
  * `check_against_jax`: the library's own JAX loss, gradients and gradient step against
    the torch ones on one real replay batch; `time_update` times the torch update.

The forwards are those the jitted JAX update keeps: online(s_t), target(s_t) (advantage
learning), online(s_{t+L}) and target(s_{t+L}) (n-step targets), and for roma online
(s_{t+1})'s object encodings (z_{t+1}); XLA drops the rest of loss_fn's online(s_{t+1})
as dead code when n_step > 1 (and all of it for rodqn / gt). Forwards that receive no
gradient in JAX (the target network's, and the argmax's online(s_{t+L})) run under
torch.no_grad here.

torch is an optional extra (pyproject's `torch`); roma_jax itself never imports it.
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
from typing import NamedTuple, Optional

import jax
import numpy as np
import optax
import torch
import torch.nn.functional as F
from torch import nn

from launch.bench import batches
from roma_jax import config as config_lib
from roma_jax import replay as rb
from roma_jax import train
from roma_jax.agent import learner, networks, objectives
from roma_jax.env import objects as O

LEAKY_SLOPE = 0.01  # flax.linen.leaky_relu's default negative_slope
_LOC_SCALE = (networks.LOC_POSITION_SCALE,) * 3 + (networks.LOC_ANGLE_SCALE,) * 3


# ------------------------------------------------------------------------ the network
def _leaky(x):
  return F.leaky_relu(x, LEAKY_SLOPE)


def _linear(tree, bias: bool = True) -> nn.Linear:
  """An nn.Linear shaped as the Flax Dense `tree` ({kernel [in, out], bias [out]})."""
  fan_in, fan_out = tree["kernel"].shape
  if bias != ("bias" in tree):
    raise ValueError(f"Dense params {sorted(tree)} do not match bias={bias}")
  return nn.Linear(fan_in, fan_out, bias=bias)


def _num_dense(tree) -> int:
  count = sum(1 for k in tree if k.startswith("Dense_"))
  if sorted(tree) != sorted(f"Dense_{i}" for i in range(count)):
    raise NotImplementedError(f"only Dense layers are mirrored, got {sorted(tree)} (the "
                              "'paper' preset's convolutions are not)")
  return count


class MLP(nn.Module):
  """networks.MLP: Dense layers (submodules Dense_0, Dense_1, ... as in Flax) with Leaky
  ReLU between them; `activate_last` also after the last."""

  def __init__(self, tree, activate_last: bool = False):
    super().__init__()
    self.num_layers = _num_dense(tree)
    for i in range(self.num_layers):
      setattr(self, f"Dense_{i}", _linear(tree[f"Dense_{i}"]))
    self.activate_last = activate_last

  def forward(self, x):
    for i in range(self.num_layers):
      x = getattr(self, f"Dense_{i}")(x)
      if i < self.num_layers - 1 or self.activate_last:
        x = _leaky(x)
    return x


class DenseImageEncoder(nn.Module):
  """networks.ConvEncoder without convolutions (the "cpu" preset): uint8 [..., H, W, C]
  -> float32 / 255 -> flatten (H, W, C order, as Flax's reshape) -> Dense -> Leaky ReLU."""

  def __init__(self, tree):
    super().__init__()
    if _num_dense(tree) != 1:
      raise ValueError(f"ConvEncoder without convs has one Dense, got {sorted(tree)}")
    self.Dense_0 = _linear(tree["Dense_0"])

  def forward(self, images):
    x = images.reshape(images.shape[:-3] + (-1,)).to(torch.float32) / 255.0
    return _leaky(self.Dense_0(x))


def _as_index(x, n: int):
  """GroundTruthEncoder's as_index: round half to even, then clip into 0..n-1."""
  return torch.clamp(torch.round(x).to(torch.int64), 0, n - 1)


class GroundTruthEncoder(nn.Module):
  """networks.GroundTruthEncoder: category, instance and container (+2) embeddings,
  distance / 5 m, the flags, one-hot liquid and temperature -> 2-layer MLP (Leaky ReLU
  after both layers)."""

  def __init__(self, tree):
    super().__init__()
    for name in ("category", "instance", "container"):
      num, dim = tree[name]["embedding"].shape
      setattr(self, name, nn.Embedding(num, dim))
    self.MLP_0 = MLP(tree["MLP_0"], activate_last=True)

  def forward(self, f):
    one_hot = lambda x: F.one_hot(_as_index(x, 3), 3).to(f.dtype)
    numeric = torch.cat([
        f[..., 3:4] / networks.GT_DISTANCE_SCALE, f[..., 4:7], one_hot(f[..., 7]),
        f[..., 8:13], one_hot(f[..., 13])], dim=-1)
    x = torch.cat([
        self.category(_as_index(f[..., 0], self.category.num_embeddings)),
        self.instance(_as_index(f[..., 1], self.instance.num_embeddings)),
        self.container(_as_index(f[..., 2] + 2.0, self.container.num_embeddings)),
        numeric], dim=-1)
    return self.MLP_0(x)


def layer_normalize(x):
  """networks.layer_normalize: parameter-free LayerNorm over the last axis."""
  centred = x - x.mean(-1, keepdim=True)
  variance = (centred ** 2).mean(-1, keepdim=True)
  return centred * torch.rsqrt(variance + networks.LAYER_NORM_EPS)


def masked_attention(queries, keys, values, mask, logit_cap: Optional[float] = None):
  """networks.masked_attention (eq. 2): queries [B, Q, d_k], keys [B, N, d_k], values
  [B, N, d], mask [B, N] -> [B, Q, d]. Padded slots weigh exactly 0 (all padded: the
  relation is 0); with `logit_cap` each logit becomes cap * tanh(logit / cap)."""
  logits = torch.matmul(queries, keys.transpose(-1, -2)) / math.sqrt(queries.shape[-1])
  if logit_cap is not None:
    logits = logit_cap * torch.tanh(logits / logit_cap)
  valid = mask[:, None, :]
  max_logit = torch.where(valid, logits, -math.inf).amax(-1, keepdim=True)
  max_logit = torch.where(torch.isfinite(max_logit), max_logit, 0.0).detach()
  unnormalised = torch.where(valid, torch.exp(torch.where(valid, logits, max_logit)
                                              - max_logit), 0.0)
  total = unnormalised.sum(-1, keepdim=True)
  weights = unnormalised / torch.where(total > 0.0, total, 1.0)
  return torch.matmul(weights, values)


class QOutput(NamedTuple):
  """networks.QOutput."""
  q: torch.Tensor         # [B, num_nav + N * num_interactions]; padded slots -inf
  z_obj: torch.Tensor     # [B, N, obj_dim] (padded slots 0)
  relation: torch.Tensor  # [B, N, obj_dim]
  context: torch.Tensor   # [B, context_dim]
  mask: torch.Tensor      # [B, N] bool


class TorchNetwork(nn.Module):
  """networks.RelationalObjectDQN for agents roma / rodqn / gt ("cpu" preset).

  Built from a Flax parameter tree ({"params": ...}): every width comes from its shapes,
  and the submodules carry the Flax names (f_int.Dense_0, object_encoder.category, ...)
  so `load_flax_params` maps the trees one to one. `network_config` (the Flax module's
  NetworkConfig) gives what the params do not hold: attention_norm and its logit cap.
  Like Flax's init, every agent has the object-model parameters.
  Observations are dicts of tensors (see `batch_to_torch`).
  """

  def __init__(self, flax_params, agent: str, network_config: networks.NetworkConfig):
    super().__init__()
    if agent not in networks.AGENTS:
      raise ValueError(f"Unknown agent {agent!r}; valid agents: {networks.AGENTS}")
    p = flax_params["params"]
    self.agent = agent
    self.logit_cap = network_config.logit_cap
    self.qk_layer_norm = network_config.attention_norm == "qk_layer_norm"
    self.object_encoder = (GroundTruthEncoder(p["object_encoder"]) if agent == "gt"
                           else DenseImageEncoder(p["object_encoder"]))
    self.ego_encoder = DenseImageEncoder(p["ego_encoder"])
    self.loc_encoder = MLP(p["loc_encoder"], activate_last=True)
    for name in ("object_keys", "object_queries", "context_keys", "context_queries",
                 "action_object", "action_interaction"):  # eqs. 2 and 7: no biases
      setattr(self, name, _linear(p[name], bias=False))
    self.f_int = MLP(p["f_int"])
    self.f_nav = MLP(p["f_nav"])
    self.f_model = MLP(p["f_model"])
    self.num_interactions = self.f_int.get_submodule(f"Dense_{self.f_int.num_layers - 1}"
                                                     ).out_features
    self.num_nav = self.f_nav.get_submodule(f"Dense_{self.f_nav.num_layers - 1}").out_features
    self.register_buffer("loc_scale", torch.tensor(_LOC_SCALE, dtype=torch.float32),
                         persistent=False)

  def _qk(self, x):
    return layer_normalize(x) if self.qk_layer_norm else x

  def encode_objects(self, obs):
    """z^{o,i} [B, N, obj_dim]; padded slots are 0."""
    z = self.object_encoder(obs["gt_features"] if self.agent == "gt" else obs["patches"])
    return torch.where(obs["patch_mask"][..., None], z, 0.0)

  def encode_context(self, obs):
    """z^k = [f_enc^ego(s^ego), f_enc^loc(s^loc)]."""
    loc = obs["loc"] / self.loc_scale
    return torch.cat([self.ego_encoder(obs["ego"]), self.loc_encoder(loc)], dim=-1)

  def forward(self, obs) -> QOutput:
    mask = obs["patch_mask"]
    z_obj = self.encode_objects(obs)
    z_ctx = self.encode_context(obs)
    batch, slots = mask.shape
    qk, cap = self._qk, self.logit_cap
    relation = masked_attention(qk(self.object_queries(z_obj)), qk(self.object_keys(z_obj)),
                                z_obj, mask, cap)
    context_relation = masked_attention(qk(self.context_queries(z_ctx))[:, None, :],
                                        qk(self.context_keys(z_obj)), z_obj, mask, cap)[:, 0]
    ctx_per_slot = z_ctx[:, None, :].expand(batch, slots, z_ctx.shape[-1])
    q_int = self.f_int(torch.cat([z_obj, relation, ctx_per_slot], dim=-1))
    q_int = torch.where(mask[..., None], q_int, -math.inf)
    q_nav = self.f_nav(torch.cat([z_ctx, context_relation], dim=-1))
    q = torch.cat([q_nav, q_int.reshape(batch, -1)], dim=-1)
    return QOutput(q=q, z_obj=z_obj, relation=relation, context=z_ctx, mask=mask)

  def object_model(self, z_obj, relation, chosen_slot, interaction):
    """RelationalObjectDQN.object_model: F_i = f_model([z^{o,i}, R_i, z^a]) (eq. 8) with
    z^a = W^o z^{o,c} (*) W^b onehot(b) (eq. 7); slot and interaction clipped into range."""
    batch, slots, dim = z_obj.shape
    slot = chosen_slot.clamp(0, slots - 1)
    interaction = interaction.clamp(0, self.num_interactions - 1)
    z_chosen = torch.gather(z_obj, 1, slot[:, None, None].expand(batch, 1, dim))[:, 0]
    z_action = self.action_object(z_chosen) * self.action_interaction(
        F.one_hot(interaction, self.num_interactions).to(z_obj.dtype))
    z_action = z_action[:, None, :].expand(batch, slots, z_action.shape[-1])
    return self.f_model(torch.cat([z_obj, relation, z_action], dim=-1))


# ------------------------------------------------------------------ Flax <-> torch
def _flax_leaves(tree, prefix=()):
  for key, value in tree.items():
    if hasattr(value, "items"):  # a dict (or FrozenDict) node
      yield from _flax_leaves(value, prefix + (key,))
    else:
      yield prefix + (key,), value


def _torch_param(net: nn.Module, path) -> nn.Parameter:
  """The torch parameter of Flax leaf `path` (within "params"): kernel -> weight,
  embedding -> weight, bias -> bias."""
  module = net.get_submodule(".".join(path[:-1]))
  name = {"kernel": "weight", "embedding": "weight", "bias": "bias"}[path[-1]]
  return getattr(module, name)


def _to_torch_layout(path, value) -> torch.Tensor:
  array = np.array(value, np.float32)
  if path[-1] == "kernel":  # Flax Dense kernel [in, out]; torch Linear weight [out, in]
    array = array.T
  return torch.from_numpy(np.ascontiguousarray(array))


def _from_torch_layout(path, tensor) -> np.ndarray:
  array = tensor.detach().cpu().numpy()
  return np.ascontiguousarray(array.T) if path[-1] == "kernel" else array.copy()


def _paired(net: nn.Module, flax_params):
  """[(flax path, torch parameter)] over every Flax leaf; checks that they cover all of
  the torch parameters, once each, with matching shapes."""
  pairs = [(path, _torch_param(net, path)) for path, _ in _flax_leaves(flax_params["params"])]
  ids = [id(t) for _, t in pairs]
  if len(set(ids)) != len(ids) or set(ids) != {id(t) for t in net.parameters()}:
    raise ValueError("the Flax tree and the torch module's parameters do not pair one "
                     "to one")
  return pairs


@torch.no_grad()
def load_flax_params(torch_net: nn.Module, flax_params) -> nn.Module:
  """Copies the Flax params ({"params": ...}) into `torch_net` (Dense kernels [in, out]
  transposed into Linear weights [out, in]). Returns torch_net."""
  leaves = dict(_flax_leaves(flax_params["params"]))
  for path, param in _paired(torch_net, flax_params):
    value = _to_torch_layout(path, leaves[path])
    if tuple(value.shape) != tuple(param.shape):
      raise ValueError(f"{'/'.join(path)}: Flax {tuple(value.shape)} vs torch "
                       f"{tuple(param.shape)}")
    param.copy_(value)
  return torch_net


def to_flax_tree(torch_net: nn.Module, like, grads: bool = False):
  """The torch parameters (or their .grad) as a nested dict of NumPy arrays shaped like
  the Flax tree `like` ({"params": ...}), for comparison."""
  out: dict = {}
  for path, param in _paired(torch_net, like):
    value = param.grad if grads else param
    node = out.setdefault("params", {})
    for key in path[:-1]:
      node = node.setdefault(key, {})
    node[path[-1]] = (np.zeros(tuple(param.shape[::-1]) if path[-1] == "kernel"
                               else param.shape, np.float32)
                      if value is None else _from_torch_layout(path, value))
  return out


def _adam_state(opt_state) -> optax.ScaleByAdamState:
  found = [s for s in jax.tree.leaves(opt_state,
                                      is_leaf=lambda x: isinstance(x, optax.ScaleByAdamState))
           if isinstance(s, optax.ScaleByAdamState)]
  if len(found) != 1:
    raise ValueError(f"expected one ScaleByAdamState in the optax state, found {len(found)}")
  return found[0]


@torch.no_grad()
def load_optax_state(optimizer: torch.optim.Optimizer, torch_net: nn.Module, flax_params,
                     opt_state) -> None:
  """Gives torch's AdamW the optax adamw state (count, mu, nu) of learner.make_optimizer's
  chain: torch's 'step' is optax's count (both then bias-correct with count + 1)."""
  adam = _adam_state(opt_state)
  mu, nu = dict(_flax_leaves(adam.mu["params"])), dict(_flax_leaves(adam.nu["params"]))
  step = float(np.asarray(adam.count))
  for path, param in _paired(torch_net, flax_params):
    optimizer.state[param] = dict(
        step=torch.tensor(step, dtype=torch.float32),
        exp_avg=_to_torch_layout(path, mu[path]).clone(),
        exp_avg_sq=_to_torch_layout(path, nu[path]).clone())


# ------------------------------------------------------------------------- the batch
def _obs_to_torch(obs) -> dict:
  out = {}
  for name in ("ego", "patches", "patch_mask", "loc", "gt_features"):
    value = getattr(obs, name)
    if value is not None:
      out[name] = torch.from_numpy(np.array(value))
  out["patch_mask"] = out["patch_mask"].to(torch.bool)
  return out


def batch_to_torch(batch: rb.Transition, negative_index=None) -> dict:
  """A replay Transition (and negative_index [B, N, K]) as torch tensors: obs, next_obs
  and, for n-step batches, boot_obs (s_{t+L}) as dicts; int64 indices for gather."""
  out = dict(obs=_obs_to_torch(batch.obs), next_obs=_obs_to_torch(batch.next_obs),
             action=torch.from_numpy(np.array(batch.action, np.int64)),
             reward=torch.from_numpy(np.array(batch.reward, np.float32)),
             terminated=torch.from_numpy(np.array(batch.terminated, bool)),
             weight=torch.from_numpy(np.array(batch.weight, np.float32)))
  if batch.multi_step is not None:
    target = batch.multi_step
    out.update(boot_obs=_obs_to_torch(target.obs),
               boot_reward=torch.from_numpy(np.array(target.reward, np.float32)),
               boot_discount=torch.from_numpy(np.array(target.discount, np.float32)),
               boot_terminated=torch.from_numpy(np.array(target.terminated, bool)))
  out["negative_index"] = (None if negative_index is None else
                           torch.from_numpy(np.array(negative_index, np.int64)))
  return out


# ------------------------------------------------------------------------ the losses
def double_dqn_loss(q, q_next_online, q_next_target, actions, rewards, terminated, gamma,
                    weights, q_target=None, advantage_learning=0.0, value_bounds=None):
  """objectives.double_dqn_loss -> (loss, td_error [B]): the online net's argmax valued
  by the target net, clipped into value_bounds, no bootstrap past termination; advantage
  learning subtracts alpha (max_b Q_old(s, b) - Q_old(s, a)); weighted mean of td^2."""
  next_action = q_next_online.argmax(-1)
  next_value = torch.gather(q_next_target, 1, next_action[:, None])[:, 0]
  bootstrap = torch.logical_not(terminated) & torch.isfinite(next_value)
  if value_bounds is not None:
    next_value = next_value.clamp(*value_bounds)
  next_value = torch.where(bootstrap, next_value, 0.0)
  target = rewards + gamma * next_value
  if q_target is not None and advantage_learning:
    taken_old = torch.gather(q_target, 1, actions[:, None])[:, 0]
    target = target - advantage_learning * (q_target.amax(-1) - taken_old)
  target = target.detach()
  q_taken = torch.gather(q, 1, actions[:, None])[:, 0]
  td_error = torch.where(weights > 0, q_taken - target, 0.0)
  loss = torch.sum(weights * td_error ** 2) / weights.sum().clamp(min=1.0)
  return loss, td_error, q_taken


def _unit(x):
  return x / torch.linalg.vector_norm(x, dim=-1, keepdim=True).clamp(min=objectives.COSINE_EPS)


def contrastive_object_loss(forecast, z_t, z_next, mask_t, mask_next, is_interaction,
                            negative_index, tau, clip, weights, kernel):
  """objectives.contrastive_object_loss with explicit negatives -> (loss, aux).

  Anchors: valid slots of interaction transitions with a valid next slot; the positive is
  the valid next slot of highest cosine to z_t (no gradient through the choice); per
  anchor log(1 + sum_k exp(min(s_k, clip))), s_k = (F.z_k^- - F.z_+) / tau with unit
  vectors for the "cosine" kernel; the anchors' mean weighted by `weights`."""
  if kernel not in objectives.MODEL_KERNELS:
    raise ValueError(f"Unknown model_kernel {kernel!r}")
  has_next = mask_next.any(-1)
  anchor = mask_t & is_interaction[:, None] & has_next[:, None]
  forecast = torch.where(anchor[..., None], forecast, 0.0)
  z_t = torch.where(anchor[..., None], z_t, 0.0)
  z_next = torch.where(mask_next[..., None], z_next, 0.0)
  batch, slots, dim = z_next.shape
  with torch.no_grad():  # objectives.select_positives
    cos = torch.matmul(_unit(z_t), _unit(z_next).transpose(-1, -2))
    positive_index = torch.where(mask_next[:, None, :], cos, -math.inf).argmax(-1)
  has_negatives = mask_next.sum() > 1
  z_positive = torch.gather(z_next, 1, positive_index[..., None].expand(batch, slots, dim))
  if kernel == "cosine":
    forecast, z_next, z_positive = _unit(forecast), _unit(z_next), _unit(z_positive)
  pool = z_next.reshape(batch * slots, dim)
  positive_logit = torch.sum(forecast * z_positive, dim=-1)
  # index_select, not pool[negative_index]: its backward is index_add_, where advanced
  # indexing's is an accumulating index_put (4 ms at batch 50 on one core).
  negatives = pool.index_select(0, negative_index.reshape(-1)).reshape(
      negative_index.shape + (dim,))
  negative_logit = torch.einsum("bnd,bnkd->bnk", forecast, negatives)
  scores = (negative_logit - positive_logit[..., None]) / tau
  if clip is not None:
    scores = torch.clamp(scores, max=clip)
  scores = torch.where(has_negatives, scores, -math.inf)
  per_anchor = torch.logsumexp(torch.cat([scores.new_zeros(scores.shape[:-1] + (1,)), scores],
                                         dim=-1), dim=-1)
  anchor_weight = torch.where(anchor, weights[:, None], 0.0)
  total_weight = anchor_weight.sum()
  loss = (torch.sum(anchor_weight * torch.where(anchor, per_anchor, 0.0))
          / torch.where(total_weight > 0, total_weight, 1.0))
  aux = dict(num_anchors=anchor.sum(), positive_index=torch.where(anchor, positive_index, -1))
  return loss, aux


def value_bounds_of(trainer: train.Trainer):
  """train.make_train's value_bounds (None unless clip_bootstrap)."""
  if not trainer.config.clip_bootstrap:
    return None
  env = trainer.env.config
  return objectives.return_bounds(env.success_reward, env.step_penalty, trainer.config.gamma)


# ------------------------------------------------------------------------ the update
class TorchUpdate:
  """The online and target TorchNetworks, torch's AdamW and one update of eq. 9.

  `loss(batch)` is learner.make_loss's loss_fn; `step(batch)` is
  learner.make_gradient_step's gradient_step: backward, optax.clip_by_global_norm,
  optax.adamw (torch.optim.AdamW: the same update, the decay decoupled and multiplied by
  the learning rate in both), then target <- eta new + (1 - eta) target. `batch` comes
  from `batch_to_torch` (with the negatives for roma).
  """

  def __init__(self, trainer: train.Trainer, params, target_params, opt_state=None,
               fused: Optional[bool] = None):
    config = self.config = trainer.config
    if config.preset != "cpu":
      raise NotImplementedError("only the 'cpu' preset (dense encoders) is mirrored")
    self.value_bounds = value_bounds_of(trainer)
    self.flax_like = params
    net_config = trainer.network.config
    self.online = load_flax_params(TorchNetwork(params, config.agent, net_config), params)
    self.target = load_flax_params(TorchNetwork(params, config.agent, net_config),
                                   target_params).requires_grad_(False)
    self.params = list(self.online.parameters())
    self.target_params = list(self.target.parameters())
    self.optimizer = torch.optim.AdamW(
        self.params, lr=config.learning_rate, betas=(config.adam_b1, config.adam_b2),
        eps=config.adam_eps, weight_decay=config.weight_decay, fused=fused)
    if opt_state is not None:
      load_optax_state(self.optimizer, self.online, params, opt_state)
    # Zero, not absent, gradients: JAX gives the unused object model of rodqn / gt zero
    # gradients, so AdamW still decays those weights (torch would skip a None grad).
    for p in self.params:
      p.grad = torch.zeros_like(p)

  def loss(self, b: dict):
    """(L, td_error [B], metrics): learner.make_loss's loss_fn on `b`."""
    c, online, target = self.config, self.online, self.target
    out = online(b["obs"])
    z_next = None
    with torch.no_grad():
      q_old = target(b["obs"]).q if c.advantage_learning else None  # Q_old(s_t, .)
    if c.n_step == 1:  # eq. 1: bootstrapped from s_{t+1}
      out_next = online(b["next_obs"]) if c.agent == "roma" else None
      with torch.no_grad():
        q_next = (online(b["next_obs"]).q if out_next is None else out_next.q.detach())
        q_next_target = target(b["next_obs"]).q
      z_next = None if out_next is None else out_next.z_obj
      rewards, terminated, gamma = b["reward"], b["terminated"], c.gamma
    else:  # n-step: from s_{t+L} (batch.multi_step)
      if c.agent == "roma":
        z_next = online.encode_objects(b["next_obs"])
      with torch.no_grad():
        q_next = online(b["boot_obs"]).q
        q_next_target = target(b["boot_obs"]).q
      rewards, terminated, gamma = b["boot_reward"], b["boot_terminated"], b["boot_discount"]
    dqn_loss, td_error, q_taken = double_dqn_loss(
        out.q, q_next, q_next_target, b["action"], rewards, terminated, gamma, b["weight"],
        q_target=q_old, advantage_learning=c.advantage_learning,
        value_bounds=self.value_bounds)
    weight = b["weight"]
    metrics = dict(dqn_loss=dqn_loss.detach(),
                   q_mean=(torch.sum(q_taken.detach() * weight) / weight.sum().clamp(min=1.0)))
    loss = dqn_loss
    if c.agent == "roma":  # learner.object_model_forecast, then eq. 9's model term
      if b["negative_index"] is None:
        raise ValueError("roma's loss needs the negatives: batch_to_torch(batch, "
                         "negative_index)")
      action = b["action"]
      is_interaction = (action >= O.NUM_NAV) & (weight > 0)
      offset = action - O.NUM_NAV
      slot = torch.div(offset, O.NUM_INTERACTIONS, rounding_mode="floor").clamp(min=0)
      forecast = online.object_model(out.z_obj, out.relation, slot,
                                     torch.remainder(offset, O.NUM_INTERACTIONS))
      model_loss, aux = contrastive_object_loss(
          forecast, out.z_obj, z_next, out.mask,
          b["next_obs"]["patch_mask"] & (weight > 0)[:, None], is_interaction,
          b["negative_index"], tau=c.model_tau, clip=c.model_clip, weights=weight,
          kernel=c.model_kernel)
      metrics.update(model_loss=model_loss.detach(), model_anchors=aux["num_anchors"],
                     positive_index=aux["positive_index"])
      loss = loss + c.model_beta * model_loss
    return loss, td_error.detach(), metrics

  def gradients(self, b: dict):
    """(L, td_error, metrics) with the online params' .grad set to dL/dparams."""
    self.optimizer.zero_grad(set_to_none=False)
    loss, td_error, metrics = self.loss(b)
    loss.backward()
    return loss.detach(), td_error, metrics

  @torch.no_grad()
  def _clip_by_global_norm(self):
    """optax.clip_by_global_norm: g * max_norm / |g| when |g| >= max_norm (torch's
    clip_grad_norm_ divides by |g| + 1e-6 instead)."""
    grads = [p.grad for p in self.params]
    norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
    max_norm = self.config.max_grad_norm
    scale = torch.where(norm < max_norm, 1.0, max_norm / norm)
    torch._foreach_mul_(grads, scale)
    return norm

  def _apply_gradients(self):
    """The update from the params' .grad: clip, AdamW, soft target update -> |g|."""
    norm = self._clip_by_global_norm()
    self.optimizer.step()
    with torch.no_grad():  # optax.incremental_update(new, old, eta)
      eta = self.config.target_smoothing
      torch._foreach_mul_(self.target_params, 1.0 - eta)
      torch._foreach_add_(self.target_params, self.params, alpha=eta)
    return norm

  def apply_flax_gradients(self, grads):
    """The update from given gradients (a Flax-layout tree, e.g. JAX's): checks the
    optimizer and target update apart from the loss. Returns the global norm."""
    leaves = dict(_flax_leaves(grads["params"]))
    with torch.no_grad():
      for path, param in _paired(self.online, self.flax_like):
        param.grad.copy_(_to_torch_layout(path, leaves[path]))
    return self._apply_gradients()

  def step(self, b: dict) -> dict:
    """One full update: loss, backward, clip, AdamW, soft target update -> metrics (with
    grad_norm and td_error)."""
    _, td_error, metrics = self.gradients(b)
    metrics["grad_norm"] = self._apply_gradients()
    metrics["td_error"] = td_error
    return metrics


# ------------------------------------------------------------------ the fixed batch
class FixedBatch(NamedTuple):
  """make_fixed_batch's result: the default setting's trainer and one real update's
  inputs. `negative_index` ([B, N, K] flat pool indices, None but for roma) is what the
  JAX loss draws with `loss_key(seed)`: pass that key to trainer.gradient_step /
  trainer.loss and both frameworks score the same negatives."""
  config: config_lib.TrainConfig
  trainer: train.Trainer
  params: object
  target_params: object
  opt_state: object
  batch: rb.Transition
  negative_index: Optional[np.ndarray]


def loss_key(seed: int = 0):
  """The PRNG key of the fixed batch's loss (the negatives' draw)."""
  return jax.random.fold_in(jax.random.key(seed), 1)


def jax_negatives(trainer: train.Trainer, params, batch: rb.Transition, key):
  """The negative_index [B, N, K] that learner.make_loss's loss_fn draws with `key`: the
  same network.apply outputs and the same objectives.contrastive_object_loss call, whose
  aux returns the draw (None unless the agent is roma)."""
  config, network = trainer.config, trainer.network
  if config.agent != "roma":
    return None

  def draw(params, batch, key):
    out = network.apply(params, batch.obs)
    out_next = network.apply(params, batch.next_obs)
    forecast, is_interaction = learner.object_model_forecast(network, params, out, batch)
    _, aux = objectives.contrastive_object_loss(
        forecast, out.z_obj, out_next.z_obj, out.mask,
        out_next.mask & (batch.weight > 0)[:, None], is_interaction, key,
        tau=config.model_tau, clip=config.model_clip, num_negatives=config.model_negatives,
        weights=batch.weight, kernel=config.model_kernel)
    return aux["negative_index"]

  return np.asarray(jax.jit(draw)(params, batch, key))


def make_fixed_batch(agent: str = "roma", task: str = "toast_bread", seed: int = 0,
                     setting: str = "shared_2000", **overrides) -> FixedBatch:
  """The default setting's (config, trainer, params, target_params, opt_state, batch,
  negative_index) for `agent` on `task`.

  One train step of the same config with one update per collection fills the replay
  with one collection (num_envs x collect_steps samples) and moves the params and the
  AdamW state one update from init; then a prioritized batch is drawn as train.py's
  update does (n_step targets, importance weights at the current exponent). `overrides`
  replace config fields (e.g. a small batch for tests). The returned trainer is the
  setting's own (updates_per_collect as set); its gradient_step is the same function.
  """
  config = config_lib.make_config(setting, agent=agent, task=task, **overrides)
  trainer, state, batch = batches.replay_batch(config, seed)
  negatives = jax_negatives(trainer, state.params, batch, loss_key(seed))
  return FixedBatch(config, trainer, state.params, state.target_params, state.opt_state,
                    batch, negatives)


# ------------------------------------------------------------------ the JAX check
def _rel(a, b) -> float:
  """max |a - b| / max |b| (0 where both are 0)."""
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  scale = np.max(np.abs(b)) if b.size else 0.0
  diff = np.max(np.abs(a - b)) if b.size else 0.0
  return float(diff / scale) if scale > 0 else float(diff)


def _tree_rel(a, b) -> float:
  """The largest per-leaf _rel of two trees of the same structure."""
  return max(_rel(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def _tree_max_abs(a, b) -> float:
  return max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
             for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def compare_with_jax(fixed: FixedBatch, seed: int = 0) -> dict:
  """Both frameworks' results of one update on `fixed` (same params, target params,
  AdamW state and negatives): {"jax": ..., "torch": ..., "torch_from_jax_grads": ...}.

  jax: jax.value_and_grad of trainer.loss (learner.make_loss) and trainer.gradient_step
  (learner.make_gradient_step) in one jitted call, with loss_key(seed), whose negatives
  are fixed.negative_index. torch: TorchUpdate's gradients, then a full step from the
  same state. torch_from_jax_grads: TorchUpdate's clip, AdamW and target update fed
  JAX's gradients (the optimizer apart from the loss). Each holds loss, dqn_loss,
  model_loss (roma), td_error, grads, grad_norm, params, target_params as NumPy (trees
  in the Flax layout; torch_from_jax_grads only the last three).
  """
  config, trainer, params, target_params, opt_state, batch, negatives = fixed

  def jax_update(params, target_params, opt_state, batch, key):
    (loss, (metrics, td_error)), grads = jax.value_and_grad(trainer.loss, has_aux=True)(
        params, target_params, batch, key)
    new, new_target, _, step_metrics, _ = trainer.gradient_step(
        params, target_params, opt_state, batch, key)
    return dict(loss=loss, dqn_loss=metrics["dqn_loss"],
                model_loss=metrics.get("model_loss"), model_anchors=metrics.get(
                    "model_anchors"), td_error=td_error, grads=grads,
                grad_norm=step_metrics["grad_norm"], params=new, target_params=new_target)

  out_j = jax.device_get(jax.jit(jax_update)(params, target_params, opt_state, batch,
                                             loss_key(seed)))
  b = batch_to_torch(batch, negatives)
  update = TorchUpdate(trainer, params, target_params, opt_state)
  loss, td_error, metrics = update.gradients(b)
  out_t = dict(loss=loss.numpy(), dqn_loss=metrics["dqn_loss"].numpy(),
               model_loss=(metrics["model_loss"].numpy() if "model_loss" in metrics
                           else None),
               model_anchors=(metrics["model_anchors"].numpy() if "model_anchors" in metrics
                              else None),
               td_error=td_error.numpy(),
               grads=to_flax_tree(update.online, params, grads=True))
  out_t["grad_norm"] = update.step(b)["grad_norm"].numpy()
  out_t.update(params=to_flax_tree(update.online, params),
               target_params=to_flax_tree(update.target, params))
  optimizer_only = TorchUpdate(trainer, params, target_params, opt_state)
  grad_norm = optimizer_only.apply_flax_gradients(out_j["grads"])
  out_o = dict(grad_norm=grad_norm.numpy(), params=to_flax_tree(optimizer_only.online, params),
               target_params=to_flax_tree(optimizer_only.target, params))
  return dict(jax=out_j, torch=out_t, torch_from_jax_grads=out_o,
              params_before=jax.device_get(params))


def check_against_jax(agent: str = "roma", fixed: Optional[FixedBatch] = None,
                      seed: int = 0, **fixed_kwargs) -> dict:
  """The torch update against the library's JAX one on one real batch (`fixed`, else
  make_fixed_batch(agent, seed=seed, **fixed_kwargs)); see compare_with_jax.

  Returns max relative errors, max |torch - jax| / max |jax| (for trees the largest over
  the leaves): loss_rel, dqn_loss_rel, model_loss_rel (roma), td_error_rel, grads_rel,
  grad_norm_rel; for the new params and target params the largest abs difference, also
  relative to the largest abs param change of the JAX step (params_rel_to_step), and the
  same for the torch optimizer fed JAX's gradients (*_from_jax_grads_*).

  Meant for the default setting (cosine kernel, tau 0.1). Under the paper's dot kernel
  and tau 8.75e-5 nearly every score saturates the clip or exp underflows: there eager
  JAX and torch give the object model exactly 0 gradient where jitted JAX leaves ~1e-9
  (XLA's fused evaluation), so grads_rel reads 1 on those leaves though the rest agree.
  """
  fixed = fixed if fixed is not None else make_fixed_batch(agent, seed=seed, **fixed_kwargs)
  return summarize(compare_with_jax(fixed, seed), fixed.config)


def summarize(c: dict, config) -> dict:
  """check_against_jax's report of a compare_with_jax result `c`."""
  j, t, o = c["jax"], c["torch"], c["torch_from_jax_grads"]
  step = _tree_max_abs(j["params"], c["params_before"])
  report = dict(
      agent=config.agent, batch_size=config.batch_size, n_step=config.n_step,
      loss_jax=float(j["loss"]), loss_torch=float(t["loss"]),
      loss_rel=_rel(t["loss"], j["loss"]), dqn_loss_rel=_rel(t["dqn_loss"], j["dqn_loss"]),
      td_error_rel=_rel(t["td_error"], j["td_error"]),
      grads_rel=_tree_rel(t["grads"], j["grads"]),
      grad_norm_rel=_rel(t["grad_norm"], j["grad_norm"]),
      max_abs_param_change=step,
      params_max_abs_diff=_tree_max_abs(t["params"], j["params"]),
      target_max_abs_diff=_tree_max_abs(t["target_params"], j["target_params"]),
      params_from_jax_grads_max_abs_diff=_tree_max_abs(o["params"], j["params"]),
      target_from_jax_grads_max_abs_diff=_tree_max_abs(o["target_params"],
                                                       j["target_params"]))
  report["params_rel_to_step"] = report["params_max_abs_diff"] / max(step, 1e-30)
  if config.agent == "roma":
    report.update(model_loss_jax=float(j["model_loss"]),
                  model_loss_rel=_rel(t["model_loss"], j["model_loss"]),
                  model_anchors=int(t["model_anchors"]),
                  model_anchors_jax=int(j["model_anchors"]))
  return report


# ----------------------------------------------------------------------- the timing
def time_update(agent: str = "roma", threads: int = 1, calls: int = 50,
                fixed: Optional[FixedBatch] = None, warmup: int = 3,
                fused: Optional[bool] = None, **fixed_kwargs) -> dict:
  """Times `calls` full torch updates (forward, backward, clip, AdamW step, target
  update) on the fixed batch with torch.set_num_threads(threads), after `warmup`
  untimed ones -> dict(best_ms, median_ms, threads, calls). The update keeps stepping
  the same batch (state carried over, as a JAX loop would). The batch is converted to
  tensors once, before timing."""
  fixed = fixed if fixed is not None else make_fixed_batch(agent, **fixed_kwargs)
  previous = torch.get_num_threads()
  torch.set_num_threads(threads)
  try:
    update = TorchUpdate(fixed.trainer, fixed.params, fixed.target_params, fixed.opt_state,
                         fused=fused)
    b = batch_to_torch(fixed.batch, fixed.negative_index)
    for _ in range(warmup):
      update.step(b)
    times = []
    for _ in range(calls):
      t0 = time.perf_counter()
      update.step(b)
      times.append(time.perf_counter() - t0)
  finally:
    torch.set_num_threads(previous)
  return dict(best_ms=1e3 * min(times), median_ms=1e3 * statistics.median(times),
              threads=threads, calls=calls, batch_size=fixed.config.batch_size,
              agent=fixed.config.agent)


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--agent", default="roma", choices=networks.AGENTS)
  parser.add_argument("--task", default="toast_bread")
  parser.add_argument("--check", action="store_true", help="compare with the JAX update")
  parser.add_argument("--threads", default="1,2", help="comma-separated torch thread counts")
  parser.add_argument("--calls", type=int, default=50, help="timed updates per count")
  args = parser.parse_args(argv)
  fixed = make_fixed_batch(args.agent, args.task)
  print(f"torch {torch.__version__}; {args.agent} on {args.task}, setting shared_2000, "
        f"batch {fixed.config.batch_size}, n_step {fixed.config.n_step}", flush=True)
  if args.check:
    for name, value in check_against_jax(args.agent, fixed).items():
      print(f"  {name}: {value}")
  for threads in [int(t) for t in args.threads.split(",") if t]:
    result = time_update(args.agent, threads, args.calls, fixed)
    print(f"  {threads} thread(s): best {result['best_ms']:.2f} ms, median "
          f"{result['median_ms']:.2f} ms per update ({args.calls} calls)", flush=True)


if __name__ == "__main__":
  main()
