"""The scripted oracle solves every task, from many spawns and randomised layouts; and
randomize=True really moves the objects."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import STEP_PENALTY, SUCCESS_REWARD, SYM_CONFIG, fns, params_for
from roma_jax.env import core
from roma_jax.env import oracle
from roma_jax.env import tasks

MAX_STEPS = 200
FIXED_SEEDS = 8
RANDOM_SEEDS = 3


def _run_oracle(key, params):
  """One oracle episode (no auto-reset), stopped when done or after MAX_STEPS."""
  state, _ = core.reset(SYM_CONFIG, key, params)
  init = dict(t=jnp.int32(0), state=state, ostate=oracle.oracle_init(), done=jnp.bool_(False),
              ret=jnp.float32(0.0), last_reward=jnp.float32(0.0), terminated=jnp.bool_(False),
              truncated=jnp.bool_(False), success=jnp.bool_(False),
              early_success=jnp.bool_(False), bad_reward=jnp.bool_(False))

  def cond(c):
    return (c["t"] < MAX_STEPS) & ~c["done"]

  def body(c):
    action, ostate = oracle.oracle_action(SYM_CONFIG, params, c["state"], c["ostate"])
    state, ts = core.step(SYM_CONFIG, key, c["state"], action, params)
    bad = jnp.where(ts.success, ts.reward != SUCCESS_REWARD, ts.reward != STEP_PENALTY)
    return dict(t=c["t"] + 1, state=state, ostate=ostate, done=ts.done,
                ret=c["ret"] + ts.reward, last_reward=ts.reward, terminated=ts.terminated,
                truncated=ts.truncated, success=ts.success,
                early_success=c["early_success"] | (ts.success & ~ts.done),
                bad_reward=c["bad_reward"] | bad)

  out = jax.lax.while_loop(cond, body, init)
  out["step_count"] = out.pop("state").step_count
  out.pop("ostate")
  return out


_run_batch = jax.jit(jax.vmap(_run_oracle))


@pytest.fixture(scope="module")
def oracle_results():
  """All tasks x (fixed layouts x FIXED_SEEDS + randomised layouts x RANDOM_SEEDS),
  one vmapped batch: every task shares shapes, so this compiles once."""
  rows, ps = [], []
  for name in tasks.TASK_NAMES:
    for randomize, seeds in ((False, FIXED_SEEDS), (True, RANDOM_SEEDS)):
      p = params_for(name, SYM_CONFIG, randomize)
      for s in range(seeds):
        rows.append((name, randomize, s))
        ps.append(p)
  params = jax.tree.map(lambda *x: jnp.stack(x), *ps)
  keys = jax.vmap(jax.random.key)(jnp.arange(len(rows)) + 1000)
  out = jax.device_get(_run_batch(keys, params))
  return rows, out


def _failures(rows, bad):
  return [rows[i] for i in np.nonzero(bad)[0]]


def test_oracle_solves_every_task(oracle_results):
  rows, out = oracle_results
  assert {r[0] for r in rows} == set(tasks.TASK_NAMES)
  assert any(r[0].endswith("_nt") for r in rows)
  assert len(rows) == len(tasks.TASK_NAMES) * (FIXED_SEEDS + RANDOM_SEEDS)
  assert not _failures(rows, ~out["success"]), "oracle did not succeed"
  assert not _failures(rows, ~out["terminated"])
  assert not _failures(rows, out["truncated"])
  assert not _failures(rows, out["early_success"])
  assert not _failures(rows, out["bad_reward"]), "reward neither -0.04 nor 1.0"
  np.testing.assert_array_equal(out["last_reward"], np.float32(1.0))
  steps = out["step_count"]
  assert (steps == out["t"]).all()
  assert (steps >= 2).all() and (steps < MAX_STEPS).all()
  np.testing.assert_allclose(out["ret"], 1.0 - 0.04 * (steps - 1), atol=1e-4)


def test_oracle_episode_lengths_vary_with_spawn(oracle_results):
  rows, out = oracle_results
  by_task = {}
  for (name, randomize, _), n in zip(rows, out["step_count"]):
    if not randomize:
      by_task.setdefault(name, set()).add(int(n))
  # The spawn is random, so walking distances differ between seeds of a task.
  assert sum(len(v) > 1 for v in by_task.values()) >= len(by_task) - 2, by_task


def _reset_objects(params, seeds):
  f = fns(SYM_CONFIG)
  return [jax.device_get(f.reset(jax.random.key(s), params)[0].objects) for s in seeds]


def test_fixed_layout_does_not_change_between_seeds():
  for name in ("make_coffee", "make_salad"):
    params = params_for(name, SYM_CONFIG, False)
    init = jax.device_get(params.init_objects)
    for o in _reset_objects(params, range(4)):
      for field in ("base_pos", "parent", "facing", "surface", "alive"):
        np.testing.assert_array_equal(getattr(o, field), getattr(init, field), err_msg=field)


@pytest.mark.parametrize("name", ["make_coffee", "make_salad", "toast_bread"])
def test_randomize_changes_placements(name):
  params = params_for(name, SYM_CONFIG, True)
  movable = np.asarray(params.movable)
  assert movable.sum() >= 2
  spots = np.asarray(params.spot_pos)
  objs = _reset_objects(params, range(4))
  placements = []
  for o in objs:
    base = np.asarray(o.base_pos)[movable]
    # Each movable object sits on a surface spot (plus its offset), all spots distinct.
    off = np.concatenate([np.asarray(o.offset)[movable], np.zeros((movable.sum(), 1))], 1)
    d = np.linalg.norm((base - off)[:, None, :] - spots[None], axis=-1)
    spot = d.argmin(1)
    assert (d.min(1) < 1e-4).all()
    assert len(set(spot.tolist())) == movable.sum(), "two objects on one spot"
    np.testing.assert_array_equal(np.asarray(o.parent)[movable],
                                  np.asarray(params.spot_parent)[spot])
    # Slices travel with their source.
    src = np.asarray(o.slice_of)
    sl = (src >= 0) & movable[np.maximum(src, 0)]
    np.testing.assert_array_equal(np.asarray(o.parent)[sl], np.asarray(o.parent)[src[sl]])
    placements.append(tuple(spot.tolist()))
  assert len(set(placements)) == len(placements), f"seeds gave equal layouts: {placements}"
  # And not the task's fixed layout either.
  fixed = np.asarray(params.init_objects.base_pos)[movable]
  assert sum(not np.allclose(np.asarray(o.base_pos)[movable], fixed) for o in objs) >= 3


def test_reach_cells_agree_with_the_oracles_poses():
  """oracle.reach_cells (docs/environment.md, "Reach"): every pose the oracle finds for an
  object is on a reach cell, and cook_potato can be solved from a cell without a step."""
  from roma_jax.env import generator, kitchen
  params = params_for("cook_potato", SYM_CONFIG, False)
  state, _ = core.reset(SYM_CONFIG, jax.random.key(0), params)
  names = generator.object_names("cook_potato", SYM_CONFIG.num_objects)
  reach = jax.jit(lambda t: oracle.reach_cells(SYM_CONFIG, params, state, t))
  poses = jax.jit(lambda t: oracle.interaction_poses(SYM_CONFIG, params, state, t))
  every = np.array(params.walkable).reshape(-1)
  for name in ("Potato", "Pot", "StoveKnob0"):
    cells = np.asarray(reach(names[name]))
    p = jax.device_get(poses(names[name]))
    flat = p["cell"][:, 0] * kitchen.W + p["cell"][:, 1]
    assert p["ok"].any() and cells[flat[p["ok"]]].all(), name
    every &= cells
  assert every.any()
