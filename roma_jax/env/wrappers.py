"""Wrappers over the functional API."""
from __future__ import annotations

import jax
import jax.numpy as jnp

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
