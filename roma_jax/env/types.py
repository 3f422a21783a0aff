"""Typed pytrees and static configuration of Grid Kitchen.

`EnvConfig` is static (hashable): it fixes every array shape. `EnvParams` is traced: it
holds the task (its object table, layout and oracle plan) and the render assets, so
tasks can be vmapped. `EnvState` and `TimeStep` are what `reset` and `step` return.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import chex
import jax.numpy as jnp
from flax import struct

# Parent codes of the object table (>= 0 is the index of the containing receptacle).
NO_PARENT = -1
HELD = -2
NUM_GT_FEATURES = 14  # paper App. C.2
PITCHES = (-60, -30, 0, 30, 60)  # camera pitch in degrees; positive looks up
# Patch appearance models (docs/environment.md, "Appearance"): legacy = one sprite per
# type, view and distance band (a lookup table); varied = continuous variation per
# instance, episode and step.
APPEARANCES = ("legacy", "varied")
LOOK_DIM = 4   # per-object look drawn at reset: shade, texture contrast, phase, yaw (deg)


def checked_replace(config, **changes):
  """dataclasses.replace that names unknown fields and lists the valid ones."""
  names = sorted(f.name for f in dataclasses.fields(config))
  unknown = sorted(set(changes) - set(names))
  if unknown:
    raise ValueError(f"Unknown {type(config).__name__} field(s) {unknown}; valid fields: {names}")
  return dataclasses.replace(config, **changes)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """Static configuration: changing any field recompiles (it fixes shapes)."""
  num_objects: int = 32          # capacity of the object table (slices pre-allocated)
  max_visible: int = 20          # N_max patches reported per step, nearest first
  patch_size: int = 8            # P: patches are [N_max, P, P, 1] uint8
  ego_size: int = 16             # egocentric image is [E, E, 1] uint8
  pixels: bool = True            # False: symbolic fast path, no ego/patches
  hfov_deg: float = 90.0
  vfov_deg: float = 90.0
  eye_height: float = 1.5        # metres
  # AI2-THOR moves 0.25 m per step (its default gridSize), and the paper's 81 spawn
  # positions are 81 such grid points: a 9x9 floor of 0.25 m cells keeps the paper's
  # ratio of interaction distance to step size (1.5 m = 6 steps). With 0.5 m cells it
  # was 3 steps, and random exploration almost never carried an object to its
  # receptacle (docs/notebook/notebook.md section 10).
  cell_size: float = 0.25        # metres
  detect_threshold: float = 0.06  # apparent size (size / distance) needed to be detected
  interact_distance: float = 1.5  # metres, paper App. D.1
  max_steps: int = 500
  success_reward: float = 1.0
  step_penalty: float = -0.04
  appearance: str = "legacy"     # patch appearance model: legacy | varied (APPEARANCES)

  def __post_init__(self):
    if self.appearance not in APPEARANCES:
      raise ValueError(f"Unknown appearance {self.appearance!r}; valid appearances: "
                       f"{', '.join(APPEARANCES)}")

  @property
  def num_actions(self) -> int:
    return 8 + 8 * self.max_visible

  def replace(self, **kw) -> "EnvConfig":
    return checked_replace(self, **kw)


PRESETS = {
    # Fast CPU default: sized so 1024 parallel envs render >100K steps/s on 2 cores.
    "cpu": EnvConfig(),
    # The paper's sizes (App. D.1): 84x84 ego, 32x32 patches.
    "paper": EnvConfig(patch_size=32, ego_size=84),
    # Continuous appearance variation on 16x16 patches (8x8 is too small to carry it:
    # docs/environment.md, "Appearance").
    "varied": EnvConfig(appearance="varied", patch_size=16),
}


def get_preset(name: str, **overrides) -> EnvConfig:
  if name not in PRESETS:
    raise ValueError(f"Unknown preset {name!r}; valid presets: {sorted(PRESETS)}")
  return PRESETS[name].replace(**overrides) if overrides else PRESETS[name]


@struct.dataclass
class ObjectTable:
  """Fixed-capacity object table; every field is [num_objects] (base_pos [num_objects, 3])."""
  alive: chex.Array        # bool: exists now (slices start dead, sliced sources die)
  obj_type: chex.Array     # int32: ObjType
  base_pos: chex.Array     # float32 [N, 3]: position (x east, y south, z up) when parent == -1
  offset: chex.Array       # float32 [N, 2]: placement offset inside a receptacle
  facing: chex.Array       # int32 in 0..3 (N, E, S, W): selects the view sprite
  surface: chex.Array      # float32: grey level of the surface it rests on when parent == -1
  parent: chex.Array       # int32: receptacle index, NO_PARENT or HELD
  is_open: chex.Array      # bool
  is_on: chex.Array        # bool (toggled)
  sliced: chex.Array       # bool: this object is a slice
  cooked: chex.Array       # bool
  liquid: chex.Array       # int32: LIQUID_NONE / WATER / COFFEE
  dirty: chex.Array        # bool
  broken: chex.Array       # bool
  temperature: chex.Array  # int32: COLD / ROOM / HOT
  slice_of: chex.Array     # int32: for slice slots, the index of the object they come from
  controls: chex.Array     # int32: knob -> burner, faucet -> basin, else -1


@struct.dataclass
class RenderAssets:
  atlas: chex.Array    # uint8 [NUM_TYPES * 4 views * 3 scales, P, P]; 0 = transparent
  mini: chex.Array     # uint8 [NUM_TYPES, P, P]: miniature shown inside a receptacle
  ego_bg: chex.Array   # uint8 [H * W * 4 * 5, E, E]: static kitchen per pose


@struct.dataclass
class EnvParams:
  task_id: chex.Array         # int32 index into tasks.TASK_NAMES (selects the predicate)
  init_objects: ObjectTable
  randomize: chex.Array       # bool: sample placements over valid surfaces each episode
  movable: chex.Array         # bool [N]: placed on a surface spot when randomising
  spot_pos: chex.Array        # float32 [S, 3]
  spot_parent: chex.Array     # int32 [S]: receptacle object at the spot or -1
  spot_surface: chex.Array    # float32 [S]
  plan_interaction: chex.Array  # int32 [L]: oracle plan (-1 pads)
  plan_target: chex.Array       # int32 [L]: object index, or -(type + 1) for "any of type"
  walkable: chex.Array        # bool [H, W]
  line_of_sight: chex.Array   # bool [H*W, H*W]: clear line between two cell centres
  spawn_mask: chex.Array      # bool [H, W]: floor cells the agent spawns on
  path_dist: chex.Array       # int32 [H*W, H*W]: shortest walking distance (oracle)
  assets: Optional[RenderAssets]
  # First observations of the fixed layout for every spawn cell ([H*W, ...]); reset
  # looks them up instead of rendering (exact: a fixed layout's first observation
  # depends only on the spawn cell). None, or unused when randomize is True.
  reset_cache: Optional["ResetCache"] = None


@struct.dataclass
class Observation:
  ego: Optional[chex.Array]       # uint8 [E, E, 1] (None on the symbolic path)
  patches: Optional[chex.Array]   # uint8 [N_max, P, P, 1] (None on the symbolic path)
  patch_mask: chex.Array          # bool [N_max]: slot holds a visible object
  loc: chex.Array                 # float32 [6]: x, y, z (m), pitch, yaw, roll (degrees)
  gt_features: chex.Array         # float32 [N_max, 14]: App. C.2, for the gt agent only
  object_index: chex.Array        # int32 [N_max]: object-table index, -1 pads (analysis only)


@struct.dataclass
class ResetCache:
  observation: Observation    # leaves [H*W, ...]
  visible_idx: chex.Array     # [H*W, N_max]
  visible_mask: chex.Array
  visible_dist: chex.Array


@struct.dataclass
class EnvState:
  objects: ObjectTable
  agent_cell: chex.Array     # int32 [2]: (row, col)
  yaw: chex.Array            # int32 in 0..3 (N, E, S, W)
  pitch: chex.Array          # int32 index into PITCHES
  held: chex.Array           # int32 object index or -1
  step_count: chex.Array     # int32
  visible_idx: chex.Array    # int32 [N_max]: what each patch slot of the last observation shows
  visible_mask: chex.Array   # bool [N_max]
  visible_dist: chex.Array   # float32 [N_max]
  success: chex.Array        # bool: task predicate holds
  look: chex.Array           # float32 [N, LOOK_DIM]: per-object look of this episode
  light: chex.Array          # float32 [3]: this episode's lighting gain, bias, hand shade


@struct.dataclass
class TimeStep:
  observation: Observation
  reward: chex.Array
  terminated: chex.Array       # task completed
  truncated: chex.Array        # time limit reached (and not terminated)
  # s_{t+1} of the finished episode under auto-reset; else == observation
  final_observation: Observation
  success: chex.Array
  action_ok: chex.Array        # the interaction changed the world / the move was not blocked

  @property
  def done(self) -> chex.Array:
    return jnp.logical_or(self.terminated, self.truncated)
