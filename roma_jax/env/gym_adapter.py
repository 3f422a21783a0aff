"""Gymnasium adapters for Grid Kitchen: a single `gymnasium.Env`, a jitted and vmapped
`gymnasium.vector.VectorEnv`, and the registration of every task.

    import gymnasium, roma_jax                      # importing roma_jax registers the ids
    env = gymnasium.make("roma_jax/toast_bread-v0", max_steps=100)
    envs = gymnasium.make_vec("roma_jax/toast_bread-v0", num_envs=64,
                              vectorization_mode="vector_entry_point")

Observations are dicts of NumPy arrays with the fields of `types.Observation` (ego and
patches are left out when `pixels=False`); `patch_mask` is returned as int8 0/1 (a
`MultiBinary` space) because gymnasium spaces have no bool Box. The state stays a JAX
pytree on the device; only what is returned is converted to NumPy.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Optional

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from roma_jax.env import kitchen
from roma_jax.env import objects as O
from roma_jax.env.environment import GridKitchen, make
from roma_jax.env.tasks import TASK_NAMES
from roma_jax.env.types import EnvConfig, HELD, NO_PARENT, PITCHES
from roma_jax.env.wrappers import AutoResetWrapper

ENV_ID_FORMAT = "roma_jax/{task}-v0"
ENTRY_POINT = "roma_jax.env.gym_adapter:GridKitchenGymEnv"
VECTOR_ENTRY_POINT = "roma_jax.env.gym_adapter:GridKitchenVectorEnv"


# ------------------------------------------------------------------------- helpers
@functools.lru_cache(maxsize=None)
def _jitted(config: EnvConfig):
  """(reset, step) jitted once per static config; shared by every env (and task) using it."""
  env = GridKitchen(config)
  return jax.jit(env.reset), jax.jit(env.step)


@functools.lru_cache(maxsize=None)
def _jitted_vector(config: EnvConfig):
  """Batched (reset, step): one vmapped call over all envs, same-step auto-reset."""
  env = AutoResetWrapper(GridKitchen(config))

  def reset(keys, params):
    return jax.vmap(env.reset, in_axes=(0, None))(keys, params)

  def step(key, states, actions, params):
    key, sub = jax.random.split(key)
    keys = jax.random.split(sub, actions.shape[0])
    states, ts = jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, states, actions, params)
    return key, states, ts

  return jax.jit(reset), jax.jit(step)


def _key_from(rng: np.random.Generator) -> jax.Array:
  """A JAX key with 64 bits drawn from a NumPy generator (gymnasium's seeding)."""
  hi, lo = rng.integers(0, 2 ** 32, size=2, dtype=np.uint32)
  return jax.random.fold_in(jax.random.key(int(hi)), int(lo))


def _obs_fields(obs) -> dict[str, Any]:
  """The non-None fields of an `Observation` (arrays or ShapeDtypeStructs), by name."""
  return {f.name: getattr(obs, f.name) for f in dataclasses.fields(obs)
          if getattr(obs, f.name) is not None}


def _field_space(name: str, shape: tuple[int, ...], dtype, config: EnvConfig) -> spaces.Space:
  dtype = np.dtype(dtype)
  if dtype == np.bool_:
    return spaces.MultiBinary(list(shape) if len(shape) != 1 else shape[0])  # int8 0/1
  if name == "loc":  # x, y, z (m), pitch, yaw, roll (degrees)
    assert shape == (6,), shape
    low = np.array([0.0, 0.0, 0.0, min(PITCHES), 0.0, -180.0], np.float32)
    high = np.array([kitchen.W * config.cell_size, kitchen.H * config.cell_size,
                     max(config.eye_height, 0.0), max(PITCHES), 360.0, 180.0], np.float32)
    return spaces.Box(low, high, shape, np.float32)
  if name == "gt_features":
    # Codes (type, index, parent incl. HELD=-2, liquid, temperature, flags) and a distance
    # in metres; one range covers every column.
    diag = float(np.hypot(kitchen.W * config.cell_size, kitchen.H * config.cell_size))
    max_dist = np.ceil(diag + config.eye_height + 2.0)
    high = max(config.num_objects - 1, O.NUM_TYPES - 1, max_dist)
    return spaces.Box(float(min(HELD, NO_PARENT, 0)), float(high), shape, np.float32)
  if name == "object_index":
    return spaces.Box(-1, config.num_objects - 1, shape, np.int32)
  if dtype == np.uint8:
    return spaces.Box(0, 255, shape, np.uint8)
  if np.issubdtype(dtype, np.integer):  # a field added later: widest range of its dtype
    info = np.iinfo(dtype)
    return spaces.Box(info.min, info.max, shape, dtype)
  return spaces.Box(-np.inf, np.inf, shape, dtype)


def observation_space(env: GridKitchen, params) -> spaces.Dict:
  """Space of one observation, derived from `env.observation_shapes(params)`."""
  fields = _obs_fields(env.observation_shapes(params))
  return spaces.Dict({k: _field_space(k, tuple(v.shape), v.dtype, env.config)
                      for k, v in fields.items()})


def _to_numpy(obs) -> dict[str, np.ndarray]:
  """Observation pytree (on device) -> dict of fresh, writable NumPy arrays (bool -> int8)."""
  host = jax.device_get(_obs_fields(obs))
  return {k: np.array(v, np.int8 if v.dtype == np.bool_ else v.dtype) for k, v in host.items()}


def _unbatch(obs: dict[str, np.ndarray], i: int) -> dict[str, np.ndarray]:
  return {k: v[i].copy() for k, v in obs.items()}


# ---------------------------------------------------------------------- single env
class GridKitchenGymEnv(gymnasium.Env):
  """One Grid Kitchen episode behind the gymnasium API (jitted reset/step).

  `terminated` is the task's success, `truncated` the env's own time limit
  (`max_steps`, 500 by default; never both). `info` has "success" and "action_ok".
  """

  metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

  def __init__(self, task: str = "toast_bread", preset: str = "cpu", randomize: bool = False,
               render_mode: Optional[str] = None, **config_overrides):
    if render_mode is not None and render_mode not in self.metadata["render_modes"]:
      raise ValueError(f"Unsupported render_mode {render_mode!r}; "
                       f"valid: {self.metadata['render_modes']}")
    self.task = task
    self.render_mode = render_mode
    self.env, self.params = make(task, preset=preset, randomize=randomize, **config_overrides)
    self.config = self.env.config
    self._reset_fn, self._step_fn = _jitted(self.config)
    self.observation_space = observation_space(self.env, self.params)
    self.action_space = spaces.Discrete(self.config.num_actions)
    self._state = None
    self._key = None

  def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
    super().reset(seed=seed)
    self._key, sub = jax.random.split(_key_from(self.np_random))
    self._state, ts = self._reset_fn(sub, self.params)
    success = bool(jax.device_get(ts.success))
    return _to_numpy(ts.observation), {"success": success, "action_ok": True}

  def step(self, action):
    if self._state is None:
      raise gymnasium.error.ResetNeeded("Call reset() before step().")
    a = int(action)
    if not 0 <= a < self.config.num_actions:
      raise ValueError(f"action {a} outside Discrete({self.config.num_actions})")
    self._key, sub = jax.random.split(self._key)
    self._state, ts = self._step_fn(sub, self._state, jnp.int32(a), self.params)
    reward, term, trunc, success, ok = jax.device_get(
        (ts.reward, ts.terminated, ts.truncated, ts.success, ts.action_ok))
    return (_to_numpy(ts.observation), float(reward), bool(term), bool(trunc),
            {"success": bool(success), "action_ok": bool(ok)})

  def render(self):
    if self.render_mode != "rgb_array":
      return None
    if self._state is None:
      raise gymnasium.error.ResetNeeded("Call reset() before render().")
    return np.asarray(self.env.render(self._state, self.params), np.uint8)

  def __repr__(self):
    return f"GridKitchenGymEnv(task={self.task!r}, {self.config})"


# ---------------------------------------------------------------------- vector env
class GridKitchenVectorEnv(gymnasium.vector.VectorEnv):
  """`num_envs` Grid Kitchen episodes stepped by one jitted, vmapped call.

  Auto-reset is same-step (`AutoResetWrapper`): when env i finishes, the returned
  observation row i is the first observation of its next episode, while reward,
  terminated, truncated and info describe the finished transition. Following
  gymnasium's `SyncVectorEnv` (same-step mode), `info["final_obs"]` is then an object
  array holding env i's true last observation (a single-env dict; None where not done)
  with mask `info["_final_obs"]`, and `info["final_info"]` its step info. For batched
  use, `info["final_obs_batch"]` holds the same observations as one batched dict (rows
  where `_final_obs` is False hold the ordinary next observation). `info["success"]`
  and `info["action_ok"]` are (num_envs,) bool arrays for every env.
  """

  metadata = {"render_modes": ["rgb_array"], "render_fps": 4,
              "autoreset_mode": AutoresetMode.SAME_STEP}

  def __init__(self, num_envs: int = 1, task: str = "toast_bread", preset: str = "cpu",
               randomize: bool = False, render_mode: Optional[str] = None,
               **config_overrides):
    super().__init__()
    if int(num_envs) < 1:
      raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if render_mode is not None and render_mode not in self.metadata["render_modes"]:
      raise ValueError(f"Unsupported render_mode {render_mode!r}; "
                       f"valid: {self.metadata['render_modes']}")
    self.num_envs = int(num_envs)
    self.task = task
    self.render_mode = render_mode
    self.env, self.params = make(task, preset=preset, randomize=randomize, **config_overrides)
    self.config = self.env.config
    self._reset_fn, self._step_fn = _jitted_vector(self.config)
    self.single_observation_space = observation_space(self.env, self.params)
    self.single_action_space = spaces.Discrete(self.config.num_actions)
    self.observation_space = batch_space(self.single_observation_space, self.num_envs)
    self.action_space = batch_space(self.single_action_space, self.num_envs)  # MultiDiscrete
    self._states = None
    self._key = None

  def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
    super().reset(seed=seed)
    keys = jax.random.split(_key_from(self.np_random), self.num_envs + 1)
    self._key = keys[0]
    self._states, ts = self._reset_fn(keys[1:], self.params)
    success = np.array(jax.device_get(ts.success), bool)
    ones = np.ones(self.num_envs, bool)
    return _to_numpy(ts.observation), {"success": success, "_success": ones.copy(),
                                       "action_ok": ones.copy(), "_action_ok": ones.copy()}

  def step(self, actions):
    if self._states is None:
      raise gymnasium.error.ResetNeeded("Call reset() before step().")
    a = np.asarray(actions)
    if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer):
      raise ValueError(f"actions must be {self.num_envs} integers, got {a.dtype} {a.shape}")
    if np.any((a < 0) | (a >= self.config.num_actions)):
      raise ValueError(f"actions {a} outside [0, {self.config.num_actions})")
    self._key, self._states, ts = self._step_fn(
        self._key, self._states, jnp.asarray(a, jnp.int32), self.params)
    reward, term, trunc, success, ok = jax.device_get(
        (ts.reward, ts.terminated, ts.truncated, ts.success, ts.action_ok))
    term, trunc = np.array(term, bool), np.array(trunc, bool)
    success, ok = np.array(success, bool), np.array(ok, bool)
    ones = np.ones(self.num_envs, bool)
    info = {"success": success, "_success": ones.copy(), "action_ok": ok,
            "_action_ok": ones.copy()}
    done = term | trunc
    if done.any():
      final = _to_numpy(ts.final_observation)
      final_obs = np.full(self.num_envs, None, dtype=object)
      for i in np.flatnonzero(done):
        final_obs[i] = _unbatch(final, i)
      info.update(
          final_obs=final_obs, _final_obs=done.copy(), final_obs_batch=final,
          _final_obs_batch=done.copy(),
          final_info={"success": success.copy(), "_success": done.copy(),
                      "action_ok": ok.copy(), "_action_ok": done.copy()},
          _final_info=done.copy())
    return (_to_numpy(ts.observation), np.array(reward, np.float32), term, trunc, info)

  def render(self):
    if self.render_mode != "rgb_array":
      return None
    if self._states is None:
      raise gymnasium.error.ResetNeeded("Call reset() before render().")
    return tuple(
        np.asarray(self.env.render(jax.tree.map(lambda x, i=i: x[i], self._states),
                                   self.params), np.uint8)
        for i in range(self.num_envs))

  def __repr__(self):
    return f"GridKitchenVectorEnv(task={self.task!r}, num_envs={self.num_envs})"


# -------------------------------------------------------------------- registration
def env_id(task: str) -> str:
  return ENV_ID_FORMAT.format(task=task)


def register_envs() -> list[str]:
  """Registers `roma_jax/<task>-v0` for every task (ids already registered are skipped).

  No TimeLimit wrapper (max_episode_steps=None): the env truncates itself at
  `max_steps`, which keeps terminated and truncated apart. Returns all the ids.
  """
  ids = []
  for task in TASK_NAMES:
    i = env_id(task)
    ids.append(i)
    if i in gymnasium.registry:
      continue
    gymnasium.register(id=i, entry_point=ENTRY_POINT, vector_entry_point=VECTOR_ENTRY_POINT,
                       kwargs={"task": task}, max_episode_steps=None)
  return ids
