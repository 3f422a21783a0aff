"""Next-step auto-reset: the step after an episode ends is a reset step.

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

from roma_jax.env.environment import GridKitchen
from roma_jax.env.types import EnvParams, EnvState, TimeStep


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
