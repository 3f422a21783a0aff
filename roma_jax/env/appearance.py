"""The `varied` patch appearance: continuous variation, so recognition must be learned.

In AI2-THOR no two crops of an object are equal. Here every patch is drawn analytically
from parameters that vary continuously (docs/environment.md, "Appearance"):

- per type (fixed): a silhouette (a superellipse |x|^p + |y|^p < 1 of its own exponent
  and aspect, maybe with a hole), a stripe texture of its own orientation and
  frequency, and a side feature at its own height; any two types differ in at least
  two of these cues (`STYLE_CUES`). The type is told by shape and texture, never by a
  grey level;
- per instance and episode (`draw_look`, at reset): shade 60-220 and texture contrast
  drawn from one distribution for every type, the texture's phase, and a continuous
  yaw of the object (so the viewpoint is continuous, not four sprites);
- per episode: lighting gain and bias;
- per step (the step's key): the detector box's position and size, background clutter;
- from the geometry: viewing angle (width, mirror, the side feature's position), pitch
  (height), distance (size, and texture contrast fading as resolution drops), crops cut
  at the view's edge, partial occlusion by a nearer object, and the supporting surface's
  (or receptacle's) look as background;
- states as patterns in the object's own frame, so they move and scale with it, and
  relative to the object's own shade: cooked (a crust of dark and light spots), dirty
  (speckle), sliced (a cut line), filled (a light band for water, a dark one for
  coffee), open (a dark door band), on (a light), contents (the first content's own
  silhouette and shade).

Every per-pixel term is separable or nearly so: per slot, vectors along x and y are
computed once (P values each) and combined per pixel with a few adds and compares,
which keeps 1024 environments at 16x16 patches fast on a CPU.
"""
from __future__ import annotations

import itertools

import numpy as np
import jax
import jax.numpy as jnp

from roma_jax.env import objects as O
from roma_jax.env.types import LOOK_DIM


# The cues a type is told by, each with values a 16x16 crop keeps apart under the
# viewpoint, distance and box jitter (the back view mirrors x, so a 45 and a 135 degree
# texture look alike, and the view's width and pitch stretch the aspect by up to 1.8x):
# (values, weight in the distance between two types).
STYLE_CUES = dict(
    exponent=((1.0, 2.0, 8.0), 1.0),            # diamond, ellipse, box
    hole=((0.0, 0.55), 1.0),                     # hole's half-width, fraction of the object's
    angle=((0.0, 90.0, 45.0), 1.0),              # texture orientation, degrees
    freq=((1.0, 2.5), 0.7),                      # texture cycles across the object
    aspect=((0.6, 1.6), 0.5),                    # height / width
    feature_y=((-0.35, 0.0, 0.35), 0.5))         # side feature's height, object frame
MIN_STYLE_DISTANCE = 1.5   # any two types differ in a strong cue and another, or in three


def _type_styles() -> np.ndarray:
  """[NUM_TYPES, 6]: exponent p, aspect (height / width), hole (threshold on
  |x|^p + |y|^p), texture angle (rad), texture frequency (cycles across the object),
  side-feature height. Any two types are MIN_STYLE_DISTANCE apart in STYLE_CUES."""
  values = [v for v, _ in STYLE_CUES.values()]
  weight = np.array([w for _, w in STYLE_CUES.values()])
  codes = np.array(list(itertools.product(*[range(len(v)) for v in values])))
  rng = np.random.default_rng(66)
  picked = []
  for i in rng.permutation(len(codes)):     # greedy; seed 66 fills all 32 at once
    if all(((codes[i] != codes[j]) * weight).sum() >= MIN_STYLE_DISTANCE for j in picked):
      picked.append(i)
    if len(picked) == O.NUM_TYPES:
      break
  assert len(picked) == O.NUM_TYPES, "STYLE_CUES cannot keep the types apart"
  rows = []
  for i in picked:
    e, h, g, f, a, fy = (v[c] for v, c in zip(values, codes[i]))
    rows.append((e, a, h ** e, np.deg2rad(g), f, fy))   # hole: threshold on r
  return np.array(rows, np.float32)


STYLES = _type_styles()
SHADE_RANGE = (60.0, 220.0)      # per-instance shade, the same for every type
CONTRAST_RANGE = (0.25, 0.5)     # per-instance texture amplitude (fraction of shade)
YAW_JITTER = 45.0                # degrees: an object's yaw is facing * 90 + U(-45, 45)
GAIN_RANGE = (0.7, 1.3)          # per-episode lighting
HAND_RANGE = (110.0, 230.0)      # per-episode shade of the hand behind a held object
BIAS_RANGE = (-25.0, 25.0)
BOX_SHIFT = 0.15                 # per-step box centre jitter, fraction of the half-patch
BOX_SCALE = (0.8, 1.1)           # per-step box size jitter
CLUTTER_P = 0.4                  # chance of a background clutter blob per patch per step
NUM_JITTER = 8                   # per-slot per-step random numbers
FAR = 1e3                        # an offset that moves a pattern out of the patch


def draw_look(key, num_objects: int):
  """Per-object look [N, LOOK_DIM] and lighting (gain, bias, hand shade) [3] for one
  episode."""
  k1, k2 = jax.random.split(key)
  u = jax.random.uniform(k1, (num_objects, LOOK_DIM))
  lo = jnp.array([SHADE_RANGE[0], CONTRAST_RANGE[0], 0.0, -YAW_JITTER])
  hi = jnp.array([SHADE_RANGE[1], CONTRAST_RANGE[1], 2 * np.pi, YAW_JITTER])
  look = lo + u * (hi - lo)
  v = jax.random.uniform(k2, (3,))
  lo = jnp.array([GAIN_RANGE[0], BIAS_RANGE[0], HAND_RANGE[0]])
  hi = jnp.array([GAIN_RANGE[1], BIAS_RANGE[1], HAND_RANGE[1]])
  light = lo + v * (hi - lo)
  return look, light


def step_jitter(key, num_slots: int):
  """Per-slot uniforms in [0, 1) for this step's box and clutter: [N_max, NUM_JITTER]."""
  return jax.random.uniform(key, (num_slots, NUM_JITTER))


def _shape_terms(x, p):
  """|x|^p for a per-slot vector x [N, P] and exponent p [N] in {1, 2, 4, 8}: products
  and selects only (exp / log on XLA:CPU cost ~4 ns a value, most of a step)."""
  a = jnp.abs(x)
  a2 = a * a
  a4 = a2 * a2
  q = p[:, None]
  return jnp.where(q < 1.5, a, jnp.where(q < 3.0, a2, jnp.where(q < 6.0, a4, a4 * a4)))


def _sin(t):
  """sin(t) to 0.1% (parabolic approximation with one correction): arithmetic only."""
  u = t * (0.5 / np.pi)
  u = u - jnp.floor(u + 0.5)                    # [-0.5, 0.5): one period
  y = 8.0 * u * (1.0 - 2.0 * jnp.abs(u))
  return y * (0.775 + 0.225 * jnp.abs(y))


def _cos(t):
  return _sin(t + 0.5 * np.pi)


def render_patches(config, info: dict) -> jnp.ndarray:
  """uint8 [N_max, P, P, 1] patches from per-slot render info (core._slot_info)."""
  p = config.patch_size
  grid = (jnp.arange(p, dtype=jnp.float32) + 0.5) / p * 2 - 1      # [-1, 1] across
  jit = info["jitter"]
  style = jnp.asarray(STYLES)[info["type"]]                          # [N, 6]
  expo, aspect, hole, angle, freq, feat_y = (style[:, i] for i in range(6))
  # Viewpoint: the angle between the object's own front and the direction to the eye.
  theta = jnp.deg2rad(info["view_deg"])
  cos_t, sin_t = jnp.cos(theta), jnp.sin(theta)
  width = 0.55 + 0.45 * jnp.abs(cos_t)             # side views are narrower
  mirror = jnp.where(cos_t < 0, -1.0, 1.0)          # the back view is mirrored
  height = 0.75 + 0.25 * jnp.cos(jnp.deg2rad(info["elev_rel"]))   # seen from above: flatter
  # The box: size falls with distance, jitters per step; its centre jitters and moves
  # off-centre when the object is cut by the view's edge.
  size = jnp.clip(1.05 - 0.12 * info["dist"], 0.55, 1.0) * (
      BOX_SCALE[0] + (BOX_SCALE[1] - BOX_SCALE[0]) * jit[:, 0])
  cx = BOX_SHIFT * (2 * jit[:, 1] - 1) + info["cut_x"]
  cy = BOX_SHIFT * (2 * jit[:, 2] - 1) + info["cut_y"]
  sx = size * width * jnp.minimum(1.0, 1.0 / aspect)
  sy = size * height * jnp.minimum(1.0, aspect)
  X = mirror[:, None] * (grid[None, :] - cx[:, None]) / sx[:, None]   # [N, P] object frame
  Y = (grid[None, :] - cy[:, None]) / sy[:, None]
  # Every periodic or power term is taken on per-slot vectors [N, P]; the barrier keeps
  # XLA from fusing them into the per-pixel loops (P times the work).
  wx = np.pi * freq * jnp.cos(angle)
  wy = np.pi * freq * jnp.sin(angle)
  ax = wx[:, None] * X + info["phase"][:, None]
  ay = wy[:, None] * Y
  cstyle = jnp.asarray(STYLES)[jnp.maximum(info["child_type"], 0)]
  cxv, cyv = X / 0.45, (Y - 0.3) / 0.45
  f = lambda flag: flag.astype(jnp.float32)[:, None]
  off = lambda flag: FAR * (1.0 - f(flag))         # moves a state's pattern out of sight
  # A side feature (handle, label) whose horizontal place follows the viewing angle.
  fx = 0.55 * sin_t
  clx, cly = 2 * jit[:, 3] - 1, 2 * jit[:, 4] - 1
  clr = (0.25 + 0.35 * jit[:, 5]) * (jit[:, 6] < CLUTTER_P)
  liquid = info["liquid"]
  # Per-slot vectors [N, P]; each state's flag is folded into its vector, so a pixel
  # pays a multiply-add and a compare per pattern.
  vec = dict(
      gx=_shape_terms(X, expo), gy=_shape_terms(Y, expo),
      sx=_sin(ax), cx=_cos(ax), sy=_sin(ay), cy=_cos(ay),
      fx=55.0 * (jnp.abs(X - fx[:, None]) < 0.18), fy=1.0 * (jnp.abs(Y - feat_y[:, None]) < 0.25),
      px=_cos(7.0 * X + info["phase"][:, None]) * f(info["cooked"]),
      py=_cos(7.0 * Y + 2.0 * info["phase"][:, None]),
      hx=_sin(X * 37.1 + 1.3) * _sin(X * 11.7) * f(info["dirty"]),
      hy=_sin(Y * 29.3 + 0.7) * _sin(Y * 13.1),
      cutx=X + off(info["sliced"]), cuty=Y,
      band=(Y > 0.3) & (liquid > 0)[:, None],
      door=(jnp.abs(X + 0.1) < 0.16) & info["open"][:, None],
      lx=(X > 0.45) & info["on"][:, None], ly=Y < -0.45,
      kx=_shape_terms(cxv, cstyle[:, 0]) + off(info["child_type"] >= 0),
      ky=_shape_terms(cyv, cstyle[:, 0]),
      clx=(grid[None, :] - clx[:, None]) ** 2, cly=(grid[None, :] - cly[:, None]) ** 2,
      ox=(grid[None, :] - info["occ_x"][:, None]) ** 2 + off(info["occ"]),
      oy=(grid[None, :] - info["occ_y"][:, None]) ** 2,
      bgy=(0.85 + 0.15 * grid)[None, :] * info["surface"][:, None])
  vec = jax.lax.optimization_barrier(vec)
  v = lambda name: vec[name][:, None, :]            # along x (columns)
  w = lambda name: vec[name][:, :, None]            # along y (rows)
  c = lambda a: a[:, None, None]
  r = v("gx") + w("gy")                             # [N, Py, Px]
  inside = (r < 1.0) & (r >= c(hole))
  # Stripes of the type's orientation and frequency, phase per instance; contrast fades
  # with distance (a far object has fewer pixels in the original image).
  tex = v("sx") * w("cy") + v("cx") * w("sy")
  amp = info["contrast"] * jnp.exp(-info["dist"] / 5.0)
  obj = c(info["shade"]) * (1.0 + c(amp) * tex) + v("fx") * w("fy")
  # States, in the object frame, as patterns that keep the mean grey level (shades
  # overlap, so a grey level would be a weak cue anyway, and a linear read-out of a
  # mean is what the probes must not find): cooked shows a crust of dark and light
  # spots, dirt a dark-and-light speckle.
  obj = obj * (1.0 + 0.55 * v("px") * w("py"))
  obj = jnp.where(v("hx") * w("hy") > 0.12, 0.45 * obj, obj * c(1.0 + 0.12 * info["dirty"]))
  obj = jnp.where(jnp.abs(v("cutx") - w("cuty")) < 0.14, 250.0, obj)
  obj = jnp.where(w("band"), jnp.where(c(liquid == O.LIQUID_WATER), 0.6 * obj + 100.0,
                                        0.3 * obj), obj)
  obj = jnp.where(v("door"), 0.3 * obj, obj)
  obj = jnp.where(v("lx") & w("ly"), 0.5 * obj + 128.0, obj)
  # The first content's own silhouette at 0.45 scale in the lower middle, its own shade.
  cr = v("kx") + w("ky")
  child_shade = jnp.where(info["child_cooked"], 0.6, 1.0) * info["child_shade"]
  obj = jnp.where((cr < 1.0) & (cr >= c(cstyle[:, 2])), c(child_shade), obj)
  # Background: the supporting surface or receptacle, shaded top to bottom, and clutter.
  bg = jnp.where(v("clx") + w("cly") < c(clr ** 2), c(40.0 + 180.0 * jit[:, 7]), w("bgy"))
  img = jnp.where(inside, obj, bg)
  # Partial occlusion: the nearest overlapping nearer object, as a disc of its shade.
  img = jnp.where(v("ox") + w("oy") < c(info["occ_r"] ** 2), c(info["occ_shade"]), img)
  valid = info["valid"].astype(jnp.float32)
  img = img * c(info["gain"] * valid) + c(info["bias"] * valid)
  return jnp.clip(img, 0, 255).astype(jnp.uint8)[..., None]
