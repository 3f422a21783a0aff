"""The varied appearance (roma_jax.env.appearance): per-step, per-episode and per-type
variation, states that show, the legacy appearance untouched by keys, and the
next-step wrapper's one-render path equal to its two-branch definition."""
from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import Kitchen, first_of, fns, params_for, slot_of
from roma_jax.env import appearance
from roma_jax.env import core
from roma_jax.env import environment
from roma_jax.env import objects as O
from roma_jax.env.objects import ObjType as T
from roma_jax.env.types import EnvConfig, get_preset
from roma_jax.env.wrappers import NextStepAutoReset, _select

VARIED = get_preset("varied")
P = VARIED.patch_size


@pytest.fixture(scope="module")
def kitchen():
  k = Kitchen("toast_bread", config=VARIED)
  k.teleport("Toaster")
  return k


_observe = jax.jit(core.observe, static_argnums=0)


def _obs(k, state=None, key=0):
  return _observe(VARIED, k.params, k.state if state is None else state, jax.random.key(key))[0]


def test_unknown_appearance_is_one_line_error():
  with pytest.raises(ValueError, match="valid appearances: legacy, varied"):
    EnvConfig(appearance="shiny")


def test_patches_shape_and_empty_slots(kitchen):
  obs = _obs(kitchen)
  chex.assert_shape(obs.patches, (VARIED.max_visible, P, P, 1))
  assert obs.patches.dtype == jnp.uint8
  mask = np.asarray(obs.patch_mask)
  assert mask.sum() >= 2
  assert not np.asarray(obs.patches)[~mask].any()
  assert all(np.asarray(obs.patches)[mask].reshape(mask.sum(), -1).std(axis=1) > 1)


def test_same_key_same_patches_other_key_other_crop(kitchen):
  a, b, c = _obs(kitchen, key=0), _obs(kitchen, key=0), _obs(kitchen, key=1)
  np.testing.assert_array_equal(a.patches, b.patches)
  mask = np.asarray(a.patch_mask)
  differ = [not np.array_equal(a.patches[i], c.patches[i]) for i in np.flatnonzero(mask)]
  assert all(differ), "every visible patch changes with the step's key (box, clutter)"
  # The key varies the crops only: the same objects are seen.
  np.testing.assert_array_equal(a.object_index, c.object_index)


def test_legacy_ignores_the_key():
  k = Kitchen("toast_bread")
  k.teleport("Toaster")
  a = _observe(k.config, k.params, k.state, jax.random.key(0))[0]
  b = _observe(k.config, k.params, k.state, jax.random.key(1))[0]
  np.testing.assert_array_equal(a.patches, b.patches)
  np.testing.assert_array_equal(a.ego, b.ego)


def test_look_is_per_episode_and_shared_by_all_types():
  look, light = jax.jit(jax.vmap(lambda k: appearance.draw_look(k, 32)))(
      jax.random.split(jax.random.key(3), 400))
  shade = np.asarray(look[..., 0])
  # Each object's shade differs between episodes and spans the one range every type uses.
  assert np.all(shade.std(axis=0) > 30)
  lo, hi = appearance.SHADE_RANGE
  assert shade.min() >= lo and shade.max() <= hi
  assert np.all(shade.min(axis=0) < lo + 20) and np.all(shade.max(axis=0) > hi - 20)
  gain = np.asarray(light[:, 0])
  assert gain.min() >= appearance.GAIN_RANGE[0] and gain.max() <= appearance.GAIN_RANGE[1]
  assert gain.std() > 0.1


def test_any_two_types_differ_in_two_cues_or_more():
  styles = np.round(appearance.STYLES, 4)                 # [types, 6 cues]
  assert styles.shape == (O.NUM_TYPES, 6)
  differ = (styles[:, None] != styles[None]).sum(-1)
  np.fill_diagonal(differ, 99)
  assert differ.min() >= 2
  # No texture angle is the mirror image of another type's (the back view mirrors x).
  angles = set(np.round(np.rad2deg(appearance.STYLES[:, 3])).astype(int))
  assert not any((180 - a) % 180 in angles for a in angles if a % 90)


def test_sin_approximation():
  t = np.linspace(-30, 30, 20001, dtype=np.float32)
  np.testing.assert_allclose(np.asarray(appearance._sin(t)), np.sin(t), atol=2e-3)


def test_states_change_the_patch_under_the_same_key(kitchen):
  piece = first_of(T.BreadSliced)(kitchen)
  kitchen.teleport(piece)
  o = kitchen.state.objects
  base = _obs(kitchen)
  slot = slot_of(kitchen.state, piece)
  for field, value in (("cooked", True), ("dirty", True), ("is_on", True)):
    changed = kitchen.state.replace(
        objects=o.replace(**{field: getattr(o, field).at[piece].set(value)}))
    after = _obs(kitchen, changed)
    np.testing.assert_array_equal(np.asarray(after.object_index), np.asarray(base.object_index))
    if field != "is_on":   # a bread slice has no light; cooked and dirty must show
      assert not np.array_equal(after.patches[slot], base.patches[slot]), field


def test_patches_vary_between_episodes_for_the_same_pose():
  env, params = environment.make("toast_bread", preset="varied")
  reset = jax.jit(env.reset)
  s0, t0 = reset(jax.random.key(0), params)
  s1, _ = reset(jax.random.key(1), params)
  s1 = s1.replace(agent_cell=s0.agent_cell)
  obs0 = _observe(env.config, params, s0, jax.random.key(5))[0]
  obs1 = _observe(env.config, params, s1, jax.random.key(5))[0]
  np.testing.assert_array_equal(obs0.object_index, obs1.object_index)
  mask = np.asarray(obs0.patch_mask)
  assert not np.array_equal(np.asarray(obs0.patches)[mask], np.asarray(obs1.patches)[mask])
  assert not np.array_equal(obs0.ego, obs1.ego)


@pytest.mark.parametrize("make_key", [jax.random.key, jax.random.PRNGKey])
def test_next_step_one_render_equals_two_branches(make_key):
  env, params = environment.make("toast_bread", preset="varied")
  wrapped = NextStepAutoReset(env)

  def two_branches(key, state, action):
    k_step, k_reset = jax.random.split(key)
    stepped = env.step(k_step, state.env_state, action, params)
    first = env.reset(k_reset, params)
    return _select(jnp.asarray(state.needs_reset, bool), first, stepped)

  one = jax.jit(lambda k, s, a: wrapped.step(k, s, a, params))
  two = jax.jit(two_branches)
  state, _ = wrapped.reset(make_key(0), params)
  key = make_key(1)
  resets = 0
  for t in range(12):
    key, k_a, k_s = jax.random.split(key, 3)
    action = jax.random.randint(k_a, (), 0, env.num_actions if t % 2 else O.NUM_NAV)
    if t in (3, 8):
      state = state.replace(needs_reset=jnp.bool_(True))
    new, ts, is_reset = one(k_s, state, action)
    ref_state, ref_ts = two(k_s, state, action)
    resets += int(is_reset)
    for x, y in zip(jax.tree.leaves((new.env_state, ts)), jax.tree.leaves((ref_state, ref_ts))):
      np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    state = new
  assert resets == 2


def test_oracle_solves_a_task_in_the_varied_appearance():
  """The appearance changes pixels only: the scripted oracle still completes the task."""
  for task in ("cook_potato", "fill_cup"):
    _, _, _, tss, was_done = fns(VARIED).oracle_rollout(jax.random.key(0),
                                                        params_for(task, VARIED), 60)
    assert bool(np.any(np.asarray(tss.success) & ~np.asarray(was_done))), task
