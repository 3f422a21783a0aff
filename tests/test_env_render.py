"""Rendering: patches depend on viewpoint, state and contents; rendering is
deterministic; the bird's-eye picture and the paper-sized preset."""
from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np

import roma_jax.env as grid
from conftest import Kitchen, PIXEL_CONFIG, fns, first_of, params_for, slot_of
from roma_jax.env import kitchen
from roma_jax.env import objects as O
from roma_jax.env import render
from roma_jax.env.objects import Interaction as I
from roma_jax.env.objects import ObjType as T
from roma_jax.env.types import PITCHES

P = PIXEL_CONFIG.patch_size


def _pose(k: Kitchen, cell, yaw, pitch=PITCHES.index(0)):
  """Observation of `k`'s state from another pose (a direct state edit)."""
  s = k.state.replace(agent_cell=jnp.asarray(cell, jnp.int32), yaw=jnp.int32(yaw),
                      pitch=jnp.int32(pitch))
  return k.f.observe(s, k.params)


def _patch(state, obs, idx):
  return np.asarray(obs.patches[slot_of(state, idx)])


def test_viewpoint_changes_the_patch():
  k = Kitchen("make_coffee")
  fridge = k.idx("Fridge")
  assert kitchen.cell_char(0, 1) == "F"
  assert PIXEL_CONFIG.cell_size == 0.25   # the poses below are chosen for 0.25 m cells
  near = _patch(*_pose(k, (3, 1), 0), fridge)        # in front, ~0.9 m
  near_down = _patch(*_pose(k, (3, 1), 0, PITCHES.index(-30)), fridge)
  mid = _patch(*_pose(k, (4, 1), 0), fridge)         # in front, ~1.1 m
  far = _patch(*_pose(k, (8, 1), 0), fridge)         # in front, ~2.1 m
  side = _patch(*_pose(k, (1, 5), 3), fridge)        # from the east side, ~1.2 m
  # Only the camera pitch differs: same distance and side, same patch.
  np.testing.assert_array_equal(near, near_down)
  # Another distance: another scale of the sprite.
  assert not np.array_equal(near, far)
  assert not np.array_equal(mid, far)
  # About the same distance from another side: another view sprite.
  assert not np.array_equal(mid, side)
  for p in (near, mid, far, side):
    chex.assert_shape(p, (P, P, 1))
    assert p.any()


def _toaster_scene():
  """toast_bread with the agent at an interactable pose of the toaster."""
  k = Kitchen("toast_bread")
  k.teleport("Toaster")
  return k


def _other_slots_equal(s0, o0, s1, o1, changed):
  np.testing.assert_array_equal(s0.visible_idx, s1.visible_idx)
  same = np.asarray(s0.visible_mask) & ~np.isin(np.asarray(s0.visible_idx), changed)
  assert same.sum() >= 2
  np.testing.assert_array_equal(np.asarray(o0.patches)[same], np.asarray(o1.patches)[same])


def test_toggling_on_changes_only_that_patch():
  k = _toaster_scene()
  toaster = k.idx("Toaster")
  s0, o0 = k.state, k.ts.observation
  k.interact(I.ToggleOn, "Toaster", expect_ok=True, teleport=False)
  s1, o1 = k.state, k.ts.observation
  assert bool(s1.objects.is_on[toaster])
  before, after = _patch(s0, o0, toaster), _patch(s1, o1, toaster)
  diff = (before != after)[..., 0]
  assert diff.any()
  light = render._overlay_masks(P)["light"]
  assert not (diff & ~light).any(), "the 'on' light is the only change"
  assert (after[..., 0][diff] == 255).all()
  _other_slots_equal(s0, o0, s1, o1, [toaster])
  # The egocentric image changes too (appliances glow when on).
  assert not np.array_equal(o0.ego, o1.ego)


def test_cooking_changes_the_patch():
  k = Kitchen("toast_bread")
  piece = first_of(T.BreadSliced)(k)
  k.teleport(piece)
  s0, o0 = k.state, k.ts.observation
  k.set_objects(cooked={piece: True})
  s1, o1 = k.f.observe(k.state, k.params)
  before, after = _patch(s0, o0, piece), _patch(s1, o1, piece)
  assert not np.array_equal(before, after)
  # Cooked food is darker, never brighter.
  assert (after.astype(int) <= before.astype(int)).all()
  # Its counter shows it as a miniature (cooked too), everything else is unchanged.
  counter = int(s0.objects.parent[piece])
  assert counter >= 0 and T(int(s0.objects.obj_type[counter])) == T.CounterTop
  _other_slots_equal(s0, o0, s1, o1, [piece, counter])


def test_contents_change_the_receptacle_patch():
  k = _toaster_scene()
  toaster = k.idx("Toaster")
  empty_state, empty_obs = k.state, k.ts.observation
  empty = _patch(empty_state, empty_obs, toaster)
  piece = first_of(T.BreadSliced)(k)
  k.interact(I.Pickup, piece, expect_ok=True)
  k.interact(I.Put, "Toaster", expect_ok=True)
  # Back to the very same pose: only the contents differ.
  s1, o1 = _pose(k, empty_state.agent_cell, int(empty_state.yaw), int(empty_state.pitch))
  full = _patch(s1, o1, toaster)
  diff = (empty != full)[..., 0]
  assert diff.any()
  mini = np.asarray(k.params.assets.mini[int(T.BreadSliced)]) > 0
  assert not (diff & ~mini).any(), "the change is the slice's miniature"
  # Toasting the content changes the miniature again (not just the 'on' light).
  k.interact(I.ToggleOn, "Toaster", expect_ok=True, teleport=False)
  s2, o2 = _pose(k, empty_state.agent_cell, int(empty_state.yaw), int(empty_state.pitch))
  toasted = _patch(s2, o2, toaster)
  light = render._overlay_masks(P)["light"]
  assert ((toasted != full)[..., 0] & ~light).any()


def test_closed_fridge_patch_does_not_reveal_contents():
  """Contents of a closed openable are hidden (core.world_positions): the closed
  fridge's patch must look the same whether or not something is inside."""
  k = Kitchen("make_coffee")
  fridge, mug = k.idx("Fridge"), k.idx("Mug")
  near = ((3, 1), 0)   # in front of the fridge (~0.9 m), where its door overlay is drawn
  closed_empty = _patch(*_pose(k, *near), fridge)
  k.interact(I.Open, "Fridge", expect_ok=True)
  open_empty = _patch(*_pose(k, *near), fridge)
  assert not np.array_equal(open_empty, closed_empty)   # the open door is drawn
  k.interact(I.Pickup, "Mug", expect_ok=True)
  k.interact(I.Put, "Fridge", expect_ok=True)
  k.interact(I.Close, "Fridge", expect_ok=True)
  s, o = _pose(k, *near)
  assert int(s.objects.parent[mug]) == fridge and not bool(s.objects.is_open[fridge])
  assert mug not in np.asarray(s.visible_idx)
  closed_full = _patch(s, o, fridge)
  np.testing.assert_array_equal(
      closed_full, closed_empty,
      err_msg="a closed fridge's patch shows a miniature of the hidden mug")


def test_plate_patch_shows_the_apple():
  k = Kitchen("apple_on_plate_table")
  plate = k.idx("Plate")
  k.teleport("Plate")
  s0, o0 = k.state, k.ts.observation
  k.interact(I.Pickup, "Apple", expect_ok=True)
  k.interact(I.Put, "Plate", expect_ok=True)
  s1, o1 = _pose(k, s0.agent_cell, int(s0.yaw), int(s0.pitch))
  assert not np.array_equal(_patch(s0, o0, plate), _patch(s1, o1, plate))


def test_rendering_is_deterministic(pixel_fns):
  params = params_for("make_salad")
  s0, t0 = pixel_fns.reset(jax.random.key(3), params)
  s1, t1 = pixel_fns.reset(jax.random.key(3), params)
  chex.assert_trees_all_equal(t0.observation, t1.observation)
  s2, o2 = pixel_fns.observe(s0, params)
  chex.assert_trees_all_equal(o2, t0.observation)
  a = render.make_assets(PIXEL_CONFIG)
  chex.assert_trees_all_equal(a, params.assets)
  for _ in range(3):
    s0, t0 = pixel_fns.step(s0, O.Nav.RotateRight, params)
    s1, t1 = pixel_fns.step(s1, O.Nav.RotateRight, params)
    chex.assert_trees_all_equal(t0.observation, t1.observation)


def test_birdseye_render(pixel_fns):
  env, params = grid.make("make_coffee")
  state, _ = pixel_fns.reset(jax.random.key(0), params)
  img = env.render(state, params)
  assert isinstance(img, np.ndarray)
  assert img.dtype == np.uint8
  assert img.shape == (kitchen.H * 24, kitchen.W * 24, 3)
  assert len(np.unique(img.reshape(-1, 3), axis=0)) > 5
  small = env.render(state, params, cell_px=8)
  assert small.shape == (kitchen.H * 8, kitchen.W * 8, 3) and small.dtype == np.uint8
  np.testing.assert_array_equal(img, env.render(state, params))
  moved, _ = pixel_fns.step(state, O.Nav.RotateRight, params)
  assert not np.array_equal(img, env.render(moved, params))


def test_paper_preset_sizes():
  env, params = grid.make("toast_bread", preset="paper")
  assert (env.config.ego_size, env.config.patch_size) == (84, 32)
  f = fns(env.config)
  state, ts = f.reset(jax.random.key(0), params)
  state, ts2 = f.step(state, O.Nav.RotateRight, params)
  for obs in (ts.observation, ts2.observation):
    chex.assert_shape(obs.ego, (84, 84, 1))
    chex.assert_shape(obs.patches, (20, 32, 32, 1))
    chex.assert_type([obs.ego, obs.patches], np.uint8)
    n = int(obs.patch_mask.sum())
    assert n >= 1
    assert not np.asarray(obs.patches)[n:].any()
    assert np.asarray(obs.patches)[:n].reshape(n, -1).any(axis=1).all()
  chex.assert_shape(params.assets.atlas, (O.NUM_TYPES * 4 * 3, 32, 32))
