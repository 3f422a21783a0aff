"""Core API of Grid Kitchen: compilation, batching, determinism, spawn, observations,
rewards / termination / truncation, errors, the symbolic path and auto-reset."""
from __future__ import annotations

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import roma_jax.env as grid
from conftest import (Kitchen, PIXEL_CONFIG, STEP_PENALTY, SUCCESS_REWARD, SYM_CONFIG,
                      all_poses, assert_trees_match, fns, interaction_action, params_for,
                      slot_of)
from roma_jax.env import core
from roma_jax.env import generator
from roma_jax.env import kitchen
from roma_jax.env import objects as O
from roma_jax.env import tasks
from roma_jax.env.objects import Interaction as I
from roma_jax.env.objects import Nav
from roma_jax.env.types import NUM_GT_FEATURES, PITCHES, EnvConfig, ObjectTable, get_preset

N_MAX = PIXEL_CONFIG.max_visible
PITCH0 = PITCHES.index(0)


# --------------------------------------------------------------------- compile once
@jax.jit
@chex.assert_max_traces(n=1)
def _reset_once(key, params):
  return core.reset(PIXEL_CONFIG, key, params)


@jax.jit
@chex.assert_max_traces(n=1)
def _step_once(key, state, action, params):
  return core.step(PIXEL_CONFIG, key, state, action, params)


def test_reset_and_step_compile_once():
  params = [params_for("make_coffee"), params_for("slice_bread")]
  actions = [Nav.MoveAhead, Nav.RotateRight, Nav.LookDown, 8 + I.Pickup, 8 + 3 * 8 + I.Open,
             Nav.MoveLeft, N_MAX * 8 + 7]
  for seed in range(3):
    for p in params:
      state, ts = _reset_once(jax.random.key(seed), p)
      for t, a in enumerate(actions):
        state, ts = _step_once(jax.random.key(100 * seed + t), state, jnp.int32(a), p)
      assert int(state.step_count) == len(actions)
  # Changing the action, the key, the state or the task never retraces.
  assert _reset_once._cache_size() == 1
  assert _step_once._cache_size() == 1


# ------------------------------------------------------------------ vmap == one by one
_BATCH_TASKS = ("make_coffee", "slice_bread", "toast_bread", "make_coffee")
_BATCH_STEPS = 6


@jax.jit
def _batched_rollout(keys, params, actions):
  """reset, then len(actions) steps of a vmapped batch; returns stacked [T+1, B, ...]."""
  reset = jax.vmap(functools.partial(core.reset, PIXEL_CONFIG))
  step = jax.vmap(functools.partial(core.step, PIXEL_CONFIG))
  state, ts = reset(keys, params)

  def body(state, action):
    state, ts = step(keys, state, action, params)
    return state, (state, ts)

  _, (states, tss) = jax.lax.scan(body, state, actions)
  cat = lambda first, rest: jnp.concatenate([first[None], rest])
  return jax.tree.map(cat, (state, ts), (states, tss))


def test_vmapped_batch_matches_single_envs(pixel_fns):
  ps = [params_for(t) for t in _BATCH_TASKS]
  params = jax.tree.map(lambda *x: jnp.stack(x), *ps)
  keys = jax.random.split(jax.random.key(7), len(ps))
  # Random actions, biased to the first patch slots so some interactions succeed.
  actions = jax.random.randint(jax.random.key(3), (_BATCH_STEPS, len(ps)), 0, 8 + 8 * 3)
  actions = actions.at[0].set(Nav.RotateRight).astype(jnp.int32)
  batched = _batched_rollout(keys, params, actions)
  for b in range(len(ps)):
    state, ts = pixel_fns.reset(keys[b], ps[b])
    assert_trees_match(jax.tree.map(lambda x: x[0, b], batched), (state, ts))
    for t in range(_BATCH_STEPS):
      state, ts = pixel_fns.step(state, actions[t, b], ps[b], key=keys[b])
      assert_trees_match(jax.tree.map(lambda x: x[t + 1, b], batched), (state, ts))
  # The batch is not trivially uniform: the envs differ.
  first = batched[0].agent_cell[0]
  assert len({tuple(c) for c in np.asarray(first)}) > 1


# --------------------------------------------------------------- seeds and the spawn
def _trajectory(f, params, key, actions):
  state, ts = f.reset(key, params)
  out = [(state, ts)]
  for a in actions:
    state, ts = f.step(state, a, params)
    out.append((state, ts))
  return out


def test_same_key_same_trajectory(pixel_fns):
  params = params_for("make_coffee")
  actions = [Nav.MoveAhead, Nav.RotateLeft, 8 + I.Pickup, Nav.LookUp, Nav.MoveRight, 8 + 8]
  a = _trajectory(pixel_fns, params, jax.random.key(11), actions)
  b = _trajectory(pixel_fns, params, jax.random.key(11), actions)
  chex.assert_trees_all_equal(a, b)
  c = _trajectory(pixel_fns, params, jax.random.key(12), actions)
  assert not np.array_equal(a[0][0].agent_cell, c[0][0].agent_cell)


def test_spawn_on_floor_facing_north(pixel_fns):
  params = params_for("toast_bread")
  cells = []
  for seed in range(24):
    state, ts = pixel_fns.reset(jax.random.key(seed), params)
    r, c = (int(x) for x in state.agent_cell)
    cells.append((r, c))
    assert kitchen.WALKABLE[r, c], f"spawned on {(r, c)} = {kitchen.cell_char(r, c)!r}"
    assert kitchen.cell_char(r, c) == "."
    assert int(state.yaw) == 0 and int(state.pitch) == PITCH0
    assert int(state.step_count) == 0 and int(state.held) == -1
    loc = np.asarray(ts.observation.loc)
    cs = PIXEL_CONFIG.cell_size
    np.testing.assert_allclose(loc, [(c + 0.5) * cs, (r + 0.5) * cs,
                                     PIXEL_CONFIG.eye_height, 0.0, 0.0, 0.0], atol=1e-6)
    # The episode starts from the task's initial object table.
    chex.assert_trees_all_equal(state.objects, params.init_objects)
    assert float(ts.reward) == 0.0 and not bool(ts.terminated) and not bool(ts.truncated)
  assert len(set(cells)) >= 10, f"seeds do not vary the spawn: {sorted(set(cells))}"


# ------------------------------------------------------------------------ observation
def _check_observation(config, obs, state):
  e, p = config.ego_size, config.patch_size
  if config.pixels:
    chex.assert_shape(obs.ego, (e, e, 1))
    chex.assert_type(obs.ego, np.uint8)
    chex.assert_shape(obs.patches, (N_MAX, p, p, 1))
    chex.assert_type(obs.patches, np.uint8)
  chex.assert_shape(obs.patch_mask, (N_MAX,))
  chex.assert_type(obs.patch_mask, bool)
  chex.assert_shape(obs.loc, (6,))
  chex.assert_type(obs.loc, np.float32)
  chex.assert_shape(obs.gt_features, (N_MAX, NUM_GT_FEATURES))
  chex.assert_type(obs.gt_features, np.float32)
  chex.assert_shape(obs.object_index, (N_MAX,))
  chex.assert_type(obs.object_index, np.int32)
  mask = np.asarray(obs.patch_mask)
  idx = np.asarray(obs.object_index)
  gt = np.asarray(obs.gt_features)
  o = jax.device_get(state.objects)
  # -1 exactly on the padded slots; valid slots come first, at most N_max of them.
  np.testing.assert_array_equal(idx == -1, ~mask)
  n = int(mask.sum())
  assert mask[:n].all() and not mask[n:].any()
  assert n >= 1
  assert len(set(idx[:n].tolist())) == n, "an object shows in two slots"
  assert np.asarray(o.alive)[idx[:n]].all()
  # Nearest first.
  dist = np.asarray(state.visible_dist)[:n]
  assert (np.diff(dist) >= 0).all(), dist
  np.testing.assert_array_equal(np.asarray(state.visible_idx), idx)
  np.testing.assert_array_equal(np.asarray(state.visible_mask), mask)
  # Ground-truth features of the valid slots, zero on the padded ones.
  np.testing.assert_array_equal(gt[:n, 0], np.asarray(o.obj_type)[idx[:n]])
  np.testing.assert_array_equal(gt[:n, 1], idx[:n])
  np.testing.assert_allclose(gt[:n, 3], dist, atol=1e-6)
  np.testing.assert_array_equal(gt[:n, 4], 1.0)
  np.testing.assert_array_equal(gt[n:], 0.0)
  if config.pixels:
    patches = np.asarray(obs.patches)
    assert not patches[n:].any(), "padded patches must be all zero"
    assert patches[:n].reshape(n, -1).any(axis=1).all(), "a visible patch is blank"


def test_observation_shapes_and_padding(pixel_fns):
  params = params_for("make_salad")
  state, ts = pixel_fns.reset(jax.random.key(0), params)
  _check_observation(PIXEL_CONFIG, ts.observation, state)
  chex.assert_trees_all_equal(ts.observation, ts.final_observation)
  k = Kitchen("make_salad", seed=0)
  for target in ("Plate", "Knife", "Fridge", "Egg"):
    k.teleport(target)
    _check_observation(PIXEL_CONFIG, k.ts.observation, k.state)
    for a in (Nav.RotateRight, Nav.LookDown):
      k.act(a)
      if bool(k.state.visible_mask[0]):
        _check_observation(PIXEL_CONFIG, k.ts.observation, k.state)
  shapes = grid.GridKitchen(PIXEL_CONFIG).observation_shapes(params)
  chex.assert_trees_all_equal_shapes_and_dtypes(shapes, ts.observation)
  chex.assert_type(ts.reward, np.float32)
  chex.assert_type([ts.terminated, ts.truncated, ts.success, ts.action_ok], bool)
  assert PIXEL_CONFIG.num_actions == 8 + 8 * N_MAX


_SMALL = get_preset("cpu", pixels=False, max_visible=4)


@jax.jit
def _visible_counts(params, cells, yaws, pitches):
  def one(cell, yaw, pitch):
    vis = core.visibility(_SMALL, params, params.init_objects, cell, yaw, pitch)
    return vis["visible"], vis["dist"]
  return jax.vmap(one)(cells, yaws, pitches)


def test_at_most_n_max_visible_nearest_first():
  params = params_for("make_salad", _SMALL)
  f = fns(_SMALL)
  cells, yaws, pitches = all_poses()
  visible, dist = (np.asarray(x) for x in _visible_counts(params, cells, yaws, pitches))
  crowded = np.nonzero(visible.sum(1) > _SMALL.max_visible + 1)[0]
  assert crowded.size > 0
  state, _ = f.reset(jax.random.key(0), params)
  for i in crowded[:: max(1, crowded.size // 5)]:
    s = state.replace(agent_cell=jnp.asarray(cells[i]), yaw=jnp.int32(yaws[i]),
                      pitch=jnp.int32(pitches[i]))
    s, obs = f.observe(s, params)
    assert obs.ego is None and obs.patches is None
    chex.assert_shape(obs.object_index, (_SMALL.max_visible,))
    assert bool(np.asarray(obs.patch_mask).all())
    chosen = np.asarray(obs.object_index)
    nearest = np.argsort(np.where(visible[i], dist[i], np.inf), kind="stable")
    assert set(chosen) <= set(np.nonzero(visible[i])[0])
    np.testing.assert_allclose(np.sort(dist[i][chosen]), np.sort(dist[i][nearest[:4]]),
                               atol=1e-6)
    assert (np.diff(np.asarray(s.visible_dist)) >= 0).all()
    # Every visible object left out is at least as far as the farthest shown.
    left_out = visible[i].copy()
    left_out[chosen] = False
    assert (dist[i][left_out] >= dist[i][chosen].max() - 1e-6).all()


# ------------------------------------------------------------ reward and termination
def test_step_penalty_and_success_reward():
  k = Kitchen("slice_bread_nt")
  for a in (Nav.RotateRight, Nav.MoveAhead, Nav.LookUp, Nav.LookDown):
    ts = k.act(a)
    assert np.float32(ts.reward) == STEP_PENALTY
    assert not bool(ts.terminated) and not bool(ts.truncated) and not bool(ts.done)
  ts = k.interact(I.Pickup, "Knife", expect_ok=True)
  assert np.float32(ts.reward) == STEP_PENALTY and not bool(ts.success)
  ts = k.interact(I.Slice, "Bread", expect_ok=True)
  assert np.float32(ts.reward) == SUCCESS_REWARD == 1.0
  assert bool(ts.success) and bool(ts.terminated) and not bool(ts.truncated)
  assert bool(ts.done) and bool(k.state.success)
  assert int(k.state.step_count) == 6


_MS5 = dict(max_steps=5, pixels=False)


def test_truncated_at_max_steps():
  env, params = grid.make("make_coffee", **_MS5)
  assert env.config.max_steps == 5 and not env.config.pixels
  f = fns(env.config)
  state, ts = f.reset(jax.random.key(0), params)
  for t in range(1, 6):
    state, ts = f.step(state, Nav.RotateRight, params)
    assert int(state.step_count) == t
    assert bool(ts.truncated) == (t == 5), t
    assert not bool(ts.terminated)
    assert np.float32(ts.reward) == STEP_PENALTY
  assert bool(ts.done)


def test_success_on_last_step_is_terminated_not_truncated():
  env, params = grid.make("slice_bread_nt", **_MS5)
  k = Kitchen("slice_bread_nt", env.config)
  ts = k.interact(I.Pickup, "Knife", expect_ok=True)
  for _ in range(3):
    ts = k.act(Nav.RotateRight)
    assert not bool(ts.truncated)
  ts = k.interact(I.Slice, "Bread", expect_ok=True)
  assert int(k.state.step_count) == 5
  assert bool(ts.terminated) and not bool(ts.truncated)
  assert np.float32(ts.reward) == SUCCESS_REWARD


# ------------------------------------------------------------------------------ errors
def test_unknown_task_lists_valid_names():
  with pytest.raises(ValueError) as err:
    grid.make("make_tea")
  msg = str(err.value)
  assert "make_tea" in msg
  for name in tasks.TASK_NAMES:
    assert name in msg
  with pytest.raises(ValueError):
    generator.make_params("make_tea", PIXEL_CONFIG)


def test_unknown_preset_or_field():
  with pytest.raises(ValueError, match="cpu") as err:
    grid.make("make_coffee", preset="gpu")
  assert "paper" in str(err.value)
  with pytest.raises(ValueError, match="not_a_field"):
    grid.make("make_coffee", not_a_field=3)
  with pytest.raises(ValueError, match="max_visibles"):
    get_preset("cpu", max_visibles=4)
  with pytest.raises(ValueError):
    EnvConfig().replace(patchsize=4)


def test_action_ids_encode_and_decode():
  """Every flat interaction id decodes to the (slot, interaction) it was built from, the
  ids tile [NUM_NAV, num_actions) without gaps, and the decoding is the same on Python
  ints and traced arrays (the env, the trainer and the analysis all share it)."""
  ids = [O.interaction_action(slot, inter)
         for slot in range(N_MAX) for inter in range(O.NUM_INTERACTIONS)]
  assert ids == list(range(O.NUM_NAV, PIXEL_CONFIG.num_actions))
  for a in ids:
    slot, inter = O.decode_interaction(a)
    assert O.interaction_action(slot, inter) == a
    assert 0 <= slot < N_MAX and 0 <= inter < O.NUM_INTERACTIONS
  slots, inters = jax.jit(O.decode_interaction)(jnp.asarray(ids))
  np.testing.assert_array_equal(slots, np.repeat(np.arange(N_MAX), O.NUM_INTERACTIONS))
  np.testing.assert_array_equal(inters, np.tile(np.arange(O.NUM_INTERACTIONS), N_MAX))
  assert O.decode_interaction(int(Nav.LookDown))[0] < 0  # navigation ids are not slots


# ---------------------------------------------------------------------- symbolic path
def test_symbolic_path_matches_pixels():
  script = [("nav", Nav.RotateLeft), ("do", I.Pickup, "Mug"), ("nav", Nav.MoveBack),
            ("nav", Nav.LookDown), ("do", I.Open, "Fridge"), ("do", I.Put, "CoffeeMachine"),
            ("nav", Nav.RotateRight), ("do", I.ToggleOn, "CoffeeMachine")]
  pix = Kitchen("make_coffee", PIXEL_CONFIG, seed=5)
  sym = Kitchen("make_coffee", SYM_CONFIG, seed=5)
  assert sym.ts.observation.ego is None and sym.ts.observation.patches is None
  assert sym.params.assets is None

  def same(a, b):
    for field in ("patch_mask", "gt_features", "object_index", "loc"):
      np.testing.assert_array_equal(getattr(a.ts.observation, field),
                                    getattr(b.ts.observation, field), err_msg=field)
    np.testing.assert_array_equal(a.ts.final_observation.object_index,
                                  b.ts.final_observation.object_index)
    for field in ("reward", "terminated", "truncated", "success", "action_ok"):
      assert np.asarray(getattr(a.ts, field)) == np.asarray(getattr(b.ts, field)), field
    chex.assert_trees_all_equal(a.state, b.state)

  same(pix, sym)
  for step in script:
    if step[0] == "nav":
      pix.act(step[1])
      sym.act(step[1])
    else:
      pix.interact(step[1], step[2], expect_ok=True)
      sym.interact(step[1], step[2], expect_ok=True)
    assert sym.ts.observation.ego is None and sym.ts.observation.patches is None
    same(pix, sym)
  assert bool(sym.ts.success) and bool(pix.ts.success)


# ------------------------------------------------------------------------ auto-reset
@functools.lru_cache(maxsize=None)
def _auto_step(config):
  w = grid.AutoResetWrapper(grid.GridKitchen(config))
  assert w.config is config and w.num_actions == config.num_actions
  return jax.jit(w.step)


def test_auto_reset_on_success(pixel_fns):
  k = Kitchen("slice_bread_nt")
  bread = k.idx("Bread")
  k.interact(I.Pickup, "Knife", expect_ok=True)
  k.teleport("Bread")
  step = _auto_step(PIXEL_CONFIG)
  # A non-final step: nothing is reset and both observations agree.
  key = jax.random.key(42)
  s1, ts1 = step(key, k.state, jnp.int32(Nav.LookUp), k.params)
  assert not bool(ts1.done) and int(s1.step_count) == int(k.state.step_count) + 1
  chex.assert_trees_all_equal(ts1.observation, ts1.final_observation)
  # The final step.
  action = interaction_action(slot_of(k.state, bread), I.Slice)
  key = jax.random.key(43)
  state, ts = step(key, k.state, jnp.int32(action), k.params)
  assert bool(ts.terminated) and bool(ts.success) and bool(ts.done)
  assert np.float32(ts.reward) == SUCCESS_REWARD
  # final_observation is the true last observation: the slices are shown, not the loaf.
  final = ts.final_observation
  fidx = np.asarray(final.object_index)
  slices = np.nonzero(np.asarray(params_for("slice_bread_nt").init_objects.slice_of) == bread)[0]
  assert bread not in fidx
  assert set(slices) & set(fidx.tolist())
  gt = np.asarray(final.gt_features)
  sliced_slots = np.isin(fidx, slices)
  np.testing.assert_array_equal(gt[sliced_slots, 10], 1.0)   # feature 11: sliced
  held_slot = fidx == int(k.state.held)
  assert held_slot.sum() == 1
  np.testing.assert_array_equal(gt[held_slot, 12], 1.0)      # the knife is still held
  # The true last observation equals a plain step's.
  _, plain = pixel_fns.step(k.state, action, k.params)
  chex.assert_trees_all_equal(final, plain.observation)
  # observation / state come from a fresh episode, reset with the second half of the key.
  _, k_reset = jax.random.split(key)
  fresh_state, fresh = pixel_fns.reset(k_reset, k.params)
  chex.assert_trees_all_equal(ts.observation, fresh.observation)
  chex.assert_trees_all_equal(state, fresh_state)
  assert int(state.step_count) == 0 and int(state.held) == -1
  assert not bool(state.success)
  chex.assert_trees_all_equal(state.objects, k.params.init_objects)
  assert bread in np.asarray(state.objects.alive).nonzero()[0]
  assert not np.array_equal(np.asarray(ts.observation.object_index), fidx)


def test_auto_reset_on_truncation():
  env, params = grid.make("make_coffee", **_MS5)
  f = fns(env.config)
  step = _auto_step(env.config)
  state, ts = f.reset(jax.random.key(1), params)
  for t in range(1, 6):
    key = jax.random.key(100 + t)
    state, ts = step(key, state, jnp.int32(Nav.RotateRight), params)
    if t < 5:
      assert int(state.step_count) == t and not bool(ts.done)
      assert int(state.yaw) == t % 4
  assert bool(ts.truncated) and not bool(ts.terminated)
  assert int(state.step_count) == 0 and int(state.yaw) == 0
  # Final observation: after 5 right turns the agent faces East (yaw 90 degrees).
  assert float(ts.final_observation.loc[4]) == 90.0
  assert float(ts.observation.loc[4]) == 0.0
  _, fresh = f.reset(jax.random.split(key)[1], params)
  chex.assert_trees_all_equal(ts.observation, fresh.observation)


def test_reset_cache_equals_rendered_reset(pixel_fns):
  """The cached first observation is exactly what rendering the reset state gives."""
  params = params_for("cook_potato")
  uncached = params.replace(reset_cache=None)
  keys = jax.random.split(jax.random.key(7), 16)
  reset = jax.jit(jax.vmap(functools.partial(core.reset, PIXEL_CONFIG), in_axes=(0, None)))
  cached_out = reset(keys, params)
  rendered_out = reset(keys, uncached)
  chex.assert_trees_all_equal(cached_out, rendered_out)
  # And the cache really is used: corrupting it changes the observation.
  cache = params.reset_cache
  broken = params.replace(reset_cache=cache.replace(observation=cache.observation.replace(
      patch_mask=jnp.zeros_like(cache.observation.patch_mask))))
  assert not bool(jnp.any(reset(keys, broken)[1].observation.patch_mask))


def test_optimistic_auto_reset():
  from roma_jax.env.wrappers import OptimisticAutoResetWrapper
  env, params = grid.make("make_coffee", **_MS5)
  num_envs = 8
  opt = OptimisticAutoResetWrapper(env, num_envs=num_envs, reset_ratio=4)
  keys = jax.random.split(jax.random.key(3), num_envs)
  states, ts = jax.jit(opt.reset)(keys, params)
  step = jax.jit(opt.step)
  actions = jnp.full((num_envs,), int(Nav.RotateRight), jnp.int32)
  for t in range(5):
    keys = jax.vmap(lambda k: jax.random.split(k)[0])(keys)
    states, ts = step(keys, states, actions, params)
  # All 8 truncate together at step 5; they restart from the 2 fresh resets.
  assert bool(jnp.all(ts.truncated))
  assert bool(jnp.all(states.step_count == 0)) and bool(jnp.all(states.yaw == 0))
  assert bool(jnp.all(ts.final_observation.loc[:, 4] == 90.0))
  starts = {tuple(c) for c in np.asarray(states.agent_cell)}
  assert 1 <= len(starts) <= 2
  with pytest.raises(ValueError, match="divisible"):
    OptimisticAutoResetWrapper(env, num_envs=6, reset_ratio=4)


def _walk_to_sink(table, names, index):
  """Walking distance (layout cells) from the floor beside object `index` to the floor
  beside the sink basin."""
  dist = kitchen.path_distances()
  def floors(i):
    r, c = (int(v) for v in np.floor(table["base_pos"][i, [1, 0]] / kitchen.LAYOUT_CELL_SIZE))
    return [(r + dr) * kitchen.W + c + dc for dr, dc in kitchen.DIRS
            if 0 <= r + dr < kitchen.H and 0 <= c + dc < kitchen.W
            and kitchen.WALKABLE[r + dr, c + dc]]
  return min(dist[a, b] for a in floors(index) for b in floors(names["SinkBasin"]))


def test_fill_cup_far_is_fill_cup_with_the_cup_in_the_far_corner():
  """fill_cup's cup starts on the dining table; fill_cup_far keeps the first layout (the
  cup in the south-west corner): the same objects and plan, only the cup moved."""
  size = kitchen.LAYOUT_CELL_SIZE
  near, near_movable, names = generator.build_object_table(tasks.get_task("fill_cup"), 40, size)
  far, far_movable, far_names = generator.build_object_table(tasks.get_task("fill_cup_far"), 40,
                                                         size)
  assert names == far_names
  assert tasks.get_task("fill_cup").plan == tasks.get_task("fill_cup_far").plan
  np.testing.assert_array_equal(near_movable, far_movable)
  cup = names["Cup"]
  others = np.arange(40) != cup
  for key in near:
    np.testing.assert_array_equal(near[key][others], far[key][others], err_msg=key)
  assert near["parent"][cup] == names["DiningTable"]
  assert far["parent"][cup] == -1
  np.testing.assert_allclose(far["base_pos"][cup, :2] // size, (1, 10))   # (x, y): col 1, row 10
  assert _walk_to_sink(near, names, cup) == 5
  assert _walk_to_sink(far, names, cup) == 15
  # Same success predicate: a cup full of water finishes both.
  start = grid.ObjectTable(**{k: jnp.asarray(v) for k, v in near.items()})
  filled = start.replace(liquid=start.liquid.at[cup].set(O.LIQUID_WATER))
  for name in ("fill_cup", "fill_cup_far"):
    task_id = tasks.TASK_NAMES.index(name)
    assert not bool(tasks.task_success(task_id, start))
    assert bool(tasks.task_success(task_id, filled))


def test_place_item_gives_a_variant_of_the_registered_task():
  """A placement variant moves one item and nothing else, keeps its task's predicate and
  id, and leaves the registered task as it was: fill_cup with its cup moved to the far
  corner has fill_cup_far's objects."""
  variant = tasks.place_item("fill_cup", "Cup", (10, 1))
  assert variant.name == "fill_cup"
  assert variant.items == tasks.get_task("fill_cup_far").items
  assert tasks.get_task("fill_cup").items != variant.items   # the registry is untouched
  moved, far = generator.make_params(variant, SYM_CONFIG), params_for("fill_cup_far", SYM_CONFIG)
  assert int(moved.task_id) == tasks.TASK_NAMES.index("fill_cup")
  assert_trees_match(moved.init_objects, far.init_objects)
  # A spec of a registered task gives that task's params.
  assert_trees_match(generator.make_params(tasks.get_task("fill_cup"), SYM_CONFIG).init_objects,
                     params_for("fill_cup", SYM_CONFIG).init_objects)


def test_place_item_and_make_params_reject_bad_input():
  with pytest.raises(ValueError, match="no item 'Mug'.*Bread, Egg, Cup"):
    tasks.place_item("fill_cup", "Mug", (10, 1))
  with pytest.raises(ValueError, match="Tomato starts there"):
    tasks.place_item("fill_cup", "Cup", (5, 0))   # the tomato's cell
  with pytest.raises(ValueError, match="make_tea.*valid tasks: make_coffee"):
    tasks.place_item("make_tea", "Cup", (10, 1))
  renamed = dataclasses.replace(tasks.get_task("fill_cup"), name="fill_mug")
  with pytest.raises(ValueError, match="fill_mug.*valid tasks"):   # no predicate of its own
    generator.make_params(renamed, SYM_CONFIG)
  with pytest.raises(TypeError, match="task name or a TaskSpec, got int"):
    generator.make_params(3, SYM_CONFIG)


@pytest.mark.parametrize("cell_size", [0.25, 0.4])
def test_layout_scales_with_the_cell_size(cell_size):
  """Every object keeps its cell whatever the cell size, and every object but the slice
  slots (placed a slice's own size, <= 3 cm, from their source) is the 0.5 m layout
  scaled in x and y, heights unchanged."""
  ref_size = kitchen.LAYOUT_CELL_SIZE
  k = cell_size / ref_size
  for name in tasks.TASK_NAMES:
    spec = tasks.get_task(name)
    ref, _, _ = generator.build_object_table(spec, 40, ref_size)
    got, _, _ = generator.build_object_table(spec, 40, cell_size)
    loose = ref["parent"] == -1
    whole = ~ref["sliced"]
    np.testing.assert_allclose(got["base_pos"][loose & whole, :2],
                               ref["base_pos"][loose & whole, :2] * k, atol=1e-6, err_msg=name)
    np.testing.assert_allclose(got["offset"][whole], ref["offset"][whole] * k, atol=1e-6,
                               err_msg=name)
    np.testing.assert_array_equal(got["base_pos"][:, 2], ref["base_pos"][:, 2])
    cells = lambda t, cs: np.floor(t["base_pos"][loose, :2] / cs).astype(int)
    np.testing.assert_array_equal(cells(got, cell_size), cells(ref, ref_size), err_msg=name)


# ------------------------------------------------- positions inside receptacles (issue 66)
def _table_positions(config, table):
  o = ObjectTable(**{k: jnp.asarray(v) for k, v in table.items()})
  return np.asarray(core.world_positions(config, o, jnp.array([5, 5]), jnp.int32(0))[0])


def test_toast_breads_slices_are_spread_but_close():
  table, _, names = generator.build_object_table(tasks.get_task("toast_bread"),
                                                 SYM_CONFIG.num_objects, SYM_CONFIG.cell_size)
  pos = _table_positions(SYM_CONFIG, table)
  mine = table["slice_of"] == names["Bread"]
  assert mine.sum() == 5 and table["alive"][mine].all()   # D.2: BreadSliced 5
  p = pos[mine]
  gaps = np.linalg.norm(p[:, None, :2] - p[None, :, :2], axis=-1)[np.triu_indices(5, 1)]
  assert gaps.min() > 0.01, gaps   # no two slices at one point
  assert np.linalg.norm(p[:, :2] - pos[names["Bread"], :2], axis=1).max() < 0.05


def _top(parent):
  top = np.arange(parent.size)
  for _ in range(4):
    top = np.where(parent[top] >= 0, parent[top], top)
  return top


@pytest.mark.parametrize("randomize", [False, True])
def test_every_object_sits_in_its_fixtures_cell(randomize):
  """Fixed layouts and randomised ones: what starts in a receptacle (dead slice slots
  included) lies in the cell of the fixture at the bottom of its chain."""
  names = tasks.TASK_NAMES if not randomize else ("toast_bread", "make_salad", "cook_potato")
  for name in names:
    params = params_for(name, SYM_CONFIG, randomize)
    for seed in range(3 if randomize else 1):
      o = jax.device_get(core.reset(SYM_CONFIG, jax.random.key(seed), params)[0].objects)
      pos = np.asarray(core.world_positions(SYM_CONFIG, o, jnp.array([5, 5]), 0)[0])
      parent = np.asarray(o.parent)
      real = np.asarray(o.alive) | (np.asarray(o.slice_of) >= 0)
      cell = np.floor(pos[:, :2] / SYM_CONFIG.cell_size)
      bad = real & (parent >= 0) & np.any(cell != cell[_top(parent)], axis=1)
      assert not bad.any(), (name, seed, np.nonzero(bad)[0])


@pytest.mark.parametrize("cell_size", [0.25, 0.4])
def test_any_nesting_stays_in_the_fixtures_cell(cell_size):
  """Offsets add up along a chain (fixture -> plate/pot -> food); the worst chain any
  Put can build, per axis, stays within half a cell of the fixture's cell centre."""
  half = cell_size / 2
  for name in tasks.TASK_NAMES:
    t, _, _ = generator.build_object_table(tasks.get_task(name), 40, cell_size)
    real = t["alive"] | (t["slice_of"] >= 0)
    typ, off = t["obj_type"], np.abs(t["offset"])
    widest = lambda accepts: np.max(off[real & accepts[typ]], axis=0, initial=0.0)
    for f in np.nonzero(real & (t["parent"] == -1) & O.RECEPTACLE_MASK[typ])[0]:
      centre = (np.floor(t["base_pos"][f, :2] / cell_size) + 0.5) * cell_size
      reach = np.abs(t["base_pos"][f, :2] - centre) + widest(O.ACCEPTS[typ[f]])
      for c in np.nonzero(real & O.ACCEPTS[typ[f]][typ] & O.RECEPTACLE_MASK[typ])[0]:
        reach = np.maximum(reach, np.abs(t["base_pos"][f, :2] - centre) + off[c]
                           + widest(O.ACCEPTS[typ[c]]))
      assert (reach < half).all(), (name, O.ObjType(typ[f]).name, reach, half)


def _d2(*singles, **counts):
  return {**{n: 1 for n in singles}, **counts}


# Paper App. D.2's "Interactable Object Types" per task (docs/environment.md, "D.2 counts").
_BASE = ("DiningTable", "Microwave", "CoffeeMachine", "Fridge", "Egg", "Cup", "Pot", "Knife")
D2_COUNTS = {
    "make_coffee": _d2(*_BASE, "Plate", "Bread", "Pan", "Tomato", "Mug"),
    "clean_bowl": _d2(*_BASE, "Sink", "Bread", "SinkBasin", "Tomato", "DishSponge", "Bowl",
                      CounterTop=3, Faucet=2),
    "tomato_in_garbage": _d2(*_BASE, "Plate", "Bread", "GarbageCan", "Pan", "Tomato"),
    "lettuce_in_fridge": _d2(*_BASE, "Plate", "Bread", "Pan", "Tomato", "Lettuce"),
    "slice_bread": _d2(*_BASE, "Plate", "Bread", "Pan", "Tomato", CounterTop=3),
    "slice_lettuce_tomato": _d2(*_BASE, "Plate", "Bread", "Spatula", "Pan", "Tomato", "Lettuce",
                                CounterTop=3),
    "slice_lettuce_apple_potato": _d2(*_BASE, "Plate", "Bread", "Potato", "Pan", "Tomato",
                                      "Lettuce", "Apple", CounterTop=3),
    "cook_potato": _d2(*_BASE, "Plate", "Bread", "Potato", "Pan", "Tomato", StoveBurner=4,
                       StoveKnob=4),
    "fill_cup": _d2(*_BASE, "Sink", "Bread", "SinkBasin", "Pan", "Tomato", CounterTop=3,
                    Faucet=2),
    "toast_bread": _d2(*_BASE, "Pan", "Tomato", "Toaster", BreadSliced=5, CounterTop=3, Bread=2),
    "apple_on_plate_table": _d2(*_BASE, "Plate", "Bread", "Spatula", "Pan", "Apple",
                                CounterTop=3),
    "make_salad": _d2(*_BASE, "Plate", "Spatula", "Pan", "Tomato", "Lettuce", TomatoSliced=7,
                      LettuceSliced=7, CounterTop=3, Bread=2),
}
# Where ours differs, and why (docs/environment.md): 7 + 7 slices need 38 table rows.
D2_DIFFERENCES = {"make_salad": {"TomatoSliced": 3, "LettuceSliced": 3}}


@pytest.mark.parametrize("name", tasks.TASK_NAMES)
def test_object_counts_are_d2s(name):
  """Objects at start, a sliced source counted as D.2 counts it (make_salad lists Tomato 1
  beside TomatoSliced 7): D.2's counts but for the differences recorded."""
  base = next(b for b in D2_COUNTS if name == b or name.startswith(b + "_"))
  t, _, _ = generator.build_object_table(tasks.get_task(name), SYM_CONFIG.num_objects,
                                         SYM_CONFIG.cell_size)
  sources = set(t["slice_of"][t["alive"] & (t["slice_of"] >= 0)].tolist())
  got = {}
  for i, typ in enumerate(t["obj_type"]):
    if t["alive"][i] or i in sources:
      got[O.ObjType(typ).name] = got.get(O.ObjType(typ).name, 0) + 1
  assert got == D2_COUNTS[base] | D2_DIFFERENCES.get(base, {})
