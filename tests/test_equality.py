"""Issue 65's speed-ups change no maths: each equals its reference on fixed inputs.

  * f_int's and f_model's first layer multiply the slot-independent part (z^k, z^a) once
    per sample (networks.SharedInputDense): the network equals the concatenating one
    (`ConcatReference`, the code before the change, with the same parameters).
  * the update runs on the first k patch slots when no observation of the batch fills
    more (learner.trim_slots / pad_q) and the target network's forwards are fused: the
    loss, TD errors and gradients equal `reference_loss` (the loss before the change: full
    width, one forward per use) to 1e-5 relative; a width below the batch's fill differs.
  * prioritized sampling reads a two-level index (replay.PriorityIndex): the same draws,
    weights and priority updates as the flat cumulative sum.
  * map_seeds trains seeds one after another: the same states as jax.vmap.
tests/test_regression.py checks that two train steps still give the recorded metrics.
"""
from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from roma_jax import replay as rb
from roma_jax import train
from roma_jax.agent import learner, networks, objectives
from roma_jax.config import make_config
from roma_jax.env import objects as O

RTOL = 1e-5
# The default setting (n-step, prioritized replay, advantage learning, the bootstrap clip,
# the attention soft cap, roma's cosine object model) at a size the tests can afford.
SMALL = dict(task="toast_bread", num_envs=4, collect_steps=64, updates_per_collect=1,
             batch_size=32, replay_capacity=1024, eval_every=256, eval_frames=32,
             total_steps=1024, epsilon_decay_steps=1)
TINY = dict(task="make_coffee_nt", num_envs=2, collect_steps=8, updates_per_collect=2,
            batch_size=4, replay_capacity=64, eval_every=16, eval_frames=16, total_steps=32)


class ConcatReference(networks.RelationalObjectDQN):
  """The network before issue 65: f_int and f_model read the concatenation with the
  per-slot copies of z^k and z^a. Same parameters as RelationalObjectDQN."""

  def __call__(self, obs):
    mask = obs.patch_mask.astype(bool)
    z_obj = self.encode_objects(obs)
    z_ctx = self.encode_context(obs)
    qk, cap = self.config.normalize_qk, self.config.logit_cap
    relation = networks.masked_attention(qk(self.object_queries(z_obj)),
                                         qk(self.object_keys(z_obj)), z_obj, mask, cap)
    context_relation = networks.masked_attention(
        qk(self.context_queries(z_ctx))[:, None, :], qk(self.context_keys(z_obj)), z_obj,
        mask, cap)[:, 0]
    ctx = jnp.broadcast_to(z_ctx[:, None, :], z_ctx.shape[:1] + z_obj.shape[1:2]
                           + z_ctx.shape[1:])
    q_int = self.f_int(jnp.concatenate([z_obj, relation, ctx], axis=-1))
    q_int = jnp.where(mask[..., None], q_int, -jnp.inf)
    q_nav = self.f_nav(jnp.concatenate([z_ctx, context_relation], axis=-1))
    q = jnp.concatenate([q_nav, q_int.reshape(q_int.shape[0], -1)], axis=-1)
    return networks.QOutput(q=q, z_obj=z_obj, relation=relation, context=z_ctx, mask=mask)

  def object_model(self, z_obj, relation, chosen_slot, interaction):
    slot = jnp.clip(chosen_slot.astype(jnp.int32), 0, z_obj.shape[1] - 1)
    interaction = jnp.clip(interaction.astype(jnp.int32), 0, self.num_interactions - 1)
    z_chosen = jnp.take_along_axis(z_obj, slot[:, None, None], axis=1)[:, 0]
    z_action = self.action_object(z_chosen) * self.action_interaction(
        jax.nn.one_hot(interaction, self.num_interactions, dtype=z_obj.dtype))
    z_action = jnp.broadcast_to(z_action[:, None, :], z_obj.shape[:2] + z_action.shape[1:])
    return self.f_model(jnp.concatenate([z_obj, relation, z_action], axis=-1))


def reference_loss(config, network, value_bounds, params, target_params, batch, key):
  """The loss of learner.make_loss before issue 65: every slot, one forward per use."""
  out = network.apply(params, batch.obs)
  out_next = network.apply(params, batch.next_obs)
  loss, metrics = 0.0, {}
  if config.agent == "roma":
    is_interaction = (batch.action >= O.NUM_NAV) & (batch.weight > 0)
    slot, interaction = O.decode_interaction(batch.action)
    forecast = network.apply(params, out.z_obj, out.relation, jnp.maximum(slot, 0),
                             interaction, method=type(network).object_model)
    model_loss, _ = objectives.contrastive_object_loss(
        forecast, out.z_obj, out_next.z_obj, out.mask,
        out_next.mask & (batch.weight > 0)[:, None], is_interaction, key,
        tau=config.model_tau, clip=config.model_clip, num_negatives=config.model_negatives,
        weights=batch.weight, kernel=config.model_kernel)
    loss, metrics = config.model_beta * model_loss, dict(model_loss=model_loss)
  target = batch.multi_step
  dqn_loss, aux = objectives.double_dqn_loss(
      out.q, network.apply(params, target.obs).q, network.apply(target_params, target.obs).q,
      batch.action, target.reward, target.terminated, target.discount, weights=batch.weight,
      advantage_learning=config.advantage_learning,
      q_target=network.apply(target_params, batch.obs).q, value_bounds=value_bounds)
  return loss + dqn_loss, (dict(metrics, dqn_loss=dqn_loss), aux["td_error"])


@functools.lru_cache(maxsize=None)
def setup(agent):
  """(config, trainer, state after 3 train steps, a prioritized n-step batch, key). The
  replay is filled by a train step at every slot (slot_buckets=1, one compile); the
  trainer returned updates at the default widths."""
  config = make_config("shared_2000", agent=agent, **SMALL)
  trainer = train.make_train(config)
  filler = train.make_train(config.replace(slot_buckets=1))
  state = jax.jit(filler.init)(jax.random.key(0))
  step = jax.jit(filler.train_step)
  for _ in range(3):
    state, _ = step(state)
  key = jax.random.key(5)
  batch, _ = rb.replay_sample_prioritized(state.buffer, key, config.batch_size, 0.6,
                                          n_step=config.n_step, gamma=config.gamma)
  return config, trainer, state, batch, key


# The tests that read setup() keep to one xdist worker, so that each agent's setup (three
# train steps and their compiles) is built once per session, not once per worker.
on_the_setup_worker = pytest.mark.xdist_group("equality_setup")


def bounds(trainer):
  env = trainer.env.config
  return objectives.return_bounds(env.success_reward, env.step_penalty, trainer.config.gamma)


def rel_error(a, b):
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-30))


def assert_same_update(got, want):
  (loss, (metrics, td)), grads = got
  (loss_r, (metrics_r, td_r)), grads_r = want
  assert rel_error(loss, loss_r) < RTOL
  assert rel_error(td, td_r) < RTOL
  for name in metrics_r:
    assert rel_error(metrics[name], metrics_r[name]) < RTOL, name
  chex.assert_trees_all_equal_structs(grads, grads_r)
  for g, g_r in zip(jax.tree.leaves(grads), jax.tree.leaves(grads_r)):
    assert rel_error(g, g_r) < RTOL


def value_and_grad(fn, params):
  return jax.jit(jax.value_and_grad(fn, has_aux=True))(params)


@on_the_setup_worker
@pytest.mark.parametrize("agent", ["roma", "gt"])
def test_network_equals_the_concatenating_reference(agent):
  config, trainer, state, batch, _ = setup(agent)
  reference = ConcatReference(config=trainer.network.config, agent=agent)
  out = trainer.network.apply(state.params, batch.obs)
  out_r = reference.apply(state.params, batch.obs)
  finite = np.isfinite(np.asarray(out_r.q))
  np.testing.assert_array_equal(np.isfinite(np.asarray(out.q)), finite)
  assert rel_error(np.where(finite, out.q, 0), np.where(finite, out_r.q, 0)) < RTOL
  slot = jnp.arange(config.batch_size) % 3
  model = lambda net: net.apply(state.params, out.z_obj, out.relation, slot, slot + 1,
                                method=type(net).object_model)
  assert rel_error(model(trainer.network), model(reference)) < RTOL


@on_the_setup_worker
@pytest.mark.parametrize("agent", ["roma", "gt"])  # rodqn: roma's network without L_model
def test_update_equals_the_reference_at_every_width_that_holds_the_batch(agent):
  config, trainer, state, batch, key = setup(agent)
  fill = int(learner.batch_fill(batch))
  assert 0 < fill < 20, "the batch must leave slots empty for the test to mean anything"
  reference = ConcatReference(config=trainer.network.config, agent=agent)
  want = value_and_grad(lambda p: reference_loss(
      config, reference, bounds(trainer), p, state.target_params, batch, key),
      state.params)
  for width in (fill, None):  # None: every slot
    got = value_and_grad(lambda p: trainer.loss(p, state.target_params, batch, key,
                                                num_slots=width), state.params)
    assert_same_update(got, want)


@on_the_setup_worker
def test_a_width_below_the_batch_fill_changes_the_update():
  config, trainer, state, batch, key = setup("roma")
  fill = int(learner.batch_fill(batch))
  full = value_and_grad(lambda p: trainer.loss(p, state.target_params, batch, key),
                        state.params)
  cut = value_and_grad(lambda p: trainer.loss(p, state.target_params, batch, key,
                                              num_slots=fill - 1), state.params)
  with pytest.raises(AssertionError):
    assert_same_update(cut, full)


def test_slot_widths():
  config = make_config("shared_2000")
  assert learner.slot_widths(config, 20) == (5, 10, 15, 20)
  assert learner.slot_widths(config.replace(slot_buckets=1), 20) == (20,)
  assert learner.slot_widths(config.replace(slot_buckets=3), 20) == (7, 14, 20)
  assert learner.slot_widths(config.replace(slot_buckets=50), 4) == (1, 2, 3, 4)
  with pytest.raises(ValueError, match="slot_buckets must be positive"):
    config.replace(slot_buckets=0).validate()


@on_the_setup_worker
def test_gradient_step_runs_at_the_narrowest_width_that_holds_the_batch():
  config, trainer, state, batch, key = setup("roma")
  fill = int(learner.batch_fill(batch))
  width = min(w for w in learner.slot_widths(config, 20) if w >= fill)
  args = (state.params, state.target_params, state.opt_state, batch, key)
  picked = jax.jit(trainer.gradient_step)(*args)
  forced = jax.jit(functools.partial(trainer.gradient_step, num_slots=width))(*args)
  assert float(picked[3]["update_slots"]) == width
  chex.assert_trees_all_equal(picked, forced)


def test_trimmed_negatives_are_the_full_width_ones():
  rng = np.random.default_rng(0)
  counts = rng.integers(0, 7, 12)
  mask = jnp.asarray(np.arange(20)[None] < counts[:, None])
  positive = jnp.asarray(rng.integers(0, 7, (12, 20)) % np.maximum(counts, 1)[:, None])
  key = jax.random.key(3)
  full, has = objectives.sample_negative_indices(key, mask, positive, 5)
  cut, has_cut = objectives.sample_negative_indices(key, mask[:, :8], positive[:, :8], 5,
                                                    draw_slots=20)
  # The same pool entries: flat index b * N + i at width N is b * 8 + i at width 8.
  b, i = np.divmod(np.asarray(full[:, :8]), 20)
  np.testing.assert_array_equal(b * 8 + i, np.asarray(cut))
  np.testing.assert_array_equal(has[:, :8], has_cut)


@on_the_setup_worker
def test_blocked_priority_sampling_equals_the_flat_cumulative_sum():
  config, trainer, state, _, _ = setup("gt")
  buffer = state.buffer
  # Spread the priorities so the draws depend on them.
  rng = np.random.default_rng(1)
  buffer = buffer.replace(priority=jnp.asarray(
      rng.uniform(0.01, 2.0, buffer.priority.shape), jnp.float32))
  for block in (16, 1024):
    index = rb.priority_index(buffer, block=block)
    assert int(index.num_positive) == int(rb.replay_num_transitions(buffer))
    for seed in range(5):
      key = jax.random.key(seed)
      flat = rb.replay_sample_prioritized_indices(buffer, key, 64, 0.6)
      blocked = rb.index_sample(index, key, 64, 0.6, buffer.length)
      np.testing.assert_array_equal(flat[0], blocked[0])
      np.testing.assert_array_equal(flat[1], blocked[1])
      np.testing.assert_allclose(flat[2], blocked[2], rtol=1e-5)


@on_the_setup_worker
def test_blocked_priority_updates_equal_the_flat_ones():
  config, trainer, state, _, _ = setup("gt")
  buffer = state.buffer
  index = rb.priority_index(buffer, block=16)
  env_idx, slot_idx, weight = rb.index_sample(index, jax.random.key(0), 32, 0.6,
                                              buffer.length)
  weight = weight.at[:3].set(0.0)  # fillers leave their priority alone
  td = jnp.linspace(-2.0, 3.0, 32)
  priority, max_priority = rb.replay_update_priorities(
      buffer.priority, buffer.max_priority, env_idx, slot_idx, td, weight, 0.6)
  index = rb.index_update_priorities(index, env_idx, slot_idx, td, weight, 0.6,
                                     buffer.length)
  written = rb.index_priorities(index, buffer)
  np.testing.assert_array_equal(written.priority, priority)
  assert float(written.max_priority) == float(max_priority)
  np.testing.assert_allclose(index.block_sum, jnp.sum(index.mass, axis=1), rtol=1e-6)


def test_map_seeds_equals_vmap():
  config = make_config("shared_2000", agent="rodqn", **TINY, slot_buckets=2)
  trainer = train.make_train(config)
  keys = jax.vmap(jax.random.key)(jnp.arange(2, dtype=jnp.uint32))
  state = jax.jit(jax.vmap(trainer.init))(keys)
  mapped, m_metrics = jax.jit(train.map_seeds(trainer.train_step))(state)
  vmapped, v_metrics = jax.jit(jax.vmap(trainer.train_step))(state)
  chex.assert_trees_all_close(mapped.params, vmapped.params, rtol=1e-4, atol=1e-7)
  np.testing.assert_array_equal(mapped.buffer.action, vmapped.buffer.action)
  for name in v_metrics:
    np.testing.assert_allclose(m_metrics[name], v_metrics[name], rtol=1e-4, atol=1e-7)
  one, _ = jax.jit(train.map_seeds(trainer.train_step))(jax.tree.map(lambda x: x[:1], state))
  chex.assert_trees_all_close(jax.tree.map(lambda x: x[0], one.params),
                              jax.tree.map(lambda x: x[0], mapped.params), rtol=1e-5, atol=1e-8)
