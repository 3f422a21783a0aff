"""Agent-facing rendering, procedural and deterministic: a sprite atlas per type with 4
view sprites and 3 distance scales, surface backgrounds, state overlays, content
miniatures (challenge C) and the egocentric image. (The bird's-eye RGB picture for
humans is `roma_jax.env.viewer`.)

The atlas is made once with NumPy from a fixed seed; at run time a patch is two tile
gathers plus element-wise compositing, which keeps 1024 parallel environments fast.
"""
from __future__ import annotations

import numpy as np
import jax.numpy as jnp

from roma_jax.env import kitchen
from roma_jax.env import objects as O
from roma_jax.env.types import EnvConfig, RenderAssets, PITCHES

NUM_VIEWS = 4
SCALES = (1.0, 0.75, 0.5)      # object extent inside its patch, near -> far
SCALE_DIST = (1.0, 2.0)        # distance thresholds (m) between scales
MINI_SCALE = 0.45
# Shape family per type: 0 ellipse, 1 box, 2 ring, 3 diamond, 4 rounded box, 5 cross.
_SHAPE = {t: int(t) % 6 for t in O.ObjType}


def _sprite(t: int, view: int, scale: float, p: int) -> np.ndarray:
  """Grey sprite of type t seen from `view` (0 front, 1 left, 2 back, 3 right); 0 = transparent."""
  rng = np.random.default_rng(1000 + t)       # per-type texture, fixed
  freqs = rng.uniform(1.0, 4.0, size=(3, 2))
  phases = rng.uniform(0, 2 * np.pi, size=3)
  v = (np.arange(p) + 0.5) / p * 2 - 1
  yy, xx = np.meshgrid(v, v, indexing="ij")
  # Side views are narrower, the back view is mirrored and shifted: challenge A.
  aspect = (1.0, 0.6, 0.9, 0.6)[view]
  mirror = -1.0 if view == 2 else 1.0
  x = mirror * xx / (scale * aspect)
  y = yy / scale
  shape = _SHAPE[O.ObjType(t)]
  if shape == 0:
    inside = x ** 2 + y ** 2 < 0.85
  elif shape == 1:
    inside = (np.abs(x) < 0.8) & (np.abs(y) < 0.7)
  elif shape == 2:
    rr = x ** 2 + y ** 2
    inside = (rr < 0.85) & (rr > 0.2)
  elif shape == 3:
    inside = np.abs(x) + np.abs(y) < 0.95
  elif shape == 4:
    inside = (np.abs(x) ** 3 + np.abs(y) ** 3) < 0.6
  else:
    inside = ((np.abs(x) < 0.3) & (np.abs(y) < 0.9)) | ((np.abs(x) < 0.9) & (np.abs(y) < 0.3))
  tex = sum(np.sin(freqs[k, 0] * np.pi * x + freqs[k, 1] * np.pi * y + phases[k] + view)
            for k in range(3)) / 3.0
  # A view-dependent feature (handle, label...) on one side of the object.
  feature = (np.abs(x - (0.55, -0.2, -0.55, 0.2)[view]) < 0.15) & (np.abs(y) < 0.3)
  grey = O.SHADE[t] * (0.75 + 0.25 * tex) + np.where(feature, 60.0, 0.0)
  return np.where(inside, np.clip(grey, 1, 255), 0).astype(np.uint8)


def make_assets(config: EnvConfig) -> RenderAssets:
  p = config.patch_size
  atlas = np.stack([_sprite(t, v, s, p) for t in range(O.NUM_TYPES)
                    for v in range(NUM_VIEWS) for s in SCALES])
  mini = np.zeros((O.NUM_TYPES, p, p), np.uint8)
  for t in range(O.NUM_TYPES):
    small = _sprite(t, 0, MINI_SCALE, p)
    # Shift the miniature down a little: contents sit inside / on top of the receptacle.
    shift = p // 8
    mini[t, shift:] = small[: p - shift]
  ego_bg = kitchen.ego_backgrounds(config.ego_size, config.hfov_deg, config.vfov_deg,
                                   config.eye_height, config.cell_size, PITCHES)
  return RenderAssets(atlas=jnp.asarray(atlas), mini=jnp.asarray(mini),
                      ego_bg=jnp.asarray(ego_bg))


def _overlay_masks(p: int):
  v = (np.arange(p) + 0.5) / p
  yy, xx = np.meshgrid(v, v, indexing="ij")
  rng = np.random.default_rng(7)
  return dict(
      bottom=yy > 0.62,                                   # liquid level
      light=(xx > 0.78) & (yy < 0.22),                    # "on" indicator
      door=(xx > 0.3) & (xx < 0.5),                       # open door: dark interior, inside
                                                          # the sprite at every scale
      speckle=rng.random((p, p)) < 0.3,                   # dirt
      cut=np.abs(xx - yy) < 0.08,                         # slice cut line
      shade=0.85 + 0.3 * yy,                              # vertical shading of the background
  )


def render_patches(config: EnvConfig, assets: RenderAssets, info: dict) -> jnp.ndarray:
  """uint8 [N_max, P, P, 1] patches from per-slot render info (see core._slot_info)."""
  p = config.patch_size
  m = {k: jnp.asarray(v) for k, v in _overlay_masks(p).items()}
  scale = jnp.searchsorted(jnp.asarray(SCALE_DIST), info["dist"])
  tile = (info["type"] * NUM_VIEWS + info["view"]) * len(SCALES) + scale
  sprite = assets.atlas[tile].astype(jnp.float32)               # [N, P, P]
  alpha = sprite > 0
  bg = info["surface"][:, None, None] * m["shade"][None]
  obj = sprite
  obj = jnp.where(info["cooked"][:, None, None], obj * 0.55, obj)
  obj = jnp.where(info["dirty"][:, None, None] & m["speckle"], obj * 0.45, obj)
  obj = jnp.where(info["sliced"][:, None, None] & m["cut"], 250.0, obj)
  liquid = info["liquid"][:, None, None]
  obj = jnp.where((liquid > 0) & m["bottom"], jnp.where(liquid == O.LIQUID_WATER, 235.0, 25.0), obj)
  obj = jnp.where(info["open"][:, None, None] & m["door"], 15.0, obj)
  img = jnp.where(alpha, obj, bg)
  # Miniature of the first content (e.g. the bread slice inside the toaster).
  has_child = info["child_type"] >= 0
  mini = assets.mini[jnp.maximum(info["child_type"], 0)].astype(jnp.float32)
  mini = jnp.where(info["child_cooked"][:, None, None], mini * 0.55, mini)
  img = jnp.where(has_child[:, None, None] & (mini > 0), mini, img)
  img = jnp.where(info["on"][:, None, None] & m["light"], 255.0, img)
  img = jnp.where(info["valid"][:, None, None], img, 0.0)
  return jnp.clip(img, 0, 255).astype(jnp.uint8)[..., None]


def render_ego(config: EnvConfig, assets: RenderAssets, pose_index, info: dict) -> jnp.ndarray:
  """uint8 [E, E, 1]: the static kitchen for this pose with the visible objects drawn
  as discs (nearest on top) of their type's shade and state."""
  e = config.ego_size
  bg = assets.ego_bg[pose_index].astype(jnp.float32)
  grid = (jnp.arange(e, dtype=jnp.float32) + 0.5)
  sx, sy, rad = info["screen_x"] * e, info["screen_y"] * e, info["screen_r"] * e
  d2 = ((grid[None, None, :] - sx[:, None, None]) ** 2
        + (grid[None, :, None] - sy[:, None, None]) ** 2)
  cover = (d2 <= rad[:, None, None] ** 2) & info["valid"][:, None, None]     # [N, E, E]
  # The varied appearance draws each object in its own shade (not its type's) and
  # lights the whole image with the episode's gain and bias.
  shade = info["ego_shade"] if "ego_shade" in info else jnp.asarray(O.SHADE)[info["type"]]
  shade = jnp.where(info["cooked"], shade * 0.55, shade)
  shade = jnp.where(info["on"], jnp.minimum(shade + 50.0, 255.0), shade)
  # Painter's algorithm, farthest slot first so the nearest ends on top. Unrolled
  # selects fuse into one loop; a per-pixel gather of the winning slot was far slower.
  img = bg
  for k in reversed(range(cover.shape[0])):
    img = jnp.where(cover[k], shade[k], img)
  if "ego_gain" in info:
    img = img * info["ego_gain"] + info["ego_bias"]
  return jnp.clip(img, 0, 255).astype(jnp.uint8)[..., None]
