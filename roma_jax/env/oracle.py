"""Tools from the true state: `teleport` (THOR's TeleportFull) and a scripted oracle
that completes every task by following its plan (tasks.TaskSpec.plan).

Both search the poses from which an object is interactable: the agent must see it
in one of the N_max patch slots and be within the interaction distance.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from roma_jax.env import core
from roma_jax.env import kitchen
from roma_jax.env import objects as O
from roma_jax.env.types import EnvConfig, EnvParams, EnvState, PITCHES, TimeStep

_CANDIDATE_CELLS = 24   # nearest floor cells to the target that are searched
_CELL_XY = np.stack(np.meshgrid(np.arange(kitchen.W), np.arange(kitchen.H)), -1).reshape(-1, 2)
_PITCH = jnp.asarray(PITCHES, jnp.float32)


def resolve_target(state: EnvState, target):
  """Plan target: an object index, or -(type + 1) meaning the first alive object of that type."""
  o = state.objects
  of_type = o.alive & (o.obj_type == (-target - 1))
  return jnp.where(target >= 0, target, jnp.argmax(of_type)).astype(jnp.int32)


def interaction_poses(config: EnvConfig, params: EnvParams, state: EnvState, target):
  """Candidate poses and whether `target` is interactable from each.

  Returns dict of [K*4] arrays: cell (row, col), yaw, pitch, ok, slot.
  """
  o = state.objects
  pos, _, _ = core.world_positions(config, o, state.agent_cell, state.yaw)
  tpos = pos[target]
  centers = (jnp.asarray(_CELL_XY, jnp.float32) + 0.5) * config.cell_size  # (x, y) per flat cell
  hd = jnp.linalg.norm(centers - tpos[:2], axis=1)
  walk = params.walkable.reshape(-1)
  _, flat = jax.lax.top_k(jnp.where(walk, -hd, -jnp.inf), _CANDIDATE_CELLS)
  cells = jnp.stack([flat // kitchen.W, flat % kitchen.W], -1).astype(jnp.int32)
  cells = jnp.repeat(cells, 4, axis=0)
  yaws = jnp.tile(jnp.arange(4, dtype=jnp.int32), _CANDIDATE_CELLS)
  elev = jnp.degrees(jnp.arctan2(tpos[2] - config.eye_height, hd[flat]))
  pitch = jnp.argmin(jnp.abs(elev[:, None] - _PITCH[None, :]), axis=1).astype(jnp.int32)
  pitch = jnp.repeat(pitch, 4)

  def check(cell, yaw, p):
    vis = core.visibility(config, params, o, cell, yaw, p)
    idx, mask, dist = core._select_visible(config, vis)
    hit = mask & (idx == target) & (dist <= config.interact_distance)
    return jnp.any(hit), jnp.argmax(hit)

  ok, slot = jax.vmap(check)(cells, yaws, pitch)
  ok = ok & walk[flat.repeat(4)]
  return dict(cell=cells, yaw=yaws, pitch=pitch, ok=ok, slot=slot)


def reach_cells(config: EnvConfig, params: EnvParams, state: EnvState, target) -> jax.Array:
  """bool [H*W]: floor cells from which `target` is interactable from some yaw and pitch
  (shown in one of the N_max slots and within the interaction distance)."""
  n = kitchen.H * kitchen.W
  cells = jnp.asarray(_CELL_XY[:, ::-1], jnp.int32)            # (row, col) per flat cell
  cell = jnp.repeat(cells, 4 * len(PITCHES), axis=0)
  yaw = jnp.tile(jnp.repeat(jnp.arange(4, dtype=jnp.int32), len(PITCHES)), n)
  pitch = jnp.tile(jnp.arange(len(PITCHES), dtype=jnp.int32), 4 * n)

  def check(c, y, p):
    vis = core.visibility(config, params, state.objects, c, y, p)
    idx, mask, dist = core._select_visible(config, vis)
    return jnp.any(mask & (idx == target) & (dist <= config.interact_distance))

  ok = jax.vmap(check)(cell, yaw, pitch).reshape(n, 4 * len(PITCHES))
  return jnp.any(ok, axis=1) & params.walkable.reshape(-1)


def _best_pose(params: EnvParams, state: EnvState, poses):
  here = state.agent_cell[0] * kitchen.W + state.agent_cell[1]
  there = poses["cell"][:, 0] * kitchen.W + poses["cell"][:, 1]
  turn = (poses["yaw"] - state.yaw) % 4
  cost = (params.path_dist[here, there] + jnp.minimum(turn, 4 - turn)
          + jnp.abs(poses["pitch"] - state.pitch))
  cost = jnp.where(poses["ok"], cost, jnp.iinfo(jnp.int32).max)
  best = jnp.argmin(cost)
  return best, poses["ok"][best]


def teleport(config: EnvConfig, params: EnvParams, state: EnvState, target
             ) -> tuple[EnvState, TimeStep, jax.Array]:
  """Moves the agent to the nearest pose from which object `target` is interactable.

  Returns (state, timestep, found); if no pose exists the state is unchanged and
  found is False.
  """
  poses = interaction_poses(config, params, state, jnp.asarray(target, jnp.int32))
  best, found = _best_pose(params, state, poses)
  moved = state.replace(agent_cell=jnp.where(found, poses["cell"][best], state.agent_cell),
                        yaw=jnp.where(found, poses["yaw"][best], state.yaw),
                        pitch=jnp.where(found, poses["pitch"][best], state.pitch))
  obs, idx, mask, dist = core.observe(config, params, moved)
  moved = moved.replace(visible_idx=idx, visible_mask=mask, visible_dist=dist)
  ts = TimeStep(observation=obs, reward=jnp.float32(0.0), terminated=jnp.bool_(False),
                truncated=jnp.bool_(False), final_observation=obs, success=moved.success,
                action_ok=found)
  return moved, ts, found


@struct.dataclass
class OracleState:
  plan_step: jax.Array  # int32: index of the next plan entry


def oracle_init() -> OracleState:
  return OracleState(plan_step=jnp.int32(0))


def oracle_action(config: EnvConfig, params: EnvParams, state: EnvState, ostate: OracleState
                  ) -> tuple[jax.Array, OracleState]:
  """Next action of the scripted oracle: walk to a pose where the plan's current target
  is interactable, then apply the plan's interaction to its patch slot."""
  k = jnp.minimum(ostate.plan_step, params.plan_interaction.shape[0] - 1)
  inter = params.plan_interaction[k]
  finished = (ostate.plan_step >= params.plan_interaction.shape[0]) | (inter < 0)
  target = resolve_target(state, params.plan_target[k])
  here = state.visible_mask & (state.visible_idx == target) & (
      state.visible_dist <= config.interact_distance)
  act_now = jnp.any(here) & ~finished
  interact = O.interaction_action(jnp.argmax(here), jnp.maximum(inter, 0))

  poses = interaction_poses(config, params, state, target)
  best, found = _best_pose(params, state, poses)
  goal_cell, goal_yaw, goal_pitch = poses["cell"][best], poses["yaw"][best], poses["pitch"][best]
  here_flat = state.agent_cell[0] * kitchen.W + state.agent_cell[1]
  goal_flat = goal_cell[0] * kitchen.W + goal_cell[1]
  # Moves in agent frame: ahead, back, right, left -> compass direction offsets.
  move_dirs = (state.yaw + jnp.array([0, 2, 1, 3])) % 4
  nbr = state.agent_cell[None, :] + jnp.asarray(kitchen.DIRS)[move_dirs]
  nbr_flat = nbr[:, 0] * kitchen.W + nbr[:, 1]
  closer = params.walkable[nbr[:, 0], nbr[:, 1]] & (
      params.path_dist[nbr_flat, goal_flat] < params.path_dist[here_flat, goal_flat])
  move = jnp.argmax(closer)
  turn = (goal_yaw - state.yaw) % 4
  rotate = jnp.where(turn == 3, O.Nav.RotateLeft, O.Nav.RotateRight)
  look = jnp.where(goal_pitch > state.pitch, O.Nav.LookUp, O.Nav.LookDown)
  nav = jnp.where(here_flat != goal_flat, move,
                  jnp.where(turn != 0, rotate, jnp.where(goal_pitch != state.pitch, look,
                                                         O.Nav.RotateRight)))
  nav = jnp.where(found, nav, O.Nav.RotateRight)
  action = jnp.where(act_now, interact, jnp.where(finished, O.Nav.RotateRight, nav))
  return action.astype(jnp.int32), OracleState(plan_step=ostate.plan_step + act_now)
