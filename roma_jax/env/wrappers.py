"""Auto-reset wrappers over the functional API.

`AutoResetWrapper` and `OptimisticAutoResetWrapper` reset in the same step (gymnax
style). `NextStepAutoReset` (used by training and the replay buffer) is the next-step
auto-reset: the step after an episode ends is a reset step.

Why (vs. the same-step `AutoResetWrapper`): per environment the observations form one
plain sequence o_0, o_1, ... in which o_{t+1} is always the true successor of o_t, so a
replay buffer can store each frame once and read s_{t+1} as "the next frame of the same
environment" (one stored observation per transition, see `roma_jax.replay`). The price
is one wasted step per episode: the step taken from an episode's final observation only
resets, and its "transition" (final obs -> first obs of the next episode) is marked by
`is_reset` so it is never learned from.

    env, params = roma_jax.make("toast_bread")
    wrapped = NextStepAutoReset(env)
    state, ts = wrapped.reset(key, params)
    state, ts, is_reset = wrapped.step(key, state, action, params)

`step` returns a 3-tuple; `is_reset` (bool) is True when this call performed a reset
(the action was ignored); then `ts` is the reset's timestep: the next episode's first
observation, reward 0, terminated False, truncated False. Otherwise `ts` is the plain
env step (its `final_observation == observation`: the true final observation of an
ending episode is `ts.observation` itself, and the next call resets).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from roma_jax.env import core
from roma_jax.env.environment import GridKitchen
from roma_jax.env.types import EnvParams, EnvState, TimeStep


class AutoResetWrapper:
  """Resets finished episodes inside `step` (same step).

  The returned `timestep.observation` is the first observation of the new episode,
  while `timestep.final_observation` keeps the true s_{t+1} of the finished one, and
  reward/terminated/truncated describe the finished transition. The replay buffer
  stores `final_observation` as s_{t+1} so a terminal transition never carries the
  next episode's first observation.
  """

  def __init__(self, env: GridKitchen):
    self.env = env
    self.config = env.config

  def __getattr__(self, name):
    return getattr(self.env, name)

  def reset(self, key, params: EnvParams):
    return self.env.reset(key, params)

  def step(self, key, state: EnvState, action, params: EnvParams):
    k_step, k_reset = jax.random.split(key)
    next_state, ts = self.env.step(k_step, state, action, params)
    reset_state, reset_ts = self.env.reset(k_reset, params)
    done = ts.done
    state_out = jax.tree.map(lambda r, n: jnp.where(done, r, n), reset_state, next_state)
    obs = jax.tree.map(lambda r, n: jnp.where(done, r, n), reset_ts.observation, ts.observation)
    return state_out, ts.replace(observation=obs, final_observation=ts.observation)


class OptimisticAutoResetWrapper:
  """Batch-level auto-reset that computes only `num_envs // reset_ratio` fresh resets
  per step and hands them to the environments that finished (the "optimistic reset"
  of gymnax): when more environments finish in one step than there are fresh resets,
  several of them start from the same reset state (a correlated start, same marginal
  distribution). Rendering a reset costs as much as a step, so this nearly halves the
  cost of a large batch. `reset_ratio=1` gives exact independent resets.

  Works on batched inputs: keys [B], states [B, ...], actions [B].
  Same-step semantics and `final_observation` as AutoResetWrapper.
  """

  def __init__(self, env: GridKitchen, num_envs: int, reset_ratio: int = 16):
    if num_envs % reset_ratio:
      raise ValueError(f"num_envs={num_envs} must be divisible by reset_ratio={reset_ratio}")
    self.env = env
    self.config = env.config
    self.num_envs = num_envs
    self.num_resets = num_envs // reset_ratio

  def reset(self, keys, params: EnvParams):
    return jax.vmap(self.env.reset, in_axes=(0, None))(keys, params)

  def step(self, keys, states: EnvState, actions, params: EnvParams):
    chex_batch = keys.shape[0]
    if chex_batch != self.num_envs:
      raise ValueError(f"expected {self.num_envs} keys, got {chex_batch}")
    step_keys, reset_keys = jax.vmap(jax.random.split, out_axes=1)(keys)
    next_states, ts = jax.vmap(self.env.step, in_axes=(0, 0, 0, None))(
        step_keys, states, actions, params)
    reset_states, reset_ts = jax.vmap(self.env.reset, in_axes=(0, None))(
        reset_keys[: self.num_resets], params)
    done = ts.done
    # The i-th finished environment takes fresh reset number i mod num_resets.
    which = (jnp.cumsum(done) - 1) % self.num_resets
    pick = lambda r, n: jnp.where(done.reshape((-1,) + (1,) * (n.ndim - 1)), r[which], n)
    states_out = jax.tree.map(pick, reset_states, next_states)
    obs = jax.tree.map(pick, reset_ts.observation, ts.observation)
    return states_out, ts.replace(observation=obs, final_observation=ts.observation)


@struct.dataclass
class NextStepState:
  env_state: EnvState
  needs_reset: jax.Array  # bool: the previous step ended the episode -> next step resets


def _select(pred, on_true, on_false):
  """Elementwise tree select on a scalar predicate (vmappable; no Python branching)."""
  return jax.tree.map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


class NextStepAutoReset:
  """Wraps a `GridKitchen`; pure methods, so `jax.jit` / `jax.vmap` apply directly."""

  def __init__(self, env: GridKitchen):
    self.env = env
    self.config = env.config

  def __getattr__(self, name):
    return getattr(self.env, name)

  def reset(self, key, params: EnvParams) -> tuple[NextStepState, TimeStep]:
    env_state, ts = self.env.reset(key, params)
    return NextStepState(env_state=env_state, needs_reset=jnp.bool_(False)), ts

  def step(self, key, state: NextStepState, action, params: EnvParams
           ) -> tuple[NextStepState, TimeStep, jax.Array]:
    """Returns (state, timestep, is_reset); see the module docstring."""
    if self.config.appearance != "legacy":
      return self._step_one_render(key, state, action, params)
    k_step, k_reset = jax.random.split(key)
    # Both branches are computed and selected: under vmap a lax.cond would do the same,
    # and a fixed layout's reset is a cheap cache lookup.
    stepped_state, stepped_ts = self.env.step(k_step, state.env_state, action, params)
    reset_state, reset_ts = self.env.reset(k_reset, params)
    is_reset = jnp.asarray(state.needs_reset, bool)
    env_state = _select(is_reset, reset_state, stepped_state)
    ts = _select(is_reset, reset_ts, stepped_ts)
    # The reset's timestep already has reward 0, terminated False, truncated False.
    needs_reset = ~is_reset & ts.done
    return NextStepState(env_state=env_state, needs_reset=needs_reset), ts, is_reset

  def _step_one_render(self, key, state: NextStepState, action, params: EnvParams):
    """The same result as `step`'s two branches, rendering once: a step either resets
    or moves, so the next state is chosen first and observed once (a varied reset
    cannot come from the reset cache, and rendering is most of a step)."""
    config = self.config
    k_step, k_reset = jax.random.split(key)
    moved, ok = core.transition(config, state.env_state, action, params)
    first = core.initial_state(config, k_reset, params)
    is_reset = jnp.asarray(state.needs_reset, bool)
    pre = _select(is_reset, first, moved)
    data = lambda k: jax.random.key_data(k) if jnp.issubdtype(k.dtype, jax.dtypes.prng_key) else k
    k_obs = jnp.where(is_reset, data(core.reset_observation_key(k_reset)), data(k_step))
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
      k_obs = jax.random.wrap_key_data(k_obs, impl=jax.random.key_impl(key))
    obs, idx, mask, dist = core.observe(config, params, pre, k_obs)
    env_state = pre.replace(visible_idx=idx, visible_mask=mask, visible_dist=dist)
    ts = _select(is_reset, core.reset_timestep(env_state, obs),
                 core.step_timestep(config, env_state, obs, ok))
    needs_reset = ~is_reset & ts.done
    return NextStepState(env_state=env_state, needs_reset=needs_reset), ts, is_reset
