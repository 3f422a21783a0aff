"""Losses of ROMA: Double DQN (eq. 1), the contrastive object model (eqs. 6, 12-14) and
the paper's baselines' auxiliary losses (App. C.2: scene model eqs. 15-17, beta-VAEs eqs.
18-19, OCN eq. 20).

Pure functions of arrays (no Flax), batched over a leading batch axis B.
"""
from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp

COSINE_EPS = 1e-8
# eq. 14's kernel u.w: "dot" is the paper's dot product; "cosine" (beyond the paper's final
# choice, one it reports trying in App. C.2) scores unit vectors, so |s_k| <= 2 / tau
# whatever the encodings' scale.
MODEL_KERNELS = ("dot", "cosine")


def return_bounds(success_reward, step_penalty, gamma):
  """(low, high) of every discounted return when each step pays step_penalty until a
  terminal success pays success_reward: a return is a mix
  (1 - gamma^k) step_penalty / (1 - gamma) + gamma^k success_reward over the step k of
  success (k = inf: never), so it lies between those two values."""
  forever = step_penalty / (1.0 - gamma)
  return min(forever, success_reward), max(forever, success_reward)


def double_dqn_loss(q, q_next_online, q_next_target, actions, rewards, terminated, gamma,
                    weights=None, q_target=None, advantage_learning=0.0, value_bounds=None):
  """Double DQN squared TD error (eq. 1) -> (loss, aux).

  q, q_next_online, q_next_target [B, A] (padded actions -inf); actions int [B];
  rewards, terminated [B]; weights [B] optional valid-sample mask. gamma is a scalar, or
  [B] per-sample discounts (gamma^L for n-step targets, where `rewards` are the n-step sums).
  y = r + gamma * (1 - terminated) * Q_old(s', argmax_a Q(s', a)): the online network
  picks a', the target network values it; truncation bootstraps (only `terminated`
  cuts it). loss = sum(w * (y - Q(s, a))^2) / max(sum(w), 1).

  Beyond the paper: with advantage_learning = alpha > 0 and q_target = Q_old(s, .) [B, A],
  the target is advantage learning's (Baird 1999; Bellemare et al. 2016, with DQN's
  target network), y - alpha (max_b Q_old(s, b) - Q_old(s, a)). It keeps the greedy
  policy's values and widens the gap to every other action by 1 / (1 - alpha).

  Beyond the paper: value_bounds = (low, high) clips the bootstrapped value
  Q_old(s', a') into the range every discounted return of the task lies in
  (return_bounds); advantage learning's term is applied after, since its values of
  non-greedy actions may leave that range by design.
  """
  batch = q.shape[0]
  weights = jnp.ones((batch,), jnp.float32) if weights is None else weights
  weights = weights.astype(jnp.float32)
  next_action = jnp.argmax(q_next_online, axis=-1)  # -inf (padded) entries never win
  next_value = jnp.take_along_axis(q_next_target, next_action[:, None], axis=-1)[:, 0]
  # Guard: a -inf next value (only if every action were padded) must not give NaN.
  bootstrap = jnp.logical_not(terminated.astype(bool)) & jnp.isfinite(next_value)
  if value_bounds is not None:
    next_value = jnp.clip(next_value, *value_bounds)
  next_value = jnp.where(bootstrap, next_value, 0.0)
  target = rewards.astype(jnp.float32) + gamma * next_value
  # alpha may be traced (e.g. vmapped over): then the term is applied whenever q_target
  # is given, and alpha 0 leaves eq. 1's target.
  traced = isinstance(advantage_learning, jax.Array)
  if not traced and advantage_learning and q_target is None:
    raise ValueError("advantage_learning > 0 needs q_target, Q_old(s, .)")
  if q_target is not None and (traced or advantage_learning):
    taken_old = jnp.take_along_axis(q_target, actions.astype(jnp.int32)[:, None], axis=-1)[:, 0]
    # A real sample took a valid action, so its gap is finite (fillers are masked below);
    # padded entries (-inf) never win the max.
    target = target - advantage_learning * (jnp.max(q_target, axis=-1) - taken_old)
  target = jax.lax.stop_gradient(target)
  q_taken = jnp.take_along_axis(q, actions.astype(jnp.int32)[:, None], axis=-1)[:, 0]
  # Masked-out samples may hold a -inf (padded) Q; keep them out of the arithmetic.
  td_error = jnp.where(weights > 0, q_taken - target, 0.0)
  loss = jnp.sum(weights * td_error ** 2) / jnp.maximum(jnp.sum(weights), 1.0)
  aux = dict(td_error=td_error, q_taken=q_taken, target=target, next_action=next_action,
             q_mean=jnp.sum(jnp.where(weights > 0, q_taken, 0.0) * weights)
             / jnp.maximum(jnp.sum(weights), 1.0))
  return loss, aux


def cosine_similarity_matrix(a, b):
  """a [B, N, D], b [B, M, D] -> cos [B, N, M]."""
  a = a / jnp.maximum(jnp.linalg.norm(a, axis=-1, keepdims=True), COSINE_EPS)
  b = b / jnp.maximum(jnp.linalg.norm(b, axis=-1, keepdims=True), COSINE_EPS)
  return jnp.einsum("bnd,bmd->bnm", a, b)


def select_positives(z_t, z_next, mask_next):
  """Positive index [B, N]: the valid next slot with the highest cosine similarity to
  each z_t^{o,i} (section 4.2). A discrete choice: no gradient flows through it."""
  cos = cosine_similarity_matrix(jax.lax.stop_gradient(z_t), jax.lax.stop_gradient(z_next))
  cos = jnp.where(mask_next[:, None, :], cos, -jnp.inf)
  return jnp.argmax(cos, axis=-1).astype(jnp.int32), jnp.max(cos, axis=-1)


def sample_negative_indices(key, mask_next, positive_index, num_negatives,
                            draw_slots: Optional[int] = None):
  """K negatives per anchor, uniform with replacement over the batch's valid next-step
  slots (pool of B * N, padding excluded) minus the anchor's own positive.

  `draw_slots` >= N (static): draw as for that many slots and keep the first N, so a
  batch cut to its first N slots (learner.trim_slots) gets the negatives it would get
  at full width: the valid slots keep their order, hence their ranks in the pool.

  Returns (flat indices into the [B * N] pool [B, N, K] int32, has_negatives [B, N]
  bool: False when the positive is the only valid encoding of the pool).
  """
  batch, slots = mask_next.shape
  pool_valid = mask_next.reshape(-1)
  num_valid = jnp.sum(pool_valid.astype(jnp.int32))
  # Valid flat indices first, in order; rank[p] = position of pool entry p among them.
  valid_order = jnp.argsort(jnp.logical_not(pool_valid), stable=True).astype(jnp.int32)
  rank = jnp.cumsum(pool_valid.astype(jnp.int32)) - 1
  positive_flat = jnp.arange(batch, dtype=jnp.int32)[:, None] * slots + positive_index
  positive_rank = rank[positive_flat]                                     # [B, N]
  # Draw among num_valid - 1 candidates, then skip over the positive's rank.
  drawn = slots if draw_slots is None else max(draw_slots, slots)
  draw = jax.random.randint(key, (batch, drawn, num_negatives), 0,
                            jnp.maximum(num_valid - 1, 1))[:, :slots]
  draw = jnp.where(draw >= positive_rank[..., None], draw + 1, draw)
  draw = jnp.clip(draw, 0, batch * slots - 1)
  return valid_order[draw], jnp.broadcast_to(num_valid > 1, (batch, slots))


def contrastive_object_loss(F, z_t, z_next, mask_t, mask_next, is_interaction, key, tau,
                            clip: Optional[float] = 85.0, num_negatives: int = 20,
                            negative_index=None, weights=None, kernel: str = "dot",
                            draw_slots: Optional[int] = None):
  """ROMA's contrastive object-model loss (eqs. 6, 12-14; A.1.1) -> (loss, aux).

  F [B, N, D]: object-model predictions for the slots at t (eq. 8); z_t, z_next
  [B, N, D]: object encodings at t and t+1; mask_t, mask_next [B, N]; is_interaction
  [B]. Per anchor (valid slot of an interaction transition whose next step has a valid
  slot): loss = log(1 + sum_k exp(min((F.z_k^- - F.z_+) / tau, clip))) as a logsumexp
  over [0, s_1..s_K]. The paper's max(., m) is an upper bound, i.e. min (docs/agent.md);
  clip=None leaves it unclipped. `negative_index` [B, N, K] (flat pool indices)
  overrides the sampling (the key is then unused). Mean over anchors; 0 if none.
  `weights` [B] optional per-transition weights (prioritized replay's importance-sampling
  correction): the mean over anchors is then weighted by their transition's weight, so
  the object model's objective is the one under uniform replay. 0/1 weights (the uniform
  sampler's mask) give exactly the unweighted mean.
  `draw_slots`: see sample_negative_indices (for a batch cut to its first N slots).
  `kernel` "dot" scores F.z (the paper's); "cosine" scores F.z / (|F| |z|), so the scores
  are bounded by 2 / tau and cannot grow with the encodings (docs/notebook/notebook.md sec. 17).
  The t+1 encodings (positives and negatives) carry gradient, as eq. 6 is read here.
  Padded slots and non-anchors are zeroed first (garbage there changes nothing). To
  drop invalid replay samples, AND their mask into is_interaction and mask_next.

  aux: num_anchors, positive_cosine (mean over anchors), positive_index [B, N] (next
  slot chosen as z_+, -1 where no anchor), negative_index [B, N, K] (flat indices into
  the B * N next-step pool), clip_fraction (share of anchor scores s_k above the clip),
  per_anchor_loss [B, N] (0 where no anchor), forecast_error [B, N] (1 - cos(F, z_+) at
  anchors, 0 elsewhere; held out of the gradient), scores [B, N, K] (s_k before the clip, for
  analysis; meaningful at anchors only).
  """
  if kernel not in MODEL_KERNELS:
    raise ValueError(f"Unknown model_kernel {kernel!r}; valid: {', '.join(MODEL_KERNELS)}")
  mask_next = mask_next.astype(bool)
  has_next = jnp.any(mask_next, axis=-1)
  anchor = (mask_t.astype(bool) & is_interaction.astype(bool)[:, None]
            & has_next[:, None])
  # Zero what is not an anchor / padding so garbage there (even NaN) reaches neither the
  # value nor the gradient (0 * NaN would poison the backward pass).
  F = jnp.where(anchor[..., None], F, 0.0)
  z_t = jnp.where(anchor[..., None], z_t, 0.0)
  z_next = jnp.where(mask_next[..., None], z_next, 0.0)
  batch, slots, dim = z_next.shape
  positive_index, positive_cos = select_positives(z_t, z_next, mask_next)

  if negative_index is None:
    negative_index, has_negatives = sample_negative_indices(
        key, mask_next, positive_index, num_negatives, draw_slots)
  else:
    has_negatives = jnp.broadcast_to(jnp.sum(mask_next) > 1, (batch, slots))
  unit = lambda x: x / jnp.maximum(jnp.linalg.norm(x, axis=-1, keepdims=True), COSINE_EPS)
  # The positive keeps its gradient: only its index was chosen without one.
  z_positive = jnp.take_along_axis(z_next, positive_index[..., None], axis=1)  # [B, N, D]
  # The forecast's own error, 1 - cos(F, z_+), whatever the kernel: it does not depend on
  # the negatives drawn (for analysis; no gradient is meant to flow from it).
  forecast_error = 1.0 - jnp.sum(unit(F) * unit(z_positive), -1)
  if kernel == "cosine":  # after the positives' choice, which is cosine already (sec. 4.2)
    F, z_next, z_positive = unit(F), unit(z_next), unit(z_positive)
  pool = z_next.reshape(batch * slots, dim)
  positive_logit = jnp.sum(F * z_positive, axis=-1)                        # F.z_+
  negative_logit = jnp.einsum("bnd,bnkd->bnk", F, pool[negative_index])    # F.z_k^-
  scores = (negative_logit - positive_logit[..., None]) / tau              # s_k (eq. 14)
  raw_scores = scores
  clipped = jnp.zeros(scores.shape, bool) if clip is None else scores > clip
  if clip is not None:
    scores = jnp.minimum(scores, clip)
  scores = jnp.where(has_negatives[..., None], scores, -jnp.inf)  # no negatives: log(1) = 0
  # log(1 + sum_k exp(s_k)) = logsumexp([0, s_1, ..., s_K]) (eq. 12, stable).
  per_anchor = jax.nn.logsumexp(
      jnp.concatenate([jnp.zeros(scores.shape[:-1] + (1,), scores.dtype), scores], -1),
      axis=-1)
  count = jnp.sum(anchor.astype(jnp.float32))
  denom = jnp.maximum(count, 1.0)
  # Self-normalised like double_dqn_loss, sum(w * l) / sum(w) over anchors; with no
  # weights (or 0/1 ones) this is exactly the plain mean over anchors.
  weights = jnp.ones((batch,), jnp.float32) if weights is None else weights
  anchor_weight = jnp.where(anchor, weights.astype(jnp.float32)[:, None], 0.0)
  total_weight = jnp.sum(anchor_weight)
  loss = (jnp.sum(anchor_weight * jnp.where(anchor, per_anchor, 0.0))
          / jnp.where(total_weight > 0, total_weight, 1.0))
  aux = dict(
      num_anchors=count,
      positive_cosine=jnp.sum(jnp.where(anchor, positive_cos, 0.0)) / denom,
      positive_index=jnp.where(anchor, positive_index, -1),
      negative_index=negative_index,
      clip_fraction=jnp.sum(jnp.where(anchor[..., None] & has_negatives[..., None],
                                      clipped, False).astype(jnp.float32))
      / jnp.maximum(count * negative_index.shape[-1], 1.0),
      per_anchor_loss=jnp.where(anchor, per_anchor, 0.0),
      forecast_error=jax.lax.stop_gradient(jnp.where(anchor, forecast_error, 0.0)),
      scores=raw_scores,
  )
  return loss, aux


# ---------------------------------------------------------------------------------------
# The paper's baselines' auxiliary losses (App. C.2, eqs. 15-20; issue 67).


def _weighted_mean(per_item, valid, weights):
  """sum(w * l) / sum(w) over the valid items (as double_dqn_loss); 0 if none.
  per_item, valid [B, ...]; weights [B] or None."""
  w = jnp.ones(valid.shape[:1], jnp.float32) if weights is None else weights
  w = jnp.where(valid, jnp.reshape(w.astype(jnp.float32), (-1,) + (1,) * (valid.ndim - 1)),
                0.0)
  total = jnp.sum(w)
  return jnp.sum(w * jnp.where(valid, per_item, 0.0)) / jnp.where(total > 0, total, 1.0)


def scene_contrastive_loss(F, z_next, key, tau, clip: Optional[float] = 85.0,
                           num_negatives: int = 20, negative_index=None, weights=None,
                           valid=None, kernel: str = "dot"):
  """The Scene Model's CPC loss (eqs. 15-17) -> (loss, aux).

  F [B, D]: f_model^kappa([z_t^kappa, z_t^a]) (eq. 17); z_next [B, D]: the next step's
  ego encodings z_{t+1}^ego. The positive of transition b is z_next[b]; its K negatives
  are other valid transitions' next encodings, drawn uniformly with replacement from the
  batch (the sample itself excluded). As eq. 12 for the object model, -log p (eq. 16) is
  log(1 + sum_k exp(min((F.z_k^- - F.z_+) / tau, clip))) (Table 3: m = 85, K = 20).
  `negative_index` [B, K] overrides the draw; `valid` [B] masks transitions out (as
  anchors and as negatives);
  `weights` [B]: per-transition weights (self-normalised mean). `kernel` as in
  contrastive_object_loss.
  aux: scores [B, K] (before the clip), negative_index, accuracy (share of transitions
  whose positive outscores every negative).
  """
  if kernel not in MODEL_KERNELS:
    raise ValueError(f"Unknown model_kernel {kernel!r}; valid: {', '.join(MODEL_KERNELS)}")
  batch = F.shape[0]
  valid = jnp.ones((batch,), bool) if valid is None else valid.astype(bool)
  if negative_index is None:  # uniform over the other valid transitions (one pool of B)
    own = jnp.arange(batch, dtype=jnp.int32)[None]
    negative_index = sample_negative_indices(key, valid[None], own, num_negatives)[0][0]
  usable = valid[negative_index] & (negative_index != jnp.arange(batch)[:, None])
  # Invalid transitions are zeroed first, so garbage there (even NaN) reaches neither the
  # value nor the gradient, also as another transition's negative.
  F = jnp.where(valid[:, None], F, 0.0)
  z_next = jnp.where(valid[:, None], z_next, 0.0)
  if kernel == "cosine":
    unit = lambda x: x / jnp.maximum(jnp.linalg.norm(x, axis=-1, keepdims=True), COSINE_EPS)
    F, z_next = unit(F), unit(z_next)
  positive = jnp.sum(F * z_next, -1)                                   # F.z_+  [B]
  negative = jnp.einsum("bd,bkd->bk", F, z_next[negative_index])       # F.z_k^- [B, K]
  scores = (negative - positive[:, None]) / tau
  capped = scores if clip is None else jnp.minimum(scores, clip)
  capped = jnp.where(usable, capped, -jnp.inf)   # none usable (one valid sample): log(1) = 0
  per_item = jax.nn.logsumexp(
      jnp.concatenate([jnp.zeros((batch, 1), scores.dtype), capped], -1), axis=-1)
  loss = _weighted_mean(per_item, valid, weights)
  aux = dict(scores=scores, negative_index=negative_index,
             accuracy=_weighted_mean(jnp.all((scores < 0) | ~usable, -1).astype(jnp.float32),
                                     valid, None))
  return loss, aux


def gaussian_kl(mean, log_std):
  """KL(N(mean, exp(log_std)^2) || N(0, I)), summed over the last axis."""
  var = jnp.exp(2.0 * log_std)
  return 0.5 * jnp.sum(var + mean ** 2 - 1.0 - 2.0 * log_std, axis=-1)


def beta_vae_loss(reconstruction, target, mean, log_std, beta_kl, mask=None,
                  weights=None):
  """The beta-VAE loss of the Object (eq. 18) and Scene (eq. 19) beta-VAEs -> (loss, aux).

  Per image: ||f_recon(z) - x||^2 + beta_kl KL(q(z | x) || N(0, I)), with q a diagonal
  gaussian of mean `mean` (the agent's encoding z) and log standard deviation `log_std`.
  (Eqs. 18-19 print "- beta_kl KL"; the beta-VAE of Higgins et al., which they cite, adds
  it: a subtracted KL would reward an unbounded posterior, so it is read as a sign slip.)
  Object VAE: reconstruction, target [B, N, ...image], mean, log_std [B, N, D], mask
  [B, N]: the sum over the visible patches of eq. 18, then the mean over transitions.
  Scene VAE: [B, ...image], [B, D] and mask None (one image a transition).
  Images are compared as given (the caller scales uint8 pixels, e.g. to [0, 1]).
  `weights` [B]: per-transition weights (self-normalised mean).
  aux: reconstruction (squared error per image, mean over images), kl (per image).
  """
  lead = mean.shape[:-1]                                   # [B] or [B, N]
  mask = jnp.ones(lead, bool) if mask is None else mask.astype(bool)
  err = jnp.reshape((reconstruction - target) ** 2, lead + (-1,)).sum(-1)
  kl = gaussian_kl(mean, log_std)
  err, kl = jnp.where(mask, err, 0.0), jnp.where(mask, kl, 0.0)
  per_image = err + beta_kl * kl
  per_item = per_image.reshape(lead[0], -1).sum(-1)        # eq. 18: sum over visible i
  valid = jnp.ones(lead[:1], bool)
  loss = _weighted_mean(per_item, valid, weights)
  images = jnp.maximum(jnp.sum(mask.astype(jnp.float32)), 1.0)
  aux = dict(reconstruction=jnp.sum(err) / images, kl=jnp.sum(kl) / images)
  return loss, aux


def ocn_loss(z_t, z_next, mask_t, mask_next, tau, weights=None):
  """The Object-Contrastive Network's n-tuplet loss with a temperature (eq. 20) -> (loss, aux).

  z_t, z_next [B, N, D]: object encodings at t and t+1; mask_t, mask_next [B, N]. Each
  valid slot of t is an anchor f = z_t^{o,i} (when its next step has a valid slot); its
  positive f^+ is the valid next-step encoding nearest in L2 (Pirk et al.: the choice
  carries no gradient), its negatives every other valid next-step encoding of the same
  transition; -log softmax of f.f' / tau at the positive. An anchor whose next step has
  one valid slot only scores log(1) = 0. Mean over anchors (weighted by `weights` [B]).
  aux: positive_index [B, N] (-1 where no anchor), num_anchors.
  """
  mask_t, mask_next = mask_t.astype(bool), mask_next.astype(bool)
  anchor = mask_t & jnp.any(mask_next, -1, keepdims=True)
  z_t = jnp.where(mask_t[..., None], z_t, 0.0)
  z_next = jnp.where(mask_next[..., None], z_next, 0.0)
  a, b = jax.lax.stop_gradient(z_t), jax.lax.stop_gradient(z_next)
  dist = (jnp.sum(a ** 2, -1)[..., :, None] + jnp.sum(b ** 2, -1)[..., None, :]
          - 2.0 * jnp.einsum("bnd,bmd->bnm", a, b))
  dist = jnp.where(mask_next[:, None, :], dist, jnp.inf)
  positive_index = jnp.argmin(dist, -1).astype(jnp.int32)                # [B, N]
  logits = jnp.einsum("bnd,bmd->bnm", z_t, z_next) / tau
  logits = jnp.where(mask_next[:, None, :], logits, -jnp.inf)
  positive = jnp.take_along_axis(logits, positive_index[..., None], -1)[..., 0]
  per_anchor = jax.nn.logsumexp(jnp.where(anchor[..., None], logits, 0.0), -1) - jnp.where(
      anchor, positive, 0.0)
  loss = _weighted_mean(per_anchor, anchor, weights)
  aux = dict(positive_index=jnp.where(anchor, positive_index, -1),
             num_anchors=jnp.sum(anchor.astype(jnp.float32)))
  return loss, aux
