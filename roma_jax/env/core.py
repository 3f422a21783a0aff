"""Grid Kitchen dynamics: pure, jittable, vmappable `reset` and `step`.

Flat action ids (the Q-network's layout, docs/agent.md): 0..7 are the navigation actions
(objects.Nav); 8 + slot * 8 + b applies interaction b (objects.Interaction) to the
object shown in patch `slot` of the previous observation.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from roma_jax.env import appearance
from roma_jax.env import kitchen
from roma_jax.env import objects as O
from roma_jax.env import render
from roma_jax.env import tasks
from roma_jax.env.jax_utils import first_true
from roma_jax.env.objects import Interaction as I
from roma_jax.env.objects import ObjType as T
from roma_jax.env.types import (EnvConfig, EnvParams, EnvState, HELD, LOOK_DIM, NO_PARENT,
                                Observation, ObjectTable, PITCHES, ResetCache, TimeStep)

_DIRS = jnp.asarray(kitchen.DIRS)
_PITCH_DEG = jnp.asarray(PITCHES, jnp.float32)
_NEST_DEPTH = 4  # deepest nesting: slice on a plate in the fridge, or held plate + apple
HAND_REACH, HAND_Z = 0.3, 1.2
HELD_SCREEN = (0.5, 0.85, 0.12)  # where a held object appears in the ego image


def _tbl(a):
  return jnp.asarray(a)


def agent_xy(config: EnvConfig, cell):
  return (cell[::-1].astype(jnp.float32) + 0.5) * config.cell_size  # (x, y) from (row, col)


def _forward(yaw):
  d = _DIRS[yaw]
  return jnp.stack([d[1], d[0]]).astype(jnp.float32)  # (dx, dy) in world x/y


def world_positions(config: EnvConfig, o: ObjectTable, agent_cell, yaw):
  """Positions of all objects, following receptacles (carrying a plate carries the apple).

  Returns (pos [N, 3], held_chain [N]: held or inside the held object, hidden [N]:
  inside a closed openable receptacle).
  """
  n = o.parent.shape[0]
  hand = jnp.concatenate([agent_xy(config, agent_cell) + HAND_REACH * _forward(yaw),
                          jnp.array([HAND_Z])])
  par = jnp.maximum(o.parent, 0)
  has_par = (o.parent >= 0)[:, None]
  is_held = (o.parent == HELD)[:, None]
  closed = (_tbl(O.OPENABLE_MASK)[o.obj_type] & ~o.is_open).astype(jnp.float32)
  # Per-object constants of the recursion: the object's OWN offset, its receptacle's
  # inner height and closed flag (one gather by parent): contents of one receptacle
  # spread, and a plate's offset moves the plate, not again what is on it.
  up_const = jnp.stack([_tbl(O.INNER_DZ)[o.obj_type], closed], axis=1)[par]
  step_const = jnp.concatenate([o.offset, up_const], axis=1)
  own = jnp.where(is_held, hand + jnp.concatenate([0.3 * o.offset, jnp.zeros((n, 1))], 1),
                  o.base_pos)
  # carry = (x, y, z, held_chain, hidden); one stacked gather per nesting level.
  carry = jnp.concatenate([own, is_held.astype(jnp.float32), jnp.zeros((n, 1))], axis=1)
  for _ in range(_NEST_DEPTH):
    up = carry[par]
    inner = jnp.concatenate([up[:, :3] + step_const[:, :3], up[:, 3:4],
                             jnp.maximum(step_const[:, 3:4], up[:, 4:5])], axis=1)
    carry = jnp.where(has_par, inner, jnp.concatenate(
        [own, is_held.astype(jnp.float32), jnp.zeros((n, 1))], axis=1))
  return carry[:, :3], carry[:, 3] > 0, carry[:, 4] > 0


def visibility(config: EnvConfig, params: EnvParams, objects: ObjectTable, agent_cell, yaw,
               pitch):
  """Camera-geometry visibility of every object from a pose. Returns a dict of [N] arrays."""
  pos, held_chain, hidden = world_positions(config, objects, agent_cell, yaw)
  eye = jnp.concatenate([agent_xy(config, agent_cell), jnp.array([config.eye_height])])
  d = pos - eye
  horiz = jnp.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
  dist = jnp.sqrt(horiz ** 2 + d[:, 2] ** 2)
  fwd = _forward(yaw)
  right = _forward((yaw + 1) % 4)
  forward = d[:, :2] @ fwd
  lateral = d[:, :2] @ right
  ang_h = jnp.degrees(jnp.arctan2(lateral, forward))
  elev = jnp.degrees(jnp.arctan2(d[:, 2], horiz))
  pitch_deg = _PITCH_DEG[pitch]
  in_fov = (forward > 0) & (jnp.abs(ang_h) <= config.hfov_deg / 2) & (
      jnp.abs(elev - pitch_deg) <= config.vfov_deg / 2)
  size = _tbl(O.SIZE)[objects.obj_type]
  detected = size / jnp.maximum(dist, 1e-3) >= config.detect_threshold
  # Line of sight between cell centres, precomputed (walls and tall fixtures block it).
  obj_cell = jnp.floor(pos[:, :2] / config.cell_size).astype(jnp.int32)
  obj_flat = (jnp.clip(obj_cell[:, 1], 0, kitchen.H - 1) * kitchen.W
              + jnp.clip(obj_cell[:, 0], 0, kitchen.W - 1))
  clear = params.line_of_sight[agent_cell[0] * kitchen.W + agent_cell[1]][obj_flat]
  geometric = in_fov & detected & clear & ~hidden
  visible = objects.alive & (geometric | held_chain)
  dist = jnp.where(held_chain, jnp.sqrt(HAND_REACH ** 2 + (config.eye_height - HAND_Z) ** 2), dist)
  return dict(visible=visible, dist=dist, ang_h=ang_h, elev=elev, pos=pos,
              held_chain=held_chain, pitch_deg=pitch_deg, eye_xy=eye[:2])


def _select_visible(config: EnvConfig, vis: dict):
  """The N_max nearest visible objects: (indices, mask, distances)."""
  score = jnp.where(vis["visible"], -vis["dist"], -jnp.inf)
  top, idx = jax.lax.top_k(score, config.max_visible)
  mask = top > -jnp.inf
  return jnp.where(mask, idx, -1).astype(jnp.int32), mask, jnp.where(mask, -top, 0.0)


def pose_index(state_cell, yaw, pitch):
  return ((state_cell[0] * kitchen.W + state_cell[1]) * 4 + yaw) * len(PITCHES) + pitch


# Columns of the per-object table gathered once per observation (one stacked gather).
_COLS = ("type", "index", "parent", "on", "broken", "liquid", "dirty", "cooked", "sliced",
         "open", "held", "temperature", "facing", "surface", "alive", "x", "y", "ang_h",
         "elev", "held_chain")
_C = {name: i for i, name in enumerate(_COLS)}


def _object_rows(o: ObjectTable, vis) -> jnp.ndarray:
  n = o.obj_type.shape[0]
  f = lambda a: a.astype(jnp.float32)
  return jnp.stack([
      f(o.obj_type), f(jnp.arange(n)), f(o.parent), f(o.is_on), f(o.broken), f(o.liquid),
      f(o.dirty), f(o.cooked), f(o.sliced), f(o.is_open), f(o.parent == HELD),
      f(o.temperature), f(o.facing), o.surface, f(o.alive), vis["pos"][:, 0], vis["pos"][:, 1],
      vis["ang_h"], vis["elev"], f(vis["held_chain"])], axis=1)


def observe(config: EnvConfig, params: EnvParams, state: EnvState, key=None):
  """Observation for `state`; also returns the visible slots (stored in the state so
  that the next action's slot refers to what the agent saw). `key` draws the varied
  appearance's per-step variation (unused by legacy); None derives one from the step
  count, for callers without a key (teleport, analysis)."""
  o = state.objects
  vis = visibility(config, params, o, state.agent_cell, state.yaw, state.pitch)
  idx, mask, dist = _select_visible(config, vis)
  j = jnp.maximum(idx, 0)
  table = _object_rows(o, vis)
  rows = table[j]                                   # [N_max, len(_COLS)]
  c = lambda name: rows[:, _C[name]]
  gt = jnp.stack([c("type"), c("index"), c("parent"), dist, mask.astype(jnp.float32), c("on"),
                  c("broken"), c("liquid"), c("dirty"), c("cooked"), c("sliced"), c("open"),
                  c("held"), c("temperature")], axis=1)   # paper App. C.2, features 1-14
  gt = jnp.where(mask[:, None], gt, 0.0)
  x, y = agent_xy(config, state.agent_cell)
  loc = jnp.stack([x, y, jnp.float32(config.eye_height), _PITCH_DEG[state.pitch],
                   90.0 * state.yaw.astype(jnp.float32), jnp.float32(0.0)])
  ego = patches = None
  if config.pixels:
    info = _slot_info(config, o, table, rows, vis, j, mask, dist)
    pose = pose_index(state.agent_cell, state.yaw, state.pitch)
    if config.appearance == "varied":
      if key is None:
        key = jax.random.fold_in(jax.random.key(66), state.step_count)
      info = _varied_info(config, state, info, rows, j, mask, key)
      patches = appearance.render_patches(config, info)
    else:
      patches = render.render_patches(config, params.assets, info)
    ego = render.render_ego(config, params.assets, pose, info)
  obs = Observation(ego=ego, patches=patches, patch_mask=mask, loc=loc, gt_features=gt,
                    object_index=idx)
  return obs, idx, mask, dist


def _slot_info(config, o: ObjectTable, table, rows, vis, j, mask, dist):
  col = lambda name: rows[:, _C[name]]
  typ = col("type").astype(jnp.int32)
  parent = col("parent").astype(jnp.int32)
  picked = col("held_chain") > 0
  is_open = col("open") > 0
  # Background: the supporting receptacle's shade, the hand, or the resting surface.
  parent_type = jnp.take(o.obj_type, jnp.maximum(parent, 0))
  surface = jnp.where(parent >= 0, _tbl(O.SHADE)[parent_type], col("surface"))
  surface = jnp.where(picked, 200.0, surface)
  # Which side of the object the camera sees (challenge A): compass direction from
  # the object to the eye relative to the object's facing.
  to_eye = vis["eye_xy"][None, :] - jnp.stack([col("x"), col("y")], axis=1)
  quadrant = jnp.round(jnp.degrees(jnp.arctan2(to_eye[:, 0], -to_eye[:, 1])) / 90.0)
  view = (quadrant.astype(jnp.int32) - col("facing").astype(jnp.int32)) % 4
  # A closed fridge / microwave hides its contents: no miniature is drawn for them.
  closed = _tbl(O.OPENABLE_MASK)[typ] & ~is_open
  shows = jnp.where(mask & ~closed, j, -99)
  children = (o.parent[None, :] == shows[:, None]) & o.alive[None, :]
  has_child = jnp.any(children, axis=1)
  child = table[first_true(children, axis=1)]
  size = _tbl(O.SIZE)[typ]
  rad = 0.5 * size / jnp.maximum(dist, 1e-3) / np.deg2rad(config.hfov_deg)
  sx = jnp.where(picked, HELD_SCREEN[0], 0.5 + col("ang_h") / config.hfov_deg)
  sy = jnp.where(picked, HELD_SCREEN[1],
                 0.5 - (col("elev") - vis["pitch_deg"]) / config.vfov_deg)
  rad = jnp.where(picked, HELD_SCREEN[2], jnp.maximum(rad, 0.04))
  return dict(type=typ, view=view, dist=dist, surface=surface, cooked=col("cooked") > 0,
              child_index=first_true(children, axis=1), parent=parent, picked=picked,
              dirty=col("dirty") > 0, sliced=col("sliced") > 0,
              liquid=col("liquid").astype(jnp.int32), open=is_open, on=col("on") > 0,
              child_type=jnp.where(has_child, child[:, _C["type"]].astype(jnp.int32), -1),
              child_cooked=has_child & (child[:, _C["cooked"]] > 0), valid=mask,
              screen_x=sx, screen_y=sy, screen_r=rad)


def _varied_info(config: EnvConfig, state: EnvState, info: dict, rows, j, mask, key):
  """The varied appearance's per-slot parameters (roma_jax.env.appearance).

  Gathers are slow on XLA:CPU: the look travels as one stacked gather (rows of
  `state.look` per slot, its shade for the first content and the parent), and the
  occluder is picked with a one-hot sum."""
  col = lambda name: rows[:, _C[name]]
  o = state.objects
  n_obj = o.alive.shape[0]
  shade = state.look[:, 0]
  # Per object: its look and the shades of its parent and first content, one gather.
  # Picks are gathers, not one-hot sums: XLA:CPU's YNN fusion joins a masked sum (or
  # a dot) to the broadcasts of its consumers and writes them out per pixel (4x the
  # step time).
  holds = (o.parent[None, :] == jnp.arange(n_obj)[:, None]) & o.alive[None, :]
  child_shade = shade[first_true(holds, axis=1)]
  parent_shade = shade[jnp.maximum(o.parent, 0)]
  per_obj = jnp.concatenate([state.look, child_shade[:, None], parent_shade[:, None]], 1)
  mine = per_obj[j]                                              # [N_max, LOOK_DIM + 2]
  picked = info["picked"]
  # Viewing angle: compass direction from the object to the eye against the object's
  # own yaw (its facing plus this episode's continuous jitter); a held object faces you.
  x0, y0 = agent_xy(config, state.agent_cell)
  to_eye = jnp.degrees(jnp.arctan2(x0 - col("x"), -(y0 - col("y"))))
  yaw = 90.0 * col("facing") + mine[:, 3]
  view_deg = jnp.where(picked, mine[:, 3] * 0.5, to_eye - yaw)
  elev_rel = jnp.where(picked, -30.0, col("elev"))
  # Crops cut at the view's edge: the visible part fills the patch, so the object's
  # centre moves towards the cut side by the fraction that is cut off.
  sx, sy, r = info["screen_x"], info["screen_y"], info["screen_r"]
  cut = lambda lo, hi: (jnp.clip((r - lo) / (2 * r), 0.0, 0.5)
                        - jnp.clip((r - hi) / (2 * r), 0.0, 0.5))
  cut_x = jnp.where(picked, 0.0, -2.0 * cut(sx, 1.0 - sx))
  cut_y = jnp.where(picked, 0.0, -2.0 * cut(sy, 1.0 - sy))
  # Occlusion: the nearest nearer slot whose screen disc overlaps this one's.
  dx = sx[None, :] - sx[:, None]                   # [slot, other]
  dy = sy[None, :] - sy[:, None]
  d = jnp.sqrt(dx ** 2 + dy ** 2) + 1e-6
  n = sx.shape[0]
  nearer = jnp.arange(n)[None, :] < jnp.arange(n)[:, None]
  overlap = nearer & mask[None, :] & mask[:, None] & (d < 0.9 * (r[None, :] + r[:, None]))
  overlap = overlap & ~picked[:, None] & ~picked[None, :]
  # Slots are nearest first, so the last overlapping nearer slot is the closest in depth.
  last = jnp.max(jnp.where(overlap, jnp.arange(n)[None, :], -1), axis=1)
  occ = last >= 0
  k = jnp.maximum(last, 0)
  take = lambda a: jnp.take_along_axis(jnp.broadcast_to(a, overlap.shape), k[:, None],
                                       axis=1)[:, 0]
  dist_k = take(d) / r
  scale = jnp.where(occ, jnp.maximum(dist_k, 0.75) / jnp.maximum(dist_k, 1e-6), 0.0)
  occ_x = take(dx) / r * scale                     # never centred on the object: partial
  occ_y = take(dy) / r * scale
  occ_r = jnp.minimum(take(r[None, :]) / r, 0.6)
  surface = jnp.where(info["parent"] >= 0, mine[:, LOOK_DIM + 1], info["surface"])
  surface = jnp.where(picked, state.light[2], surface)
  child_look = jnp.where(info["child_type"] >= 0, mine[:, LOOK_DIM], 0.0)
  gain, bias = state.light[0], state.light[1]
  out = dict(info, view_deg=view_deg, elev_rel=elev_rel, cut_x=cut_x, cut_y=cut_y,
              shade=mine[:, 0], contrast=mine[:, 1], phase=mine[:, 2],
              child_shade=child_look, surface=surface,
              occ=occ, occ_x=occ_x, occ_y=occ_y, occ_r=occ_r,
              occ_shade=take(mine[None, :, 0]),
              jitter=appearance.step_jitter(key, n), gain=gain, bias=bias,
              ego_shade=mine[:, 0], ego_gain=gain, ego_bias=bias)
  # Materialise the per-slot parameters: without the barrier XLA:CPU fuses (and so
  # recomputes) them into every consumer of the renderer, 10x the step time.
  return jax.lax.optimization_barrier(out)


# ---------------------------------------------------------------------------- reset
def initial_state(config: EnvConfig, key, params: EnvParams) -> EnvState:
  """An episode's first state, before its first observation (reset's first half)."""
  k_spawn, k_perm, k_face = jax.random.split(key, 3)
  o = params.init_objects
  o = jax.lax.cond(params.randomize, lambda: _randomize(o, params, k_perm, k_face), lambda: o)
  # Uniform spawn over the floor cells, facing North, pitch 0 (paper App. D.1).
  # One uniform draw picks the k-th floor cell (categorical's per-cell Gumbel draws are slow).
  flat = params.spawn_mask.reshape(-1)
  count = jnp.cumsum(flat)
  k = jax.random.randint(k_spawn, (), 0, count[-1])
  cell = jnp.sum(count <= k)
  agent_cell = jnp.stack([cell // kitchen.W, cell % kitchen.W]).astype(jnp.int32)
  n = config.max_visible
  # The varied appearance's draws come from keys folded from `key`, so the legacy
  # appearance's three draws above stay what they were.
  look, light = _episode_look(config, jax.random.fold_in(key, 1), o.alive.shape[0])
  return EnvState(objects=o, agent_cell=agent_cell, yaw=jnp.int32(0),
                  pitch=jnp.int32(PITCHES.index(0)), held=jnp.int32(-1),
                  step_count=jnp.int32(0), visible_idx=jnp.full((n,), -1, jnp.int32),
                  visible_mask=jnp.zeros((n,), bool), visible_dist=jnp.zeros((n,)),
                  success=tasks.task_success(params.task_id, o), look=look, light=light)


def reset_observation_key(key):
  """The key `reset` draws its first observation's variation from."""
  return jax.random.fold_in(key, 2)


def reset_timestep(state: EnvState, obs: Observation) -> TimeStep:
  return TimeStep(observation=obs, reward=jnp.float32(0.0), terminated=jnp.bool_(False),
                  truncated=jnp.bool_(False), final_observation=obs, success=state.success,
                  action_ok=jnp.bool_(True))


def reset(config: EnvConfig, key, params: EnvParams):
  state = initial_state(config, key, params)
  render = lambda: observe(config, params, state, reset_observation_key(key))
  # A varied look differs per episode, so its first pixels are always rendered.
  if params.reset_cache is None or (config.pixels and config.appearance != "legacy"):
    obs, idx, mask, dist = render()
  else:
    c = params.reset_cache
    cell = state.agent_cell[0] * kitchen.W + state.agent_cell[1]
    cached = lambda: jax.tree.map(lambda a: a[cell], (c.observation, c.visible_idx,
                                                      c.visible_mask, c.visible_dist))
    obs, idx, mask, dist = jax.lax.cond(params.randomize, render, cached)
  state = state.replace(visible_idx=idx, visible_mask=mask, visible_dist=dist)
  return state, reset_timestep(state, obs)


def _episode_look(config: EnvConfig, key, num_objects: int):
  if config.appearance == "varied":
    return appearance.draw_look(key, num_objects)
  return jnp.zeros((num_objects, LOOK_DIM)), jnp.array([1.0, 0.0, 200.0])


def build_reset_cache(config: EnvConfig, params: EnvParams) -> ResetCache:
  """Observes the initial layout from every cell (yaw North, pitch 0): see ResetCache."""
  n = config.max_visible
  cells = jnp.stack(jnp.meshgrid(jnp.arange(kitchen.H), jnp.arange(kitchen.W), indexing="ij"),
                    -1).reshape(-1, 2).astype(jnp.int32)

  def one(cell):
    state = EnvState(objects=params.init_objects, agent_cell=cell, yaw=jnp.int32(0),
                     pitch=jnp.int32(PITCHES.index(0)), held=jnp.int32(-1),
                     step_count=jnp.int32(0), visible_idx=jnp.full((n,), -1, jnp.int32),
                     visible_mask=jnp.zeros((n,), bool), visible_dist=jnp.zeros((n,)),
                     success=jnp.bool_(False),
                     look=jnp.zeros((params.init_objects.alive.shape[0], LOOK_DIM)),
                     light=jnp.array([1.0, 0.0, 200.0]))
    return observe(config, params, state)

  obs, idx, mask, dist = jax.vmap(one)(cells)
  return ResetCache(observation=obs, visible_idx=idx, visible_mask=mask, visible_dist=dist)


def _randomize(o: ObjectTable, params: EnvParams, k_perm, k_face) -> ObjectTable:
  """Place every movable object on a distinct random surface spot; slices follow their source."""
  num_spots = params.spot_pos.shape[0]
  perm = jax.random.permutation(k_perm, num_spots)
  rank = jnp.clip(jnp.cumsum(params.movable) - 1, 0, num_spots - 1)
  spot = perm[rank]
  mv = params.movable
  off3 = jnp.concatenate([o.offset, jnp.zeros((o.offset.shape[0], 1))], axis=1)
  base = jnp.where(mv[:, None], params.spot_pos[spot] + off3, o.base_pos)
  parent = jnp.where(mv, params.spot_parent[spot], o.parent)
  surface = jnp.where(mv, params.spot_surface[spot], o.surface)
  facing = jnp.where(mv, jax.random.randint(k_face, mv.shape, 0, 4), o.facing)
  src = jnp.maximum(o.slice_of, 0)
  is_slice = (o.slice_of >= 0) & mv[src]
  # The generator spreads slices from their source by their offsets' difference; keep it.
  base = jnp.where(is_slice[:, None], base[src] + (off3 - off3[src]), base)
  parent = jnp.where(is_slice, parent[src], parent)
  surface = jnp.where(is_slice, surface[src], surface)
  return o.replace(base_pos=base, parent=parent, surface=surface, facing=facing)


# ----------------------------------------------------------------------------- step
def _navigate(config: EnvConfig, params: EnvParams, state: EnvState, nav):
  move_dir = jnp.array([0, 2, 1, 3])[jnp.clip(nav, 0, 3)]
  target = state.agent_cell + _DIRS[(state.yaw + move_dir) % 4]
  can_move = params.walkable[target[0], target[1]]
  is_move = nav < 4
  cell = jnp.where(is_move & can_move, target, state.agent_cell)
  yaw = jnp.where(nav == O.Nav.RotateRight, (state.yaw + 1) % 4,
                  jnp.where(nav == O.Nav.RotateLeft, (state.yaw + 3) % 4, state.yaw))
  top = len(PITCHES) - 1
  pitch = jnp.where(nav == O.Nav.LookUp, jnp.minimum(state.pitch + 1, top),
                    jnp.where(nav == O.Nav.LookDown, jnp.maximum(state.pitch - 1, 0), state.pitch))
  ok = jnp.where(is_move, can_move,
                 jnp.where(nav >= 6, pitch != state.pitch, True))
  return state.replace(agent_cell=cell, yaw=yaw, pitch=pitch), ok


def _interact(config: EnvConfig, state: EnvState, slot, inter):
  """Applies interaction `inter` to the object in patch `slot`; failures change nothing."""
  o = state.objects
  n = o.alive.shape[0]
  t = jnp.maximum(state.visible_idx[slot], 0)
  tt = o.obj_type[t]
  reach = state.visible_mask[slot] & (state.visible_dist[slot] <= config.interact_distance)
  reach = reach & o.alive[t]
  h = jnp.maximum(state.held, 0)
  holding = state.held >= 0
  ht = o.obj_type[h]
  ar = jnp.arange(n)
  # Is t the held object or inside it (cannot put something into itself)?
  in_held, a = t == state.held, t
  for _ in range(_NEST_DEPTH - 1):
    a = jnp.where(a >= 0, o.parent[jnp.maximum(a, 0)], NO_PARENT)
    in_held = in_held | ((a == HELD) & holding)
  n_children = jnp.sum(o.alive & (o.parent == t))
  in_basin = (o.parent[t] >= 0) & (o.obj_type[jnp.maximum(o.parent[t], 0)] == T.SinkBasin)

  ok = jnp.stack([
      reach & ~holding & _tbl(O.PICKUPABLE_MASK)[tt],                               # Pickup
      reach & holding & _tbl(O.RECEPTACLE_MASK)[tt] & _tbl(O.ACCEPTS)[tt, ht]
      & (n_children < _tbl(O.CAPACITY)[tt]) & (~_tbl(O.OPENABLE_MASK)[tt] | o.is_open[t])
      & ~in_held,                                                                   # Put
      reach & _tbl(O.OPENABLE_MASK)[tt] & ~o.is_open[t],                            # Open
      reach & _tbl(O.OPENABLE_MASK)[tt] & o.is_open[t],                             # Close
      reach & _tbl(O.TOGGLEABLE_MASK)[tt] & ~o.is_on[t],                            # ToggleOn
      reach & _tbl(O.TOGGLEABLE_MASK)[tt] & o.is_on[t],                             # ToggleOff
      reach & holding & (ht == T.Knife) & _tbl(O.SLICEABLE_MASK)[tt],               # Slice
      reach & _tbl(O.FILLABLE_MASK)[tt] & (o.liquid[t] == O.LIQUID_NONE) & in_basin,  # Fill
  ])[inter]
  is_t = (ar == t) & ok
  is_i = lambda b: is_t & (inter == b)
  parent = jnp.where(is_i(I.Pickup), HELD, o.parent)
  parent = jnp.where((ar == h) & holding & ok & (inter == I.Put), t, parent)
  held = jnp.where(ok & (inter == I.Pickup), t, jnp.where(ok & (inter == I.Put), -1, state.held))
  is_open = jnp.where(is_i(I.Open), True, jnp.where(is_i(I.Close), False, o.is_open))
  is_on = jnp.where(is_i(I.ToggleOn), True, jnp.where(is_i(I.ToggleOff), False, o.is_on))
  liquid = jnp.where(is_i(I.Fill), O.LIQUID_WATER, o.liquid)
  # Slice: the target dies and its pre-allocated slices appear where it was (one-way).
  slicing = ok & (inter == I.Slice)
  new_slice = slicing & (o.slice_of == t)
  alive = jnp.where(new_slice, True, jnp.where(slicing & (ar == t), False, o.alive))
  parent = jnp.where(new_slice, o.parent[t], parent)
  surface = jnp.where(new_slice, o.surface[t], o.surface)
  cooked = jnp.where(new_slice, o.cooked[t], o.cooked)
  temperature = jnp.where(new_slice, o.temperature[t], o.temperature)
  o = o.replace(parent=parent, is_open=is_open, is_on=is_on, liquid=liquid, alive=alive,
                surface=surface, cooked=cooked, temperature=temperature)
  return state.replace(objects=o, held=held), ok


def apply_context_rules(o: ObjectTable) -> ObjectTable:
  """Every step: appliances act on what they contain (docs/environment.md, context rules)."""
  n = o.alive.shape[0]
  typ = o.obj_type
  ctrl_on = o.alive & o.is_on & (o.controls >= 0)
  # controlled_on[j]: some switched-on knob / faucet controls j (a compare, not a scatter).
  controlled_on = jnp.any(ctrl_on[:, None] & (o.controls[:, None] == jnp.arange(n)[None, :]),
                          axis=0)
  heat = o.alive & (((typ == T.Toaster) & o.is_on)
                    | ((typ == T.StoveBurner) & controlled_on)
                    | ((typ == T.Microwave) & o.is_on & ~o.is_open))
  fridge = o.alive & (typ == T.Fridge)
  # Walk up to 3 receptacles: is any of them a heat source / the fridge? (one stacked
  # gather per level: gathers are the slow part of a batched step on CPU)
  flags = jnp.stack([heat, fridge], axis=1)
  found = jnp.zeros((n, 2), bool)
  cur = o.parent
  for _ in range(3):
    valid = cur >= 0
    a = jnp.maximum(cur, 0)
    found = found | (valid[:, None] & flags[a])
    cur = jnp.where(valid, o.parent[a], NO_PARENT)
  in_heat, in_fridge = found[:, 0], found[:, 1]
  cooked = o.cooked | (in_heat & _tbl(O.COOKABLE_MASK)[typ])
  temperature = jnp.where(in_heat, O.HOT, jnp.where(in_fridge, O.COLD, o.temperature))
  p, pv = jnp.maximum(o.parent, 0), o.parent >= 0
  up = jnp.stack([typ, o.is_on.astype(jnp.int32), controlled_on.astype(jnp.int32)], 1)[p]
  coffee = pv & (up[:, 0] == T.CoffeeMachine) & (up[:, 1] > 0) & ((typ == T.Mug) | (typ == T.Cup))
  washing = pv & (up[:, 0] == T.SinkBasin) & (up[:, 2] > 0)
  liquid = jnp.where(coffee, O.LIQUID_COFFEE, o.liquid)
  liquid = jnp.where(washing & _tbl(O.FILLABLE_MASK)[typ] & (liquid == O.LIQUID_NONE),
                     O.LIQUID_WATER, liquid)
  dirty = o.dirty & ~(washing & _tbl(O.DIRTYABLE_MASK)[typ])
  return o.replace(cooked=cooked, temperature=temperature, liquid=liquid, dirty=dirty)


def transition(config: EnvConfig, state: EnvState, action, params: EnvParams):
  """The dynamics of one step, before its observation: (state, action_ok)."""
  action = jnp.asarray(action, jnp.int32)
  # Ids outside [0, num_actions) cannot raise under jit: they are a failed no-op step.
  in_range = (action >= 0) & (action < config.num_actions)
  is_nav = action < O.NUM_NAV
  slot, inter = O.decode_interaction(action)
  slot = jnp.clip(slot, 0, config.max_visible - 1)
  nav_state, nav_ok = _navigate(config, params, state, action)
  int_state, int_ok = _interact(config, state, slot, inter)
  new = jax.tree.map(lambda a, b, c: jnp.where(in_range, jnp.where(is_nav, a, b), c),
                     nav_state, int_state, state)
  ok = in_range & jnp.where(is_nav, nav_ok, int_ok)
  objects = apply_context_rules(new.objects)
  success = tasks.task_success(params.task_id, objects)
  new = new.replace(objects=objects, step_count=state.step_count + 1, success=success)
  return new, ok


def step_timestep(config: EnvConfig, state: EnvState, obs: Observation, ok) -> TimeStep:
  terminated = state.success
  truncated = (state.step_count >= config.max_steps) & ~terminated
  reward = jnp.where(state.success, config.success_reward,
                     config.step_penalty).astype(jnp.float32)
  return TimeStep(observation=obs, reward=reward, terminated=terminated, truncated=truncated,
                  final_observation=obs, success=state.success, action_ok=ok)


def step(config: EnvConfig, key, state: EnvState, action, params: EnvParams):
  """One step. The dynamics are deterministic; `key` draws only the varied
  appearance's per-step variation (the legacy appearance ignores it)."""
  new, ok = transition(config, state, action, params)
  obs, idx, mask, dist = observe(config, params, new, key)
  new = new.replace(visible_idx=idx, visible_mask=mask, visible_dist=dist)
  return new, step_timestep(config, new, obs, ok)
