"""ROMA's training system (paper Algorithm 1) as one jitted program, PureJaxRL style.

`make_train(config)` returns pure functions:
  init(key) -> TrainState
  train_step(state) -> (state, metrics)   # collect T steps x num_envs, insert, m updates
  evaluate(state, key) -> metrics         # 5K frames at epsilon 0.1 (section 5.2)
All of them jit once and run over a leading seed axis: `jax.vmap(init)(keys)`, and
`map_seeds(train_step)` (one seed after another, so the update's per-batch choice of slot
width stays a real branch: under vmap lax.switch computes every branch); the Python loop in
launch/train.py only logs, evaluates, checkpoints and prints progress. The loss (eq. 9)
and one gradient step on it are roma_jax.agent.learner's; the losses themselves are
roma_jax.agent.objectives'.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct

import roma_jax.env as grid
from roma_jax import replay as rb
from roma_jax.agent import learner, networks, objectives
from roma_jax.agent.learner import object_model_forecast  # noqa: F401  (its old path)
from roma_jax.config import TrainConfig  # noqa: F401 (re-exported)
from roma_jax.env import objects as O
from roma_jax.env.wrappers import NextStepAutoReset


@struct.dataclass
class TrainState:
  params: Any
  target_params: Any
  opt_state: Any
  buffer: rb.ReplayBuffer
  env_state: Any              # batched NextStepAutoReset state
  obs: grid.Observation       # batched current observation
  episode_return: chex.Array  # [num_envs] running return of the current episodes
  key: chex.Array
  env_steps: chex.Array       # int32: samples collected so far
  updates: chex.Array         # int32: gradient steps so far


def replay_fields(agent: str) -> tuple[str, ...]:
  # The gt agent reads object features, the others pixels: store only what is read.
  if agent == "gt":  # App. C.2: gt features replace the patches; the ego image stays context
    return ("ego", "patch_mask", "loc", "gt_features", "object_index")
  return ("ego", "patches", "patch_mask", "loc", "object_index")


def valid_action_mask(patch_mask: chex.Array) -> chex.Array:
  """[..., 8 + N*8]: navigation always, interactions only on visible slots."""
  inter = jnp.repeat(patch_mask, O.NUM_INTERACTIONS, axis=-1)
  nav = jnp.ones(patch_mask.shape[:-1] + (O.NUM_NAV,), bool)
  return jnp.concatenate([nav, inter], axis=-1)


def epsilon_greedy(key, q, patch_mask, epsilon):
  """Greedy on q (padded slots are -inf), else uniform over the valid actions only."""
  k_explore, k_action = jax.random.split(key)
  valid = valid_action_mask(patch_mask)
  random_action = jax.random.categorical(k_action, jnp.where(valid, 0.0, -jnp.inf))
  greedy = jnp.argmax(q, axis=-1)
  explore = jax.random.uniform(k_explore, greedy.shape) < epsilon
  return jnp.where(explore, random_action, greedy).astype(jnp.int32)


def epsilon_at(config: TrainConfig, env_steps):
  """The exploration epsilon after env_steps samples: linear from epsilon_start at 0 to
  epsilon_end at epsilon_decay_steps, then constant (C.1)."""
  frac = jnp.clip(env_steps / config.epsilon_decay_steps, 0.0, 1.0)
  return config.epsilon_start + frac * (config.epsilon_end - config.epsilon_start)


def importance_exponent_at(config: TrainConfig, env_steps):
  """Prioritized replay's importance-sampling exponent after env_steps samples: linear
  from importance_exponent_start at 0 to importance_exponent_end at total_steps."""
  frac = jnp.clip(env_steps / config.total_steps, 0.0, 1.0)
  return (config.importance_exponent_start
          + frac * (config.importance_exponent_end - config.importance_exponent_start))


def make_train(config: TrainConfig):
  config = config.validate()
  env, env_params = grid.make(config.task, preset=config.preset,
                              randomize=config.randomize_layout,
                              max_steps=config.max_episode_steps, cell_size=config.cell_size)
  wrapper = NextStepAutoReset(env)
  network = networks.make_network(config.agent, config.preset,
                                  attention_norm=config.attention_norm,
                                  attention_logit_cap=config.attention_logit_cap)
  optimizer = learner.make_optimizer(config)
  n = config.num_envs
  fields = replay_fields(config.agent)
  v_reset = jax.vmap(wrapper.reset, in_axes=(0, None))
  v_step = jax.vmap(wrapper.step, in_axes=(0, 0, 0, None))

  def init(key) -> TrainState:
    k_net, k_env, k_state = jax.random.split(key, 3)
    env_state, ts = v_reset(jax.random.split(k_env, n), env_params)
    obs = ts.observation
    params = network.init(k_net, obs)
    one_obs = jax.tree.map(lambda x: x[0], obs)
    buffer = rb.replay_init(one_obs, n, config.replay_capacity, fields,
                            prioritized=config.prioritized_replay)
    return TrainState(params=params, target_params=params, opt_state=optimizer.init(params),
                      buffer=buffer, env_state=env_state, obs=obs,
                      episode_return=jnp.zeros(n), key=k_state, env_steps=jnp.int32(0),
                      updates=jnp.int32(0))

  # ------------------------------------------------------------------ collection
  def collect(state: TrainState):
    def one_step(carry, _):
      state, stats = carry
      key, k_act, k_env = jax.random.split(state.key, 3)
      q = network.apply(state.params, state.obs).q
      eps = epsilon_at(config, state.env_steps)
      actions = epsilon_greedy(k_act, q, state.obs.patch_mask, eps)
      env_state, ts, is_reset = v_step(jax.random.split(k_env, n), state.env_state, actions,
                                       env_params)
      buffer = rb.replay_add(state.buffer, state.obs, actions, ts.reward, ts.terminated,
                             ts.truncated, is_reset)
      ret = state.episode_return + jnp.where(is_reset, 0.0, ts.reward)
      done = (ts.terminated | ts.truncated) & ~is_reset
      stats = dict(episodes=stats["episodes"] + jnp.sum(done),
                   successes=stats["successes"] + jnp.sum(done & ts.terminated),
                   return_sum=stats["return_sum"] + jnp.sum(jnp.where(done, ret, 0.0)),
                   interactions=stats["interactions"]
                   + jnp.sum((actions >= O.NUM_NAV) & ~is_reset))
      state = state.replace(buffer=buffer, env_state=env_state, obs=ts.observation,
                            episode_return=jnp.where(done, 0.0, ret), key=key,
                            env_steps=state.env_steps + n)
      return (state, stats), None

    zero = dict(episodes=jnp.int32(0), successes=jnp.int32(0), return_sum=jnp.float32(0.0),
                interactions=jnp.int32(0))
    (state, stats), _ = jax.lax.scan(one_step, (state, zero), None, length=config.collect_steps)
    return state, stats

  # ------------------------------------------------------------------ learning
  value_bounds = (objectives.return_bounds(env.config.success_reward, env.config.step_penalty,
                                          config.gamma) if config.clip_bootstrap else None)
  loss_fn = learner.make_loss(config, network, value_bounds)
  gradient_step = learner.make_gradient_step(config, loss_fn, optimizer)

  def update(buffer: rb.ReplayBuffer, importance_exponent, carry, _):
    params, target_params, opt_state, key, index = carry
    key, k_sample, k_loss = jax.random.split(key, 3)
    if config.prioritized_replay:
      # The frames stay read-only; only the blocked priorities are carried through the loop.
      env_idx, slot_idx, weight = rb.index_sample(index, k_sample, config.batch_size,
                                                  importance_exponent, buffer.length)
      batch = rb.replay_gather_n_step(buffer, env_idx, slot_idx, weight, config.n_step,
                                      config.gamma)
    else:
      batch = rb.replay_sample(buffer, k_sample, config.batch_size, n_step=config.n_step,
                               gamma=config.gamma)
    params, target_params, opt_state, metrics, td_error = gradient_step(
        params, target_params, opt_state, batch, k_loss)
    if config.prioritized_replay:
      index = rb.index_update_priorities(index, env_idx, slot_idx, td_error, batch.weight,
                                         config.priority_exponent, buffer.length)
    return (params, target_params, opt_state, key, index), metrics

  def train_step(state: TrainState):
    state, stats = collect(state)
    # The buffer is read-only during the updates: close over it rather than carry it,
    # so the loop never copies it.
    index = rb.priority_index(state.buffer) if config.prioritized_replay else None
    carry = (state.params, state.target_params, state.opt_state, state.key, index)
    # Uniform replay never reads it: leave total_steps out of that graph, so runs that
    # differ only in their length share one compilation (and the XLA compilation cache).
    importance_exponent = (importance_exponent_at(config, state.env_steps)
                           if config.prioritized_replay else jnp.float32(1.0))
    carry, metrics = jax.lax.scan(
        functools.partial(update, state.buffer, importance_exponent),
        carry, None, length=config.updates_per_collect)
    params, target_params, opt_state, key, index = carry
    buffer = (rb.index_priorities(index, state.buffer) if config.prioritized_replay
              else state.buffer)
    state = state.replace(params=params, target_params=target_params, opt_state=opt_state,
                          key=key, updates=state.updates + config.updates_per_collect,
                          buffer=buffer)
    metrics = jax.tree.map(jnp.mean, metrics)
    episodes = jnp.maximum(stats["episodes"], 1)
    metrics.update(env_steps=state.env_steps, updates=state.updates,
                   epsilon=epsilon_at(config, state.env_steps), train_episodes=stats["episodes"],
                   train_success_rate=stats["successes"] / episodes,
                   train_return=stats["return_sum"] / episodes,
                   interaction_fraction=stats["interactions"] / config.samples_per_step)
    return state, metrics

  # ------------------------------------------------------------------ evaluation
  eval_steps = -(-config.eval_frames // n)

  def evaluate(state: TrainState, key, epsilon=None) -> dict:
    """Section 5.2: eval_frames frames at epsilon 0.1 (config.eval_epsilon, or `epsilon`:
    1.0 gives the random policy's rates) from fresh episodes; success rate = completed /
    finished episodes, return = mean return of finished episodes."""
    epsilon = config.eval_epsilon if epsilon is None else epsilon
    k_reset, key = jax.random.split(key)
    env_state, ts = v_reset(jax.random.split(k_reset, n), env_params)

    def one_step(carry, _):
      env_state, obs, key, ret, stats = carry
      key, k_act, k_env = jax.random.split(key, 3)
      q = network.apply(state.params, obs).q
      actions = epsilon_greedy(k_act, q, obs.patch_mask, epsilon)
      env_state, ts, is_reset = v_step(jax.random.split(k_env, n), env_state, actions, env_params)
      ret = ret + jnp.where(is_reset, 0.0, ts.reward)
      done = (ts.terminated | ts.truncated) & ~is_reset
      stats = (stats[0] + jnp.sum(done), stats[1] + jnp.sum(done & ts.terminated),
               stats[2] + jnp.sum(jnp.where(done, ret, 0.0)))
      return (env_state, ts.observation, key, jnp.where(done, 0.0, ret), stats), None

    init_carry = (env_state, ts.observation, key, jnp.zeros(n),
                  (jnp.int32(0), jnp.int32(0), jnp.float32(0.0)))
    (_, _, _, _, (episodes, successes, return_sum)), _ = jax.lax.scan(
        one_step, init_carry, None, length=eval_steps)
    finished = jnp.maximum(episodes, 1)
    return dict(env_steps=state.env_steps, success_rate=successes / finished,
                episode_return=return_sum / finished, episodes=episodes)

  return Trainer(init=init, train_step=train_step, evaluate=evaluate, config=config, env=env,
                 env_params=env_params, network=network, optimizer=optimizer,
                 gradient_step=gradient_step, loss=loss_fn)


@dataclasses.dataclass(frozen=True)
class Trainer:
  """What make_train returns: pure functions plus the objects they close over."""
  init: Any
  train_step: Any
  evaluate: Any
  config: TrainConfig
  env: Any
  env_params: Any
  network: Any
  optimizer: Any
  gradient_step: Any   # one update on a given batch (used by the Python-loop reference)
  loss: Any            # the loss of that update, eq. 9 (make_loss), for diagnostics


def map_seeds(fn):
  """`fn` over a leading seed axis of every argument and output, seed after seed.

  Like jax.vmap(fn) in what it returns, but each seed runs the unbatched program, so a
  lax.switch inside (the update's slot width) runs one branch, not all of them. One seed
  is squeezed rather than mapped (no copy of the state); several run under lax.map, and on
  several devices under shard_map with each device mapping its own seeds (the seed axis
  placed as `shard_over_seeds` does)."""

  def one_by_one(*args):
    return jax.lax.map(lambda a: fn(*a), args)

  def mapped(*args):
    num_seeds = jax.tree.leaves(args)[0].shape[0]
    if num_seeds == 1:
      out = fn(*jax.tree.map(lambda x: x[0], args))
      return jax.tree.map(lambda x: x[None], out)
    devices = jax.local_devices()
    if len(devices) == 1:
      return one_by_one(*args)
    mesh = jax.sharding.Mesh(devices, ("seed",))
    spec = jax.sharding.PartitionSpec("seed")
    # check_vma=False: the env's lax.cond mixes per-seed values and constants.
    return jax.shard_map(one_by_one, mesh=mesh, in_specs=spec, out_specs=spec,
                         check_vma=False)(*args)

  return mapped


def shard_over_seeds(tree, num_seeds: int):
  """Places a seed-vmapped pytree with its leading (seed) axis split over this process's
  devices (jax.sharding); jit then runs each device's seeds there. No-op on one device.
  Seeds are independent, so on several hosts each process shards its own seeds over its
  local devices and no cross-host communication is needed."""
  devices = jax.local_devices()
  if len(devices) == 1:
    return tree
  if num_seeds % len(devices):
    raise ValueError(f"num_seeds={num_seeds} must be a multiple of the {len(devices)} devices")
  mesh = jax.sharding.Mesh(devices, ("seed",))
  sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("seed"))
  return jax.device_put(tree, sharding)
