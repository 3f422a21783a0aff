"""Replay buffer with frame sharing (roma_jax.replay) and next-step auto-reset
(roma_jax.env.next_step): ring wrap-around, exact successor frames, uniform coverage of
valid transitions, terminal transitions ending on the true final observation, empty
buffers, memory per transition and compile-once."""
from __future__ import annotations

import collections
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import roma_jax
from roma_jax import replay
from roma_jax.env import oracle
from roma_jax.env.next_step import NextStepAutoReset
from roma_jax.env.types import Observation

# ------------------------------------------------------------------ synthetic frames
# Every field of frame (env, step) encodes (env, step), so a sampled pair can be checked
# exactly: loc = (env, step, ...), object_index = code, pixels = code mod 256.
N, E, P = 3, 4, 2
FIELDS = ("ego", "patches", "patch_mask", "loc", "object_index")


def code_of(env, step):
  return env * 1000 + step


def expected_action(env, step):
  return (code_of(env, step) * 7) % 13


def expected_reward(env, step):
  return step + 0.25 * env


def expected_terminated(env, step):
  return (step + env) % 7 == 3


def expected_truncated(env, step):
  return (step + env) % 11 == 5


def is_reset_step(env, step):
  return (step + 2 * env) % 5 == 0


def synthetic_obs(env, step) -> Observation:
  """Observation(s) for int arrays env, step of any (same) shape: leaves [*shape, ...]."""
  env, step = np.broadcast_arrays(np.asarray(env), np.asarray(step))
  code = code_of(env, step)
  tile = lambda x, tail: np.broadcast_to(x.reshape(x.shape + (1,) * len(tail)),
                                         x.shape + tail)
  loc = np.zeros(env.shape + (6,), np.float32)
  loc[..., 0], loc[..., 1] = env, step
  return Observation(
      ego=tile((code % 256).astype(np.uint8), (E, E, 1)),
      patches=tile(((code * 3) % 256).astype(np.uint8), (N, P, P, 1)),
      patch_mask=tile(step % 2 == 0, (N,)),
      loc=loc,
      gt_features=np.zeros(env.shape + (N, 14), np.float32),
      object_index=tile(code.astype(np.int32), (N,)))


def synthetic_chunk(start: int, num_steps: int, num_envs: int):
  """Time-major arguments of replay_add_sequence for global steps start..start+T-1."""
  step = np.arange(start, start + num_steps)[:, None] + np.zeros((1, num_envs), int)
  env = np.zeros((num_steps, 1), int) + np.arange(num_envs)[None, :]
  return (synthetic_obs(env, step), expected_action(env, step).astype(np.int32),
          expected_reward(env, step).astype(np.float32), expected_terminated(env, step),
          expected_truncated(env, step), is_reset_step(env, step))


EXAMPLE_OBS = jax.tree.map(lambda x: x[0, 0], synthetic_chunk(0, 1, 1)[0])

add_sequence = jax.jit(replay.replay_add_sequence)
add_one = jax.jit(replay.replay_add)
sample = jax.jit(replay.replay_sample, static_argnames="batch_size")
sample_indices = jax.jit(replay.replay_sample_indices, static_argnames="batch_size")
gather = jax.jit(replay.replay_gather)


# One ring size and batch shape for all synthetic tests, so they share compilations.
SYN_ENVS, SYN_CAPACITY, SYN_LENGTH = 3, 24, 9
DRAWS, BATCH = 256, 16


@jax.jit
def _sample_many(buffer, keys):
  return jax.vmap(replay.replay_sample, in_axes=(None, 0, None))(buffer, keys, BATCH)


def sample_many(buffer, seed: int):
  """DRAWS batches of BATCH transitions: leaves [DRAWS, BATCH, ...]."""
  return _sample_many(buffer, jax.random.split(jax.random.key(seed), DRAWS))


def fill(chunk_sizes, num_envs=SYN_ENVS, capacity=SYN_CAPACITY, fields=FIELDS,
         prioritized=False):
  """Buffer filled with consecutive synthetic steps in the given chunks; 1 = replay_add."""
  buffer = replay.replay_init(EXAMPLE_OBS, num_envs, capacity, fields, prioritized)
  total = 0
  for size in chunk_sizes:
    args = synthetic_chunk(total, size, num_envs)
    if size == 1:
      buffer = add_one(buffer, *jax.tree.map(lambda x: x[0], args))
    else:
      buffer = add_sequence(buffer, *args)
    total += size
  return buffer, total


def step_of_slot(buffer, total: int) -> np.ndarray:
  """Global step held by each ring slot after `total` steps (negative: never written)."""
  slot = np.arange(buffer.length)
  return total - 1 - (int(buffer.write_pos) - 1 - slot) % buffer.length


def check_synthetic_transitions(batch, total: int, length: int):
  """Every weight-1 transition is a real, valid, still-held pair (o_t, o_{t+1})."""
  real = np.asarray(batch.weight) > 0
  loc, next_loc = np.asarray(batch.obs.loc), np.asarray(batch.next_obs.loc)
  env, step = loc[..., 0].astype(int), loc[..., 1].astype(int)
  np.testing.assert_array_equal(next_loc[..., 0], env)
  np.testing.assert_array_equal(next_loc[..., 1], step + 1)
  np.testing.assert_array_equal(np.asarray(batch.next_obs.object_index)[..., 0],
                                code_of(env, step + 1))
  np.testing.assert_array_equal(np.asarray(batch.next_obs.ego)[..., 0, 0, 0],
                                code_of(env, step + 1) % 256)
  np.testing.assert_array_equal(np.asarray(batch.obs.patches)[..., 0, 0, 0, 0],
                                (code_of(env, step) * 3) % 256)
  np.testing.assert_array_equal(batch.action, expected_action(env, step))
  np.testing.assert_allclose(batch.reward, expected_reward(env, step))
  np.testing.assert_array_equal(batch.terminated, expected_terminated(env, step))
  np.testing.assert_array_equal(batch.truncated, expected_truncated(env, step))
  assert not is_reset_step(env, step)[real].any(), "a reset-step transition was sampled"
  # Held frames are steps total-length .. total-1; the newest has no successor yet.
  assert (step[real] >= total - length).all() and (step[real] <= total - 2).all()
  assert batch.obs.gt_features is None and batch.next_obs.gt_features is None


# ------------------------------------------------------------------ synthetic tests
def test_add_sequence_wraps_and_overwrites_oldest():
  num_envs = SYN_ENVS
  # Ring of 9 frames: chunks of 5 and 3 wrap at arbitrary offsets, 11 > length laps it.
  chunks = (5, 3, 1, 5, 11, 3)
  buffer, total = fill(chunks)
  length = buffer.length
  assert length == SYN_LENGTH == SYN_CAPACITY // num_envs + 1
  assert buffer.capacity == SYN_CAPACITY
  assert int(buffer.write_pos) == total % length
  assert int(buffer.num_frames) == length
  steps = step_of_slot(buffer, total)
  assert steps.min() == total - length  # the oldest frames were overwritten
  env = np.arange(num_envs)[:, None]
  np.testing.assert_array_equal(np.asarray(buffer.frames.loc)[..., 1], steps[None] + 0 * env)
  np.testing.assert_array_equal(buffer.frames.object_index[..., 0], code_of(env, steps[None]))
  np.testing.assert_array_equal(buffer.action, expected_action(env, steps[None]))
  np.testing.assert_array_equal(buffer.valid, ~is_reset_step(env, steps[None]))
  # Same buffer as adding the steps one at a time.
  one_by_one, _ = fill((1,) * total)
  chex.assert_trees_all_equal(buffer, one_by_one)

  batch = sample_many(buffer, 0)
  assert np.asarray(batch.weight).min() == 1.0
  check_synthetic_transitions(batch, total, length)


def test_partial_fill_before_wrap():
  buffer, total = fill((5, 3))  # 8 frames held in a ring of 9
  assert int(buffer.num_frames) == 8 and int(buffer.write_pos) == 8
  expected = sum(not is_reset_step(e, s) for e in range(SYN_ENVS) for s in range(total - 1))
  assert int(replay.replay_num_transitions(buffer)) == expected
  batch = sample_many(buffer, 1)
  assert np.asarray(batch.weight).min() == 1.0
  check_synthetic_transitions(batch, total, buffer.length)


def test_sampling_covers_every_valid_transition_uniformly():
  num_envs = SYN_ENVS
  buffer, total = fill((5, 5, 3))  # wrapped once
  length = buffer.length
  expected = {(e, s) for e in range(num_envs) for s in range(total - length, total - 1)
              if not is_reset_step(e, s)}
  assert int(replay.replay_num_transitions(buffer)) == len(expected)
  batch = sample_many(buffer, 2)
  assert np.asarray(batch.weight).min() == 1.0
  check_synthetic_transitions(batch, total, length)
  loc = np.asarray(batch.obs.loc).reshape(-1, 6)
  counts = collections.Counter(zip(loc[:, 0].astype(int), loc[:, 1].astype(int)))
  assert set(counts) == expected
  mean = loc.shape[0] / len(expected)  # 4096 draws over 19 transitions: sd ~7% of mean
  assert min(counts.values()) > 0.8 * mean and max(counts.values()) < 1.2 * mean, counts


def test_few_valid_transitions_fill_with_zero_weight():
  buffer, total = fill((5, 5, 3))
  only = (1, total - 4)  # keep a single valid transition
  valid = np.zeros_like(np.asarray(buffer.valid))
  valid[only[0], np.argmax(step_of_slot(buffer, total) == only[1])] = True
  buffer = buffer.replace(valid=jnp.asarray(valid))
  assert int(replay.replay_num_transitions(buffer)) == 1
  batch = sample_many(buffer, 3)  # 64 candidates over 24 frames: ~2.7 hit the valid one
  weight = np.asarray(batch.weight)
  assert set(np.unique(weight)) <= {0.0, 1.0}
  assert 0 < weight.sum() < weight.size  # real samples and fillers both occur
  got = weight.sum(axis=1) > 0
  loc = np.asarray(batch.obs.loc)[got]
  # Fillers repeat the real sample: every row of a non-empty batch is that transition.
  np.testing.assert_array_equal(loc[..., 0], only[0])
  np.testing.assert_array_equal(loc[..., 1], only[1])
  check_synthetic_transitions(jax.tree.map(lambda x: x[got], batch), total, buffer.length)
  # Real samples come first.
  assert (np.diff(weight, axis=1) <= 0).all()


@pytest.mark.parametrize("chunks", [(), (1,)], ids=["empty", "one_frame"])
def test_sampling_without_valid_transitions(chunks):
  buffer, _ = fill(chunks)
  assert int(replay.replay_num_transitions(buffer)) == 0
  batch = sample(buffer, jax.random.key(4), batch_size=BATCH)
  np.testing.assert_array_equal(batch.weight, np.zeros(BATCH, np.float32))
  for leaf in jax.tree.leaves(batch):
    assert leaf.shape[0] == BATCH
    assert np.isfinite(np.asarray(leaf, np.float64)).all()


def test_init_rejects_bad_fields():
  with pytest.raises(ValueError, match="Unknown observation field"):
    replay.replay_init(EXAMPLE_OBS, 2, 10, ("ego", "pixels"))
  with pytest.raises(ValueError, match="None in the example"):
    replay.replay_init(EXAMPLE_OBS.replace(ego=None), 2, 10, ("ego", "loc"))
  with pytest.raises(ValueError, match="capacity"):
    replay.replay_init(EXAMPLE_OBS, 4, 3, FIELDS)


def test_jitted_add_and_sample_compile_once():
  add_seq = jax.jit(chex.assert_max_traces(replay.replay_add_sequence, n=1),
                    donate_argnums=0)
  add = jax.jit(chex.assert_max_traces(replay.replay_add, n=1), donate_argnums=0)
  draw = jax.jit(chex.assert_max_traces(replay.replay_sample, n=1),
                 static_argnames="batch_size")
  buffer = replay.replay_init(EXAMPLE_OBS, 2, 20, FIELDS)
  total = 0
  for _ in range(4):
    buffer = add_seq(buffer, *synthetic_chunk(total, 6, 2))
    buffer = add(buffer, *jax.tree.map(lambda x: x[0], synthetic_chunk(total + 6, 1, 2)))
    total += 7
    batch = draw(buffer, jax.random.key(total), batch_size=4)
  check_synthetic_transitions(batch, total, buffer.length)


def test_vmap_over_seeds_matches_unbatched():
  # The launcher vmaps the whole train step over seeds: buffers gain a leading axis.
  buffers = [fill((5, 5))[0], fill((3,))[0]]
  stacked = jax.tree.map(lambda *x: jnp.stack(x), *buffers)
  chunk = synthetic_chunk(40, 5, SYN_ENVS)
  added = jax.jit(jax.vmap(replay.replay_add_sequence, in_axes=(0,) + (None,) * 6))(
      stacked, *chunk)
  keys = jax.random.split(jax.random.key(5), 2)
  batches = jax.jit(jax.vmap(replay.replay_sample, in_axes=(0, 0, None)),
                    static_argnums=2)(added, keys, BATCH)
  for i, buffer in enumerate(buffers):
    one = add_sequence(buffer, *chunk)
    chex.assert_trees_all_equal(jax.tree.map(lambda x: x[i], added), one)
    chex.assert_trees_all_equal(jax.tree.map(lambda x: x[i], batches),
                                sample(one, keys[i], batch_size=BATCH))


# ------------------------------------------------------------------ n-step targets
def reference_multi_step(reward, terminated, truncated, is_reset, t, n, gamma, total):
  """Walks forward from step t of one env (arrays indexed by global step): the window
  stops after a done step, at a reset step and at the newest frame (no successor)."""
  ret, steps, term = 0.0, 0, False
  for j in range(n):
    s = t + j
    if j > 0 and (terminated[s - 1] or truncated[s - 1] or is_reset[s] or s > total - 2):
      break
    ret += gamma ** j * reward[s]
    steps += 1
    term = bool(terminated[s])
  return ret, gamma ** steps, term, steps


def every_sampleable(buffer):
  env_idx, slot_idx = np.nonzero(np.asarray(replay.sampleable_mask(buffer)))
  return jnp.asarray(env_idx, jnp.int32), jnp.asarray(slot_idx, jnp.int32)


multi_step = jax.jit(replay.replay_multi_step, static_argnames=("n_step", "gamma"))


@pytest.mark.parametrize("n_step", [1, 3, 6])
def test_multi_step_targets_match_a_reference_walk(n_step):
  gamma = 0.9
  buffer, total = fill((5, 5, 3))  # wrapped; the windows cross the ring's seam
  env_idx, slot_idx = every_sampleable(buffer)
  target = jax.device_get(multi_step(buffer, env_idx, slot_idx, n_step=n_step, gamma=gamma))
  steps_held = step_of_slot(buffer, total)
  all_steps = np.arange(total + n_step)
  for i, (e, slot) in enumerate(zip(np.asarray(env_idx), np.asarray(slot_idx))):
    t = steps_held[slot]
    ret, discount, term, steps = reference_multi_step(
        expected_reward(e, all_steps), expected_terminated(e, all_steps),
        expected_truncated(e, all_steps), is_reset_step(e, all_steps), t, n_step, gamma, total)
    np.testing.assert_allclose(target.reward[i], ret, rtol=1e-6)
    np.testing.assert_allclose(target.discount[i], discount, rtol=1e-6)
    assert target.terminated[i] == term and target.steps[i] == steps
    assert target.obs.loc[i, 1] == t + steps  # s_{t+L}
  if n_step == 1:  # the one-step target is eq. 1's: r_t, gamma, s_{t+1}
    batch = jax.device_get(gather(buffer, env_idx, slot_idx, jnp.ones(env_idx.shape)))
    np.testing.assert_array_equal(target.reward, batch.reward)
    np.testing.assert_array_equal(target.terminated, batch.terminated)
    np.testing.assert_allclose(target.discount, gamma)
    chex.assert_trees_all_equal(target.obs, batch.next_obs)
  else:
    assert (target.steps > 1).any() and (target.steps < n_step).any()


def test_sample_with_n_step_carries_the_targets_of_its_transitions():
  buffer, _ = fill((5, 5, 3))
  draw = jax.jit(replay.replay_sample, static_argnames=("batch_size", "n_step", "gamma"))
  key = jax.random.key(8)
  one = draw(buffer, key, batch_size=BATCH)
  three = draw(buffer, key, batch_size=BATCH, n_step=3, gamma=0.9)
  assert one.multi_step is None
  chex.assert_trees_all_equal(three.replace(multi_step=None), one)  # same transitions
  env_idx, slot_idx, _ = sample_indices(buffer, key, batch_size=BATCH)
  chex.assert_trees_all_equal(three.multi_step,
                              multi_step(buffer, env_idx, slot_idx, n_step=3, gamma=0.9))
  with pytest.raises(ValueError, match="needs gamma"):
    replay.replay_sample(buffer, key, BATCH, n_step=3)
  with pytest.raises(ValueError, match="n_step must be >= 1"):
    replay.replay_sample(buffer, key, BATCH, n_step=0, gamma=0.9)


# ------------------------------------------------------------------ prioritized replay
@functools.partial(jax.jit, static_argnames="beta")
def _sample_prioritized_many(buffer, keys, beta):
  draw = lambda k: replay.replay_sample_prioritized(buffer, k, BATCH, beta)
  return jax.vmap(draw)(keys)


def test_prioritized_sampling_follows_the_priorities():
  buffer, total = fill((5, 5, 3), prioritized=True)
  # Every frame came in at the initial max priority 1; set a pattern, with zeros, and a
  # high priority on frames that are not sampleable (reset steps, the newest frame).
  slot = np.arange(buffer.length)
  pattern = np.asarray([[[1.0, 2.0, 4.0, 0.0][(e + s) % 4] for s in slot]
                        for e in range(SYN_ENVS)], np.float32)
  sampleable = np.asarray(replay.sampleable_mask(buffer))
  priority = np.where(sampleable, pattern, 50.0).astype(np.float32)
  buffer = buffer.replace(priority=jnp.asarray(priority))
  expected = np.where(sampleable, pattern, 0.0)
  expected = expected / expected.sum()
  keys = jax.random.split(jax.random.key(12), DRAWS)
  batch, (env_idx, slot_idx) = jax.device_get(_sample_prioritized_many(buffer, keys, 1.0))
  assert np.asarray(batch.weight).min() > 0  # no draw landed on a zero-priority frame
  counts = np.zeros_like(expected)
  np.add.at(counts, (env_idx.ravel(), slot_idx.ravel()), 1)
  assert (counts[expected == 0] == 0).all()
  freq = counts / counts.sum()
  big = expected > 0
  np.testing.assert_allclose(freq[big], expected[big], rtol=0.25)
  check_synthetic_transitions(batch, total, buffer.length)  # the pairs are real ones
  # beta = 1: weight * P(i) is the same for every sample of a batch; the largest is 1.
  prob = expected[env_idx, slot_idx]
  ratio = batch.weight * prob
  np.testing.assert_allclose(ratio, ratio[:, :1] * np.ones_like(ratio), rtol=1e-5)
  np.testing.assert_allclose(batch.weight.max(axis=1), 1.0, rtol=1e-6)
  # beta = 0: no correction.
  flat, _ = jax.device_get(_sample_prioritized_many(buffer, keys, 0.0))
  np.testing.assert_allclose(flat.weight, 1.0, rtol=1e-6)


def test_priorities_update_and_new_transitions_get_the_largest():
  buffer, total = fill((5, 5), prioritized=True)
  np.testing.assert_array_equal(buffer.priority, 1.0)  # initial max priority
  env_idx = jnp.array([0, 1, 2, 2], jnp.int32)
  slot_idx = jnp.array([1, 2, 3, 4], jnp.int32)
  td_error = jnp.array([0.5, -3.0, 0.01, 9.0])
  weight = jnp.array([1.0, 0.3, 1.0, 0.0])  # the last one is a filler
  priority, max_priority = replay.replay_update_priorities(
      buffer.priority, buffer.max_priority, env_idx, slot_idx, td_error, weight, 0.5)
  expected = np.ones(buffer.priority.shape, np.float32)
  expected[0, 1], expected[1, 2], expected[2, 3] = (np.array([0.5, 3.0, 0.01]) + 1e-6) ** 0.5
  np.testing.assert_allclose(priority, expected, rtol=1e-6)  # the filler wrote nothing
  np.testing.assert_allclose(max_priority, np.sqrt(3.0 + 1e-6), rtol=1e-6)
  buffer = buffer.replace(priority=priority, max_priority=max_priority)
  added = add_sequence(buffer, *synthetic_chunk(total, 2, SYN_ENVS))
  new_slots = [(int(buffer.write_pos) + k) % buffer.length for k in range(2)]
  np.testing.assert_allclose(np.asarray(added.priority)[:, new_slots], np.sqrt(3.0 + 1e-6),
                             rtol=1e-6)


def test_prioritized_sampling_errors_and_empty_buffer():
  uniform, _ = fill((5,))
  with pytest.raises(ValueError, match="prioritized=True"):
    replay.replay_sample_prioritized(uniform, jax.random.key(0), BATCH, 0.5)
  # n-step targets of a prioritized batch are those of the transitions it drew.
  buffer, _ = fill((5, 5, 3), prioritized=True)
  batch, (env_idx, slot_idx) = replay.replay_sample_prioritized(
      buffer, jax.random.key(1), BATCH, 0.5, n_step=3, gamma=0.9)
  chex.assert_trees_all_equal(batch.multi_step,
                              multi_step(buffer, env_idx, slot_idx, n_step=3, gamma=0.9))
  with pytest.raises(ValueError, match="needs gamma"):
    replay.replay_sample_prioritized(buffer, jax.random.key(1), BATCH, 0.5, n_step=3)
  empty, _ = fill((), prioritized=True)
  batch, _ = replay.replay_sample_prioritized(empty, jax.random.key(0), BATCH, 0.5)
  np.testing.assert_array_equal(batch.weight, 0.0)
  for leaf in jax.tree.leaves(batch):
    assert np.isfinite(np.asarray(leaf, np.float64)).all()


# ------------------------------------------------------------------ real environment
NUM_ENVS, NUM_STEPS, CAPACITY, CHUNK = 3, 64, 3 * 40, 24  # ring of 41 frames wraps
MAX_STEPS = 20
REAL_FIELDS = replay.PIXEL_AGENT_FIELDS + ("gt_features",)  # every field, pixels included


@functools.lru_cache(maxsize=None)
def collect():
  """NUM_STEPS steps of NUM_ENVS pixel environments on make_coffee, time limit
  MAX_STEPS, following the training-loop protocol of roma_jax.replay: envs 0 and 1 follow
  the oracle (success ends their episodes), env 2 acts at random (every
  episode times out). Returns the time-major record and the buffer filled from it."""
  env, params = roma_jax.make("make_coffee", max_steps=MAX_STEPS)
  wrapped = NextStepAutoReset(env)

  def one_env_step(key, state, ostate, obs, follow_oracle):
    k_act, k_step = jax.random.split(key)
    oracle_action, ostate = oracle.oracle_action(env.config, params, state.env_state, ostate)
    action = jnp.where(follow_oracle, oracle_action,
                       jax.random.randint(k_act, (), 0, env.num_actions))
    state, ts, is_reset = wrapped.step(k_step, state, action, params)
    ostate = jax.tree.map(lambda fresh, o: jnp.where(is_reset, fresh, o),
                          oracle.oracle_init(), ostate)
    record = dict(obs=obs, action=action, reward=ts.reward, terminated=ts.terminated,
                  truncated=ts.truncated, is_reset=is_reset, next_obs=ts.observation,
                  step_count=state.env_state.step_count)
    return state, ostate, ts.observation, record

  def run_one_env(key, follow_oracle):
    k_reset, k_loop = jax.random.split(key)
    state, ts = wrapped.reset(k_reset, params)

    def body(carry, key):
      state, ostate, obs, record = one_env_step(key, *carry, follow_oracle)
      return (state, ostate, obs), record

    _, record = jax.lax.scan(body, (state, oracle.oracle_init(), ts.observation),
                             jax.random.split(k_loop, NUM_STEPS))
    return record

  # Envs vmapped outside the scan; swapped to the time-major layout replay expects.
  run = jax.jit(lambda key: jax.tree.map(
      lambda x: jnp.swapaxes(x, 0, 1),
      jax.vmap(run_one_env)(jax.random.split(key, NUM_ENVS), jnp.arange(NUM_ENVS) < 2)))
  record = jax.device_get(run(jax.random.key(7)))
  example = jax.tree.map(lambda x: x[0, 0], record["obs"])
  buffer = replay.replay_init(example, NUM_ENVS, CAPACITY, REAL_FIELDS)
  for start in range(0, NUM_STEPS, CHUNK):  # 24 does not divide the ring length 41
    part = jax.tree.map(lambda x: x[start:start + CHUNK], record)
    buffer = add_sequence(buffer, part["obs"], part["action"], part["reward"],
                          part["terminated"], part["truncated"], part["is_reset"])
  return record, buffer


def test_next_step_auto_reset_semantics():
  record, _ = collect()
  done = record["terminated"] | record["truncated"]
  is_reset = record["is_reset"]
  # The step after an episode ends is the reset step, and only that one.
  np.testing.assert_array_equal(is_reset[1:], done[:-1])
  assert not is_reset[0].any() and not (done & is_reset).any()
  np.testing.assert_array_equal(record["reward"][is_reset], 0.0)
  np.testing.assert_array_equal(record["step_count"][is_reset], 0)
  # One plain observation stream per env: what the agent acts on next is ts.observation.
  chex.assert_trees_all_equal(jax.tree.map(lambda x: x[1:], record["obs"]),
                              jax.tree.map(lambda x: x[:-1], record["next_obs"]))
  # Random env: MAX_STEPS steps, then one reset step, and again.
  np.testing.assert_array_equal(np.nonzero(record["truncated"][:, 2])[0],
                                np.arange(MAX_STEPS - 1, NUM_STEPS, MAX_STEPS + 1))
  assert record["terminated"][:, :2].sum() >= 4  # oracle successes


def test_terminal_transitions_end_on_the_true_final_observation():
  record, buffer = collect()
  length = buffer.length
  keys = jax.random.split(jax.random.key(11), 64)
  env_idx, slot_idx, weight = jax.vmap(sample_indices, in_axes=(None, 0, None))(
      buffer, keys, 32)
  batch = jax.device_get(gather(buffer, env_idx, slot_idx, weight))
  assert np.asarray(weight).min() == 1.0
  e, t = np.asarray(env_idx), step_of_slot(buffer, NUM_STEPS)[np.asarray(slot_idx)]
  assert (t >= NUM_STEPS - length).all() and (t <= NUM_STEPS - 2).all()
  assert not record["is_reset"][t, e].any(), "sampled a reset-step transition"
  for f in REAL_FIELDS:
    np.testing.assert_array_equal(getattr(batch.obs, f), getattr(record["obs"], f)[t, e], f)
    # s_{t+1} is exactly what the env returned for this step: for an ending episode its
    # true final observation (pixels, pose, objects), recorded during collection.
    np.testing.assert_array_equal(getattr(batch.next_obs, f),
                                  getattr(record["next_obs"], f)[t, e], f)
  for name in ("action", "reward", "terminated", "truncated"):
    np.testing.assert_array_equal(getattr(batch, name), record[name][t, e], name)

  terminal = np.asarray(batch.terminated | batch.truncated)
  assert batch.terminated.any() and batch.truncated.any()
  # The frame after a terminal one is the final observation on which the reset step
  # acted, not the next episode's first observation (that is the frame after it).
  assert record["is_reset"][t + 1, e][terminal].all()
  differs = np.zeros(t.shape, bool)
  for f in REAL_FIELDS:
    first_of_next = getattr(record["next_obs"], f)[t + 1, e]
    differs |= (getattr(batch.next_obs, f) != first_of_next).reshape(t.shape + (-1,)).any(-1)
  # After a success the world differs from a fresh reset. (Not required for time-outs:
  # a random agent standing still on a cell the reset draws again sees the same view.)
  assert differs[np.asarray(batch.terminated)].all()

  # Coverage: every sampleable transition, terminal ones included, was drawn.
  held = {(env, step) for env in range(NUM_ENVS)
          for step in range(NUM_STEPS - length, NUM_STEPS - 1)
          if not record["is_reset"][step, env]}
  assert set(zip(e.ravel().tolist(), t.ravel().tolist())) == held
  assert int(replay.replay_num_transitions(buffer)) == len(held)


def test_multi_step_targets_stop_at_episode_ends_in_a_real_env():
  # Oracle successes (terminated) and time-outs (truncated) in the window: the target sums
  # the rewards up to the done step and bootstraps from, or stops at, its true final
  # observation, never the next episode's.
  record, buffer = collect()
  n_step, gamma = 5, 0.99
  env_idx, slot_idx = every_sampleable(buffer)
  target = jax.device_get(multi_step(buffer, env_idx, slot_idx, n_step=n_step, gamma=gamma))
  e, t = np.asarray(env_idx), step_of_slot(buffer, NUM_STEPS)[np.asarray(slot_idx)]
  for i in range(len(e)):
    ret, discount, term, steps = reference_multi_step(
        record["reward"][:, e[i]], record["terminated"][:, e[i]], record["truncated"][:, e[i]],
        record["is_reset"][:, e[i]], t[i], n_step, gamma, NUM_STEPS)
    np.testing.assert_allclose(target.reward[i], ret, rtol=1e-5)
    np.testing.assert_allclose(target.discount[i], discount, rtol=1e-6)
    assert target.terminated[i] == term and target.steps[i] == steps
    last = t[i] + steps - 1
    for f in REAL_FIELDS:
      np.testing.assert_array_equal(getattr(target.obs, f)[i],
                                    getattr(record["next_obs"], f)[last, e[i]], f)
  # Both kinds of episode end fall inside some window before its last step.
  assert target.terminated.any() and (target.reward > 0.5).any()
  ends_early = target.steps < n_step
  assert (ends_early & target.terminated).any() and (ends_early & ~target.terminated).any()


# ------------------------------------------------------------------ memory
@pytest.mark.parametrize("fields", [replay.PIXEL_AGENT_FIELDS, replay.GT_AGENT_FIELDS],
                         ids=["pixel_agent", "gt_agent"])
def test_bytes_per_transition_share_frames(fields):
  # Observation shapes of the cpu preset (the same for every task).
  example = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[2:], x.dtype),
                         collect()[0]["obs"])
  buffer = jax.eval_shape(functools.partial(replay.replay_init, example, 10, 200_000, fields))
  per_transition = replay.replay_bytes_per_transition(buffer)
  raw = replay.observation_bytes(example, fields)
  assert per_transition <= 1.1 * raw.stored, (per_transition, raw)
  if "ego" in fields:
    assert raw.pixels == 16 * 16 + 20 * 8 * 8  # cpu preset: ego 16x16, 20 patches 8x8
    assert per_transition <= 2 * raw.pixels
  else:
    assert raw.pixels == 0
  assert all(getattr(buffer.frames, f) is None
             for f in replay.OBSERVATION_FIELDS if f not in fields)
