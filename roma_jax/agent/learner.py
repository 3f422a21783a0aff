"""The learner: ROMA's loss (eq. 9) and one gradient step on it (Algorithm 1, lines 5-12).

    L = L_DQN + beta * L_model                                              (eq. 9)

L_DQN is `objectives.double_dqn_loss` (eq. 1, or its n-step form) and L_model is
`objectives.contrastive_object_loss` (eqs. 6, 12-14) on the object model's forecast
(eq. 8); each loss lives in `objectives` only, and this module wires them to the network
and a replay batch. `config` is a `TrainConfig` (read by attribute, so this module needs
no import of it) and `batch` a `roma_jax.replay.Transition`.

  make_optimizer(config) -> optax transformation: AdamW with global-norm clipping.
  make_loss(config, network, value_bounds) -> loss_fn(params, target_params, batch, key,
      advantage_learning=None) -> (L, (metrics, td_error)).
  make_gradient_step(config, loss_fn, optimizer) -> gradient_step(...): the update and
      the soft target update.

Slot widths (issue 65). The env reports N_max patch slots, nearest first, so a sample's
visible objects fill slots 0..n-1 and the rest are padding that changes no value (their
attention weight is exactly 0, their Q-values -inf, the object model masks them out).
`loss_fn(..., num_slots=k)` computes on the first k slots only and pads the Q-values back
to the full action space with -inf: the same loss, TD errors and gradients whenever no
sample of the batch fills more than k slots. `gradient_step` picks, per batch, the
narrowest of `slot_widths(config, N_max)` that holds its fullest observation.
"""
from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import optax

from roma_jax.agent import objectives
from roma_jax.env import objects as O

SLOT_FIELDS = ("patches", "patch_mask", "gt_features", "object_index")  # axis 1 = slot


def make_optimizer(config) -> optax.GradientTransformation:
  """AdamW with global-norm clipping (Table 3, C.1)."""
  return optax.chain(
      optax.clip_by_global_norm(config.max_grad_norm),
      optax.adamw(config.learning_rate, b1=config.adam_b1, b2=config.adam_b2,
                  eps=config.adam_eps, weight_decay=config.weight_decay))


def positive_match_rates(positive_index, object_index, next_object_index) -> dict:
  """Does the cosine-matched positive (eq. 13) pick the same object at t+1? Checked with
  the patches' object-table indices, which the agent never sees (issue 4 diagnostic).
  positive_match: over all anchors; positive_match_visible: over anchors whose object is
  still in view at t+1 (the others cannot match)."""
  anchor = positive_index >= 0                                                  # [B, N]
  chosen = jnp.take_along_axis(next_object_index, jnp.maximum(positive_index, 0), axis=1)
  same = anchor & (chosen == object_index)
  still_visible = anchor & jnp.any(
      (object_index[:, :, None] == next_object_index[:, None, :])
      & (next_object_index[:, None, :] >= 0), axis=-1)
  rate = lambda hit, among: jnp.sum(hit) / jnp.maximum(jnp.sum(among), 1)
  return dict(positive_match=rate(same, anchor),
              positive_match_visible=rate(same & still_visible, still_visible))


def slot_widths(config, max_slots: int) -> tuple[int, ...]:
  """The widths an update may run at: config.slot_buckets equal steps up to max_slots
  (e.g. 4 buckets of 20 slots: 5, 10, 15, 20); 1 bucket = always every slot."""
  buckets = max(1, min(config.slot_buckets, max_slots))
  return tuple(sorted({-(-max_slots * i // buckets) for i in range(1, buckets + 1)}))


def _observations(batch):
  """Every observation a batch holds: s_t, s_t+1 and, for n-step targets, s_t+L."""
  obs = [batch.obs, batch.next_obs]
  if batch.multi_step is not None:
    obs.append(batch.multi_step.obs)
  return obs


def batch_fill(batch):
  """int32: the most patch slots any observation of the batch fills."""
  return jnp.max(jnp.stack([jnp.max(jnp.sum(o.patch_mask.astype(jnp.int32), axis=-1))
                            for o in _observations(batch)]))


def trim_slots(batch, num_slots: int):
  """The batch with every per-slot field cut to its first `num_slots` slots."""
  def trim(obs):
    return obs.replace(**{name: getattr(obs, name)[:, :num_slots] for name in SLOT_FIELDS
                          if getattr(obs, name) is not None})
  batch = batch.replace(obs=trim(batch.obs), next_obs=trim(batch.next_obs))
  if batch.multi_step is not None:
    batch = batch.replace(multi_step=batch.multi_step.replace(obs=trim(batch.multi_step.obs)))
  return batch


def pad_q(out, max_slots: int):
  """Q-values over the full action space: the interactions of slots the network did not
  compute (beyond its input's width) are -inf, as padded slots' are."""
  missing = (max_slots - out.mask.shape[1]) * O.NUM_INTERACTIONS
  if missing == 0:
    return out
  pad = jnp.full(out.q.shape[:1] + (missing,), -jnp.inf, out.q.dtype)
  return out.replace(q=jnp.concatenate([out.q, pad], axis=-1))


def target_q_values(q_fn, observations):
  """[q_fn(o) for o in observations], from one forward over their concatenation (the
  same values: every row of a forward is computed on its own)."""
  if len(observations) == 1:
    return [q_fn(o) for o in observations]
  sizes = [o.patch_mask.shape[0] for o in observations]
  joined = jax.tree.map(lambda *x: jnp.concatenate(x, axis=0), *observations)
  q = q_fn(joined)
  return jnp.split(q, list(itertools.accumulate(sizes))[:-1], axis=0)


def object_model_forecast(network, params, out, batch):
  """(F [B, N, D], is_interaction [B]): eq. 8's forecast for every slot at t given the
  batch's actions, and which transitions are object interactions (Algorithm 1, lines 6-8:
  the object model trains on those only; filler samples of weight 0 are not)."""
  is_interaction = (batch.action >= O.NUM_NAV) & (batch.weight > 0)
  slot, interaction = O.decode_interaction(batch.action)
  slot = jnp.maximum(slot, 0)  # navigation rows are masked out by is_interaction
  forecast = network.apply(params, out.z_obj, out.relation, slot, interaction,
                           method=type(network).object_model)
  return forecast, is_interaction


def make_loss(config, network, value_bounds=None):
  """loss_fn(params, target_params, batch, key, advantage_learning=None, num_slots=None)
  -> (L = L_DQN + beta L_model (eq. 9), (metrics, td_error [B])). metrics holds dqn_loss
  and, for roma, model_loss as differentiable values, so each term's gradient can be
  taken on its own. advantage_learning: alpha for this update (a float or traced); None =
  the config's. num_slots (static): compute on the first num_slots patch slots only (see
  the module docstring; exact when the batch fills no more). value_bounds: (low, high)
  for the bootstrapped value (TrainConfig.clip_bootstrap)."""

  def loss_fn(params, target_params, batch, key, advantage_learning=None, num_slots=None):
    max_slots = batch.obs.patch_mask.shape[1]
    if num_slots is not None and num_slots < max_slots:
      batch = trim_slots(batch, num_slots)
    apply = lambda p, obs: pad_q(network.apply(p, obs), max_slots)
    out = apply(params, batch.obs)
    out_next = apply(params, batch.next_obs)                  # Double-Q argmax and z_{t+1}
    model_metrics = {}  # reported after dqn_loss and q_mean, the metrics.csv column order
    if config.agent == "roma":
      forecast, is_interaction = object_model_forecast(network, params, out, batch)
      model_loss, model_aux = objectives.contrastive_object_loss(
          forecast, out.z_obj, out_next.z_obj, out.mask,
          out_next.mask & (batch.weight > 0)[:, None],  # filler samples give no negatives
          is_interaction, key,
          tau=config.model_tau, clip=config.model_clip, num_negatives=config.model_negatives,
          weights=batch.weight,  # prioritized replay: IS-weighted, as L_DQN is
          kernel=config.model_kernel,
          draw_slots=max_slots)  # the negatives of the full width, whatever num_slots
      model_metrics.update(model_loss=model_loss, model_anchors=model_aux["num_anchors"],
                           positive_cosine=model_aux["positive_cosine"],
                           **positive_match_rates(model_aux["positive_index"],
                                                  batch.obs.object_index,
                                                  batch.next_obs.object_index))
    # Q_old (the target network) at s_t+1 (eq. 1) or s_t+L (n-step), and at s_t for
    # advantage learning (beyond the paper; see TrainConfig): one forward over both.
    boot_obs = batch.next_obs if config.n_step == 1 else batch.multi_step.obs
    q_old = target_q_values(
        lambda obs: apply(target_params, obs).q,
        [boot_obs] + ([batch.obs] if config.advantage_learning else []))
    alpha = config.advantage_learning if advantage_learning is None else advantage_learning
    advantage = dict(advantage_learning=alpha,
                     q_target=q_old[1] if config.advantage_learning else None,
                     value_bounds=value_bounds)
    if config.n_step == 1:                                    # eq. 1
      dqn_loss, dqn_aux = objectives.double_dqn_loss(
          out.q, out_next.q, q_old[0], batch.action, batch.reward, batch.terminated,
          config.gamma, weights=batch.weight, **advantage)
    else:  # n-step Double DQN: the same target, bootstrapped from s_{t+L}
      target = batch.multi_step
      out_boot = apply(params, target.obs)                    # Double-Q argmax at s_t+L
      dqn_loss, dqn_aux = objectives.double_dqn_loss(
          out.q, out_boot.q, q_old[0], batch.action, target.reward,
          target.terminated, target.discount, weights=batch.weight, **advantage)
    q_taken = jnp.take_along_axis(out.q, batch.action[:, None], axis=1)[:, 0]
    metrics = dict(dqn_loss=dqn_loss, q_mean=jnp.sum(q_taken * batch.weight)
                   / jnp.maximum(jnp.sum(batch.weight), 1.0), **model_metrics)
    loss = dqn_loss
    if config.agent == "roma":
      loss = loss + config.model_beta * model_loss              # eq. 9
    return loss, (metrics, dqn_aux["td_error"])

  return loss_fn


def make_gradient_step(config, loss_fn, optimizer):
  """gradient_step(params, target_params, opt_state, batch, key, advantage_learning=None,
  num_slots=None) -> (params, target_params, opt_state, metrics, td_error [B]): one update
  of L = L_DQN + beta L_model (eq. 9, `loss_fn` from make_loss) and the soft target update
  (Algorithm 1, lines 5-12). With num_slots None the update runs at the narrowest of
  slot_widths(config, N_max) that holds the batch (one lax.switch branch per width; under
  vmap a switch would run every branch, so train over seeds with `train.map_seeds`);
  metrics["update_slots"] is the width used."""

  def step_at(num_slots, advantage_learning, params, target_params, opt_state, batch, key):
    grads, (metrics, td_error) = jax.grad(loss_fn, has_aux=True)(
        params, target_params, batch, key, advantage_learning, num_slots)
    updates, opt_state = optimizer.update(grads, opt_state, params)
    params = optax.apply_updates(params, updates)
    # Soft target update after every gradient step (C.1, Algorithm 1 line 12).
    target_params = optax.incremental_update(params, target_params, config.target_smoothing)
    metrics["grad_norm"] = optax.global_norm(grads)
    metrics["update_slots"] = jnp.float32(batch.obs.patch_mask.shape[1] if num_slots is None
                                          else num_slots)
    return params, target_params, opt_state, metrics, td_error

  def gradient_step(params, target_params, opt_state, batch, key, advantage_learning=None,
                    num_slots=None):
    args = (params, target_params, opt_state, batch, key)
    widths = slot_widths(config, batch.obs.patch_mask.shape[1])
    if num_slots is not None or len(widths) == 1:
      return step_at(num_slots, advantage_learning, *args)
    branch = jnp.searchsorted(jnp.array(widths), batch_fill(batch), side="left")
    branches = [functools.partial(step_at, w, advantage_learning) for w in widths]
    return jax.lax.switch(jnp.minimum(branch, len(widths) - 1), branches, *args)

  return gradient_step
