"""Uniform replay with frame sharing: one stored observation per transition.

Collection uses `roma_jax.env.next_step.NextStepAutoReset`, so per environment the
observations are one plain sequence o_0, o_1, ... and s_{t+1} of transition t is simply
the next frame of the same environment. Each environment owns a ring of `length`
frames (`length = capacity // num_envs + 1`: the newest frame has no successor yet, so
the ring holds exactly `capacity // num_envs` sampleable transitions when full).

Slot semantics: frame k of an environment holds the observation o_k the agent acted on
and what happened when it acted: (a_k, r_k, terminated_k, truncated_k, valid_k) with
valid_k = not is_reset_k. Transition k = (o_k, a_k, r_k, terminated_k, truncated_k,
o_{k+1}). When an episode ends at step k, o_{k+1} is its true final observation, and
the step taken from o_{k+1} is a reset step (action ignored), so frame k+1 is invalid:
a terminal transition never carries the next episode's first observation.

The training loop, per env step (batched over environments):

    obs = ts.observation
    action = policy(obs)
    state, ts, is_reset = wrapped.step(key, state, action, params)
    buffer = replay_add(buffer, obs, action, ts.reward, ts.terminated, ts.truncated,
                        is_reset)

or collects T steps with `lax.scan` and calls `replay_add_sequence` once. n-step return
targets (`replay_sample(..., n_step=n, gamma=g)`) are read from the same rings at
sampling time, so they cost no extra storage. Jit the
functions that take a buffer with `donate_argnums=0` (or carry the buffer through one
jitted train step) so the multi-hundred-MB frame arrays are updated in place.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple, Optional, Sequence

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from roma_jax.env.types import Observation

OBSERVATION_FIELDS = tuple(f.name for f in dataclasses.fields(Observation))
PIXEL_FIELDS = ("ego", "patches")
PIXEL_AGENT_FIELDS = ("ego", "patches", "patch_mask", "loc", "object_index")
GT_AGENT_FIELDS = ("patch_mask", "loc", "gt_features", "object_index")


@struct.dataclass
class ReplayBuffer:
  """Per-environment rings of frames; every per-slot array is [num_envs, length].

  Fields not requested at `replay_init` are None in `frames` (not stored)."""
  frames: Observation       # leaves [num_envs, length, ...]
  action: jax.Array         # int32
  reward: jax.Array         # float32
  terminated: jax.Array     # bool
  truncated: jax.Array      # bool
  valid: jax.Array          # bool: the transition starting at this frame is not a reset step
  write_pos: jax.Array      # int32 scalar: ring slot the next frame goes to (all envs alike)
  num_frames: jax.Array     # int32 scalar: frames held per env (saturates at length)
  # Prioritized replay only (`replay_init(..., prioritized=True)`), else None: the
  # sampling weight p_i = (|delta_i| + eps)^alpha of each transition, and the largest p
  # so far, which new transitions get so that each is replayed soon after it arrives.
  priority: Optional[jax.Array] = None      # float32 [num_envs, length]
  max_priority: Optional[jax.Array] = None  # float32 scalar

  @property
  def num_envs(self) -> int:
    return self.action.shape[0]

  @property
  def length(self) -> int:
    return self.action.shape[1]

  @property
  def capacity(self) -> int:
    """Sampleable transitions when full."""
    return self.num_envs * (self.length - 1)


@struct.dataclass
class Transition:
  obs: Observation          # leaves [B, ...]; unstored fields are None
  action: jax.Array         # int32 [B]
  reward: jax.Array         # float32 [B]
  terminated: jax.Array     # bool [B]
  truncated: jax.Array      # bool [B]
  next_obs: Observation     # leaves [B, ...]
  weight: jax.Array         # float32 [B]: 1 for a real sample, 0 for a filler
  multi_step: Optional["MultiStepTarget"] = None  # only when sampled with n_step > 1


@struct.dataclass
class MultiStepTarget:
  """What an n-step return target needs for transition t (beyond the paper's eq. 1,
  which is one-step): L = steps used, 1..n. The window stops early at the episode's end
  (a done step is the last one used) and at the newest frame (its successor is not
  written yet), so L < n there."""
  reward: jax.Array         # float32 [B]: sum_{j<L} gamma^j r_{t+j}
  discount: jax.Array       # float32 [B]: gamma^L
  terminated: jax.Array     # bool [B]: the episode terminated at step t+L-1 (no bootstrap)
  steps: jax.Array          # int32 [B]: L
  obs: Observation          # leaves [B, ...]: s_{t+L}, the observation bootstrapped from


class ObservationBytes(NamedTuple):
  pixels: int  # uint8 pixel fields (ego, patches) among the stored fields
  stored: int  # all stored fields


def _check_fields(example_obs: Observation, fields: Sequence[str]) -> tuple[str, ...]:
  fields = tuple(fields)
  unknown = set(fields) - set(OBSERVATION_FIELDS)
  if unknown:
    raise ValueError(f"Unknown observation field(s) {sorted(unknown)}; "
                     f"valid: {OBSERVATION_FIELDS}")
  missing = [f for f in fields if getattr(example_obs, f) is None]
  if missing:
    raise ValueError(f"Field(s) {missing} are None in the example observation "
                     "(symbolic env without pixels?)")
  return fields


def _select_fields(obs: Observation, fields: Sequence[str]) -> Observation:
  return Observation(**{f: (getattr(obs, f) if f in fields else None)
                        for f in OBSERVATION_FIELDS})


def _stored_fields(buffer: ReplayBuffer) -> tuple[str, ...]:
  return tuple(f for f in OBSERVATION_FIELDS if getattr(buffer.frames, f) is not None)


def _nbytes(x) -> int:
  # Works for arrays and ShapeDtypeStructs (e.g. a buffer built under jax.eval_shape).
  return int(np.prod(x.shape, dtype=np.int64)) * np.dtype(x.dtype).itemsize


def replay_init(example_obs: Observation, num_envs: int, capacity: int,
                fields: Sequence[str] = PIXEL_AGENT_FIELDS,
                prioritized: bool = False) -> ReplayBuffer:
  """Empty buffer. `example_obs` is ONE env's observation (arrays or ShapeDtypeStructs,
  e.g. `env.observation_shapes(params)`); `capacity` counts transitions over all envs.
  `prioritized` adds the priorities of `replay_sample_prioritized`."""
  fields = _check_fields(example_obs, fields)
  if capacity < num_envs:
    raise ValueError(f"capacity={capacity} must be >= num_envs={num_envs}")
  length = capacity // num_envs + 1
  lead = (num_envs, length)
  frames = Observation(**{
      f: (jnp.zeros(lead + tuple(getattr(example_obs, f).shape),
                    getattr(example_obs, f).dtype) if f in fields else None)
      for f in OBSERVATION_FIELDS})
  return ReplayBuffer(frames=frames, action=jnp.zeros(lead, jnp.int32),
                      reward=jnp.zeros(lead, jnp.float32), terminated=jnp.zeros(lead, bool),
                      truncated=jnp.zeros(lead, bool), valid=jnp.zeros(lead, bool),
                      write_pos=jnp.int32(0), num_frames=jnp.int32(0),
                      priority=jnp.zeros(lead, jnp.float32) if prioritized else None,
                      max_priority=jnp.float32(1.0) if prioritized else None)


def replay_add(buffer: ReplayBuffer, obs_batch: Observation, action, reward, terminated,
               truncated, is_reset) -> ReplayBuffer:
  """Appends one frame per env: o_t (leaves [num_envs, ...]) and what acting on it gave."""
  add_time = lambda x: None if x is None else jnp.asarray(x)[None]
  return replay_add_sequence(
      buffer, jax.tree.map(add_time, obs_batch), add_time(action), add_time(reward),
      add_time(terminated), add_time(truncated), add_time(is_reset))


def replay_add_sequence(buffer: ReplayBuffer, obs: Observation, action, reward, terminated,
                        truncated, is_reset) -> ReplayBuffer:
  """Appends T steps at once; everything is time-major: obs leaves [T, num_envs, ...],
  the rest [T, num_envs] (the layout `lax.scan` collection produces)."""
  num_steps = jnp.shape(action)[0]  # static
  length = buffer.length
  chex.assert_shape(action, (num_steps, buffer.num_envs))
  obs = _select_fields(obs, _stored_fields(buffer))
  per_slot = dict(frames=obs, action=jnp.asarray(action, jnp.int32),
                  reward=jnp.asarray(reward, jnp.float32),
                  terminated=jnp.asarray(terminated, bool),
                  truncated=jnp.asarray(truncated, bool),
                  valid=~jnp.asarray(is_reset, bool))
  if buffer.priority is not None:
    per_slot["priority"] = jnp.full(jnp.shape(action), buffer.max_priority, jnp.float32)
  # Only the newest `length` steps survive a chunk longer than the ring; dropping the
  # rest statically also keeps the scatter indices unique.
  skip = max(num_steps - length, 0)
  kept = num_steps - skip
  slots = (buffer.write_pos + skip + jnp.arange(kept, dtype=jnp.int32)) % length

  def write(stored, new):
    # [T, num_envs, ...] -> [num_envs, T, ...]; one scatter along the ring axis handles
    # the wrap-around for any T (in place when the buffer is donated).
    new = jnp.swapaxes(new[skip:], 0, 1).astype(stored.dtype)
    return stored.at[:, slots].set(new, unique_indices=True, mode="promise_in_bounds")

  updates = {name: jax.tree.map(write, getattr(buffer, name), value)
             for name, value in per_slot.items()}
  return buffer.replace(
      **updates, write_pos=((buffer.write_pos + num_steps) % length).astype(jnp.int32),
      num_frames=jnp.minimum(buffer.num_frames + num_steps, length).astype(jnp.int32))


def sampleable_mask(buffer: ReplayBuffer) -> jax.Array:
  """bool [num_envs, length]: transitions `replay_sample` may return: valid, written, and
  not the newest frame (its successor is not written yet)."""
  slot = jnp.arange(buffer.length)
  age = (buffer.write_pos - 1 - slot) % buffer.length  # 0 = newest frame
  has_successor = (age >= 1) & (age < buffer.num_frames)
  return buffer.valid & has_successor[None, :]


def replay_num_transitions(buffer: ReplayBuffer) -> jax.Array:
  """int32: number of sampleable transitions (e.g. for a learning-starts threshold)."""
  return jnp.sum(sampleable_mask(buffer), dtype=jnp.int32)


def replay_sample_indices(buffer: ReplayBuffer, key, batch_size: int
                          ) -> tuple[jax.Array, jax.Array, jax.Array]:
  """(env_index [B], slot_index [B], weight [B]): uniform over sampleable transitions.

  Rejection with static shapes: 4 * batch_size candidates are drawn uniformly over the
  frames that have a successor (oldest .. second newest of a uniform env), so only
  reset-step frames are rejected (about 1 per episode); the first batch_size valid
  candidates are kept. If fewer are valid, the rest repeat kept ones with weight 0; with
  no valid candidate at all every weight is 0 (indices point at slot 0: finite data).
  Each weight-1 sample is exactly uniform; the only bias is that rare short batches carry
  fewer weight-1 samples, so normalise a loss by max(sum(weight), 1) rather than B.
  """
  num_candidates = 4 * batch_size
  k_env, k_age = jax.random.split(key)
  env_idx = jax.random.randint(k_env, (num_candidates,), 0, buffer.num_envs)
  # Candidate frames: ages 1 .. num_frames - 1 (0 = newest, which has no successor).
  num_with_successor = jnp.maximum(buffer.num_frames - 1, 1)
  age = 1 + jax.random.randint(k_age, (num_candidates,), 0, num_with_successor)
  slot_idx = (buffer.write_pos - 1 - age) % buffer.length
  # Same as sampleable_mask(buffer)[env_idx, slot_idx] without building the full mask.
  ok = buffer.valid[env_idx, slot_idx] & (age < buffer.num_frames)
  order = jnp.argsort(~ok, stable=True)  # valid candidates first, in draw order
  num_ok = jnp.sum(ok)
  row = jnp.arange(batch_size)
  pick = order[jnp.where(row < num_ok, row, row % jnp.maximum(num_ok, 1))]
  weight = (row < num_ok).astype(jnp.float32)
  no_sample = num_ok == 0
  env_idx = jnp.where(no_sample, 0, env_idx[pick])
  slot_idx = jnp.where(no_sample, 0, slot_idx[pick])
  return env_idx.astype(jnp.int32), slot_idx.astype(jnp.int32), weight


def replay_gather(buffer: ReplayBuffer, env_idx, slot_idx, weight) -> Transition:
  """Transitions starting at the given frames; s_{t+1} is the next frame of the ring."""
  next_idx = (slot_idx + 1) % buffer.length
  at = lambda idx: (lambda x: x[env_idx, idx])
  return Transition(obs=jax.tree.map(at(slot_idx), buffer.frames),
                    action=buffer.action[env_idx, slot_idx],
                    reward=buffer.reward[env_idx, slot_idx],
                    terminated=buffer.terminated[env_idx, slot_idx],
                    truncated=buffer.truncated[env_idx, slot_idx],
                    next_obs=jax.tree.map(at(next_idx), buffer.frames),
                    weight=weight)


def replay_multi_step(buffer: ReplayBuffer, env_idx, slot_idx, n_step: int,
                      gamma: float) -> MultiStepTarget:
  """n-step targets of the transitions starting at the given (sampleable) frames.

  Step t+j (j >= 1) is used only if step t+j-1 was not a done step (terminated or
  truncated), frame t+j is valid and its successor is written. The frames read are newer
  than frame t, so they are still held whenever frame t is. `n_step` is static."""
  if n_step < 1:
    raise ValueError(f"n_step must be >= 1, got {n_step}")
  age = (buffer.write_pos - 1 - slot_idx) % buffer.length   # 0 = newest frame
  alive = jnp.ones(jnp.shape(slot_idx), bool)
  total = jnp.zeros(jnp.shape(slot_idx), jnp.float32)
  steps = jnp.zeros(jnp.shape(slot_idx), jnp.int32)
  terminated = jnp.zeros(jnp.shape(slot_idx), bool)
  for j in range(n_step):  # static and short: unrolled
    idx = (slot_idx + j) % buffer.length
    if j > 0:
      alive = (alive & ~done & buffer.valid[env_idx, idx] & (age - j >= 1))
    reward = buffer.reward[env_idx, idx]
    total = total + jnp.where(alive, gamma ** j * reward, 0.0)
    steps = steps + alive.astype(jnp.int32)
    terminated = jnp.where(alive, buffer.terminated[env_idx, idx], terminated)
    done = buffer.terminated[env_idx, idx] | buffer.truncated[env_idx, idx]
  bootstrap_idx = (slot_idx + steps) % buffer.length
  return MultiStepTarget(
      reward=total, discount=(gamma ** steps.astype(jnp.float32)).astype(jnp.float32),
      terminated=terminated, steps=steps,
      obs=jax.tree.map(lambda x: x[env_idx, bootstrap_idx], buffer.frames))


def replay_sample(buffer: ReplayBuffer, key, batch_size: int, n_step: int = 1,
                  gamma: Optional[float] = None) -> Transition:
  """Uniform batch of sampleable transitions (see `replay_sample_indices` for weights).
  With `n_step` > 1 the batch also carries `multi_step` (needs `gamma`).
  `batch_size` and `n_step` are static: jit with `static_argnames`."""
  env_idx, slot_idx, weight = replay_sample_indices(buffer, key, batch_size)
  return _with_multi_step(buffer, replay_gather(buffer, env_idx, slot_idx, weight),
                          env_idx, slot_idx, n_step, gamma)


def _with_multi_step(buffer, batch: Transition, env_idx, slot_idx, n_step: int,
                     gamma: Optional[float]) -> Transition:
  if n_step < 1:
    raise ValueError(f"n_step must be >= 1, got {n_step}")
  if n_step == 1:
    return batch
  if gamma is None:
    raise ValueError("sampling with n_step > 1 needs gamma")
  return batch.replace(multi_step=replay_multi_step(buffer, env_idx, slot_idx, n_step,
                                                    gamma))


def replay_sample_prioritized_indices(buffer: ReplayBuffer, key, batch_size: int,
                                     importance_exponent) -> tuple[jax.Array, jax.Array,
                                                                   jax.Array]:
  """(env_index [B], slot_index [B], weight [B]) drawn with probability P(i) = p_i / sum p
  over the sampleable transitions (Schaul et al. 2016, proportional variant; beyond the
  paper, which samples uniformly).

  Stratified: sample b is drawn from the b-th of B equal slices of the cumulative
  priority mass. weight = (N P(i))^-beta / max over the batch (the importance-sampling
  correction, beta = `importance_exponent`). With no sampleable transition every weight
  is 0 (indices point at slot 0: finite data)."""
  if buffer.priority is None:
    raise ValueError("replay_sample_prioritized needs a buffer made with "
                     "replay_init(..., prioritized=True)")
  p = jnp.where(sampleable_mask(buffer), buffer.priority, 0.0).reshape(-1)
  cumulative = jnp.cumsum(p)
  total = cumulative[-1]
  u = (jnp.arange(batch_size) + jax.random.uniform(key, (batch_size,))) / batch_size * total
  flat = jnp.clip(jnp.searchsorted(cumulative, u, side="right"), 0, p.shape[0] - 1)
  # Float rounding at a slice edge could land on a zero-priority frame: such a draw gets
  # weight 0 like a filler.
  ok = (p[flat] > 0) & (total > 0)
  num = jnp.sum(p > 0)
  prob = p[flat] / jnp.maximum(total, 1e-30)
  weight = jnp.where(ok, (num * jnp.maximum(prob, 1e-30)) ** -importance_exponent, 0.0)
  weight = weight / jnp.maximum(jnp.max(weight), 1e-30)
  flat = jnp.where(ok, flat, 0)
  env_idx, slot_idx = jnp.divmod(flat, buffer.length)
  return env_idx.astype(jnp.int32), slot_idx.astype(jnp.int32), weight.astype(jnp.float32)


def replay_gather_n_step(buffer: ReplayBuffer, env_idx, slot_idx, weight, n_step: int = 1,
                         gamma: Optional[float] = None) -> Transition:
  """The transitions at the given frames, with their n-step targets when n_step > 1."""
  return _with_multi_step(buffer, replay_gather(buffer, env_idx, slot_idx, weight),
                          env_idx, slot_idx, n_step, gamma)


def replay_sample_prioritized(buffer: ReplayBuffer, key, batch_size: int,
                              importance_exponent, n_step: int = 1,
                              gamma: Optional[float] = None
                              ) -> tuple[Transition, tuple[jax.Array, jax.Array]]:
  """Like `replay_sample`, drawn by priority; also returns (env_index, slot_index) for
  `replay_update_priorities`. The IS correction is in `Transition.weight`."""
  env_idx, slot_idx, weight = replay_sample_prioritized_indices(buffer, key, batch_size,
                                                                importance_exponent)
  batch = _with_multi_step(buffer, replay_gather(buffer, env_idx, slot_idx, weight),
                           env_idx, slot_idx, n_step, gamma)
  return batch, (env_idx, slot_idx)


def replay_update_priorities(priority, max_priority, env_idx, slot_idx, td_error, weight,
                             exponent: float, eps: float = 1e-6):
  """(priority, max_priority) after a batch: p_i = (|delta_i| + eps)^exponent for the
  real samples (weight > 0); fillers leave theirs unchanged. Takes the arrays rather
  than the buffer, so an update loop can carry them while the frames stay read-only."""
  new = ((jnp.abs(td_error) + eps) ** exponent).astype(jnp.float32)
  real = weight > 0
  # A filler points at some frame too (maybe one a real sample also updates): its index
  # is sent out of bounds, and dropped.
  slot_idx = jnp.where(real, slot_idx, priority.shape[1])
  priority = priority.at[env_idx, slot_idx].set(new, mode="drop")
  max_priority = jnp.maximum(max_priority, jnp.max(jnp.where(real, new, 0.0)))
  return priority, max_priority.astype(jnp.float32)


# ---------------------------------------------------------------- blocked priorities
PRIORITY_BLOCK = 1024  # priorities per block of a PriorityIndex


@struct.dataclass
class PriorityIndex:
  """The sampleable transitions' priorities in blocks, with each block's sum: a two-level
  sum tree, so a draw reads the block sums and one block instead of a cumulative sum
  over the whole buffer (issue 65). Built by `priority_index` from a buffer whose frames
  stay fixed while it is used (the update loop of one train step); updated in place by
  `index_update_priorities`; written back with `index_priorities`."""
  mass: jax.Array          # float32 [num_blocks, PRIORITY_BLOCK]: p_i, 0 if not sampleable
  block_sum: jax.Array     # float32 [num_blocks]: the sum of each block of `mass`
  num_positive: jax.Array  # int32: sampleable transitions with p_i > 0 (the N of P(i))
  max_priority: jax.Array  # float32: the largest p so far (replay_update_priorities')


def priority_index(buffer: ReplayBuffer, block: int = PRIORITY_BLOCK) -> PriorityIndex:
  """The PriorityIndex of a prioritized buffer's sampleable transitions."""
  if buffer.priority is None:
    raise ValueError("priority_index needs a buffer made with "
                     "replay_init(..., prioritized=True)")
  p = jnp.where(sampleable_mask(buffer), buffer.priority, 0.0).reshape(-1)
  num_blocks = -(-p.shape[0] // block)
  mass = jnp.pad(p, (0, num_blocks * block - p.shape[0])).reshape(num_blocks, block)
  return PriorityIndex(mass=mass, block_sum=jnp.sum(mass, axis=1),
                       num_positive=jnp.sum(p > 0).astype(jnp.int32),
                       max_priority=buffer.max_priority)


def index_priorities(index: PriorityIndex, buffer: ReplayBuffer) -> ReplayBuffer:
  """The buffer with the index's priorities written back (the frames that were not
  sampleable keep theirs: an update only changes sampled, hence sampleable, ones)."""
  p = index.mass.reshape(-1)[:buffer.priority.size].reshape(buffer.priority.shape)
  return buffer.replace(priority=jnp.where(sampleable_mask(buffer), p, buffer.priority),
                        max_priority=index.max_priority)


def index_sample(index: PriorityIndex, key, batch_size: int, importance_exponent,
                 length: int) -> tuple[jax.Array, jax.Array, jax.Array]:
  """(env_index [B], slot_index [B], weight [B]) as replay_sample_prioritized_indices
  draws them (stratified proportional sampling, IS weights normalised by the batch's
  largest), read from the block sums and one block per draw."""
  block = index.mass.shape[1]
  block_end = jnp.cumsum(index.block_sum)
  total = block_end[-1]
  u = (jnp.arange(batch_size) + jax.random.uniform(key, (batch_size,))) / batch_size * total
  b = jnp.clip(jnp.searchsorted(block_end, u, side="right"), 0, index.mass.shape[0] - 1)
  rows = index.mass[b]                                                     # [B, block]
  within = u - (block_end[b] - index.block_sum[b])
  offset = jax.vmap(lambda c, x: jnp.searchsorted(c, x, side="right"))(
      jnp.cumsum(rows, axis=1), within)
  offset = jnp.clip(offset, 0, block - 1)
  p_drawn = jnp.take_along_axis(rows, offset[:, None], axis=1)[:, 0]
  flat = b * block + offset
  # Float rounding at a block or slice edge could land on a zero-priority entry: such a
  # draw gets weight 0 like a filler.
  ok = (p_drawn > 0) & (total > 0)
  prob = p_drawn / jnp.maximum(total, 1e-30)
  weight = jnp.where(ok, (index.num_positive * jnp.maximum(prob, 1e-30))
                     ** -importance_exponent, 0.0)
  weight = weight / jnp.maximum(jnp.max(weight), 1e-30)
  flat = jnp.where(ok, flat, 0)
  env_idx, slot_idx = jnp.divmod(flat, length)
  return env_idx.astype(jnp.int32), slot_idx.astype(jnp.int32), weight.astype(jnp.float32)


def index_update_priorities(index: PriorityIndex, env_idx, slot_idx, td_error, weight,
                            exponent: float, length: int, eps: float = 1e-6
                            ) -> PriorityIndex:
  """replay_update_priorities on a PriorityIndex: the real samples' p_i = (|delta_i| +
  eps)^exponent, and the touched blocks' sums recomputed from their entries (exact, no
  running sum to drift)."""
  new = ((jnp.abs(td_error) + eps) ** exponent).astype(jnp.float32)
  real = weight > 0
  block = index.mass.shape[1]
  flat = env_idx * length + slot_idx
  b, offset = jnp.divmod(flat, block)
  # Fillers are sent out of bounds and dropped.
  mass = index.mass.at[jnp.where(real, b, index.mass.shape[0]), offset].set(new, mode="drop")
  block_sum = index.block_sum.at[b].set(jnp.sum(mass[b], axis=1))
  max_priority = jnp.maximum(index.max_priority, jnp.max(jnp.where(real, new, 0.0)))
  return index.replace(mass=mass, block_sum=block_sum,
                       max_priority=max_priority.astype(jnp.float32))


def replay_bytes_per_transition(buffer: ReplayBuffer) -> float:
  """Bytes of every buffer array divided by the transitions it holds when full."""
  return sum(_nbytes(x) for x in jax.tree.leaves(buffer)) / buffer.capacity


def observation_bytes(example_obs: Observation,
                      fields: Sequence[str] = PIXEL_AGENT_FIELDS) -> ObservationBytes:
  """Raw bytes of one observation: its pixel fields and all `fields` (the stored ones)."""
  fields = _check_fields(example_obs, fields)
  size = lambda f: _nbytes(getattr(example_obs, f))
  return ObservationBytes(pixels=sum(size(f) for f in fields if f in PIXEL_FIELDS),
                          stored=sum(size(f) for f in fields))
