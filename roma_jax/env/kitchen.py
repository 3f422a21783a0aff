"""The static kitchen: floor plan, fixtures' cells, surface spots, walking distances,
and the pose-indexed egocentric background (precomputed once by ray casting).

North is row 0; yaw 0..3 = N, E, S, W; world x = east, y = south, z = up (metres).
"""
from __future__ import annotations

import collections
import functools

import numpy as np

# One character per 0.5 m cell. Interior 9x9 floor (rows/cols 1..9) minus the
# partition '|' and the dining table 'D'; fixtures line the walls facing the room.
KITCHEN_MAP = (
    "#FcMcOcTcc#",
    "c.........c",
    "c.........S",
    "c.........c",
    "G..|......c",
    "c..|..D...c",
    "c.........K",
    "c.........K",
    "c.........c",
    "c.........c",
    "#ccccccccc#",
)
# The cell size the in-cell offsets of tasks.FIXTURES and task items are written for.
LAYOUT_CELL_SIZE = 0.5
H = len(KITCHEN_MAP)
W = len(KITCHEN_MAP[0])
# name: (height in m, grey level in the ego image, blocks line of sight)
CELL_KINDS = {
    ".": (0.0, 60, False), "#": (2.5, 120, True), "F": (1.8, 200, True),
    "c": (0.9, 150, False), "M": (0.9, 150, False), "O": (0.9, 150, False),
    "T": (0.9, 150, False), "S": (0.9, 140, False), "G": (0.4, 90, False),
    "|": (2.0, 110, True), "D": (0.75, 100, False), "K": (0.9, 80, False),
}
WALL_HEIGHT, WALL_SHADE, FLOOR_SHADE, CEILING_SHADE = 2.5, 120, 60, 220
COUNTER_Z = 0.92
DIRS = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]], np.int32)  # (drow, dcol) for N, E, S, W


def cell_char(r: int, c: int) -> str:
  return KITCHEN_MAP[r][c]


WALKABLE = np.array([[ch == "." for ch in row] for row in KITCHEN_MAP], bool)
OCCLUDER = np.array([[CELL_KINDS[ch][2] for ch in row] for row in KITCHEN_MAP], bool)
CELL_HEIGHT = np.array([[CELL_KINDS[ch][0] for ch in row] for row in KITCHEN_MAP], np.float32)
CELL_SHADE = np.array([[CELL_KINDS[ch][1] for ch in row] for row in KITCHEN_MAP], np.float32)


def facing_into_room(r: int, c: int) -> int:
  """Fixtures on a wall face the room: north wall faces S, east wall faces W..."""
  if r == 0:
    return 2
  if r == H - 1:
    return 0
  if c == 0:
    return 1
  if c == W - 1:
    return 3
  return 0


def cell_center(r: int, c: int, cell_size: float) -> tuple[float, float]:
  return ((c + 0.5) * cell_size, (r + 0.5) * cell_size)


# Counter cells where loose objects rest: ((row, col), name of the CounterTop or table
# object there, if the task has one). Objects are "evenly spaced around the kitchen".
SURFACE_SPOTS = (
    ((0, 2), None), ((0, 4), "CounterTop0"), ((0, 6), None), ((0, 8), None),
    ((0, 9), None), ((1, 0), None), ((3, 0), None), ((5, 0), None), ((8, 0), None),
    ((9, 0), None), ((1, 10), None), ((3, 10), "CounterTop1"), ((4, 10), None),
    ((5, 10), None), ((8, 10), None), ((9, 10), None), ((10, 1), None),
    ((10, 3), None), ((10, 5), "CounterTop2"), ((10, 7), None), ((10, 9), None),
    ((5, 6), "DiningTable"),
)
SPOT_INDEX = {cell: i for i, (cell, _) in enumerate(SURFACE_SPOTS)}


@functools.lru_cache(maxsize=None)
def path_distances() -> np.ndarray:
  """All-pairs shortest walking distance between cells (BFS; 10_000 = unreachable)."""
  n = H * W
  dist = np.full((n, n), 10_000, np.int32)
  for start in range(n):
    sr, sc = divmod(start, W)
    if not WALKABLE[sr, sc]:
      continue
    dist[start, start] = 0
    queue = collections.deque([(sr, sc)])
    while queue:
      r, c = queue.popleft()
      for dr, dc in DIRS:
        nr, nc = r + dr, c + dc
        if 0 <= nr < H and 0 <= nc < W and WALKABLE[nr, nc]:
          j = nr * W + nc
          if dist[start, j] > dist[start, r * W + c] + 1:
            dist[start, j] = dist[start, r * W + c] + 1
            queue.append((nr, nc))
  return dist


@functools.lru_cache(maxsize=None)
def ego_backgrounds(ego_size: int, hfov_deg: float, vfov_deg: float, eye_height: float,
                    cell_size: float, pitches: tuple[int, ...]) -> np.ndarray:
  """Ray-cast grey image of the static kitchen for every pose: [H*W*4*len(pitches), E, E].

  Per image column a ray marches through the grid; the first non-floor cell is drawn
  as a block of its height and shade, the outer wall behind it, the floor below and
  the ceiling above, darkened with distance. Poses on non-floor cells are rendered
  too (never used) so the table can be indexed by cell directly.
  """
  e = ego_size
  cols = (np.arange(e) + 0.5) / e - 0.5            # -0.5..0.5 across the image
  rows = 0.5 - (np.arange(e) + 0.5) / e            # +0.5 (top) .. -0.5 (bottom)
  col_ang = np.deg2rad(cols * hfov_deg)
  step = cell_size / 8
  n_steps = int(np.ceil(np.hypot(H, W) * cell_size / step))
  ts = (np.arange(n_steps) + 1) * step
  out = np.zeros((H, W, 4, len(pitches), e, e), np.float32)
  for r in range(H):
    for c in range(W):
      x0, y0 = cell_center(r, c, cell_size)
      for yaw in range(4):
        base = np.deg2rad(90.0 * yaw)
        ang = base + col_ang                                  # [E] heading of each column
        dx, dy = np.sin(ang), -np.cos(ang)                    # yaw 0 looks to -y (north)
        px = x0 + ts[None, :] * dx[:, None]                   # [E, steps]
        py = y0 + ts[None, :] * dy[:, None]
        ci = np.floor(px / cell_size).astype(int)
        ri = np.floor(py / cell_size).astype(int)
        outside = (ci < 0) | (ci >= W) | (ri < 0) | (ri >= H)
        rc, cc = np.clip(ri, 0, H - 1), np.clip(ci, 0, W - 1)
        kind_h = np.where(outside, WALL_HEIGHT, CELL_HEIGHT[rc, cc])
        kind_s = np.where(outside, WALL_SHADE, CELL_SHADE[rc, cc])
        own = (rc == r) & (cc == c) & ~outside
        solid = (kind_h > 0) & ~own
        first = np.argmax(solid, axis=1)                      # first obstacle per column
        d_hit = ts[first] * np.cos(col_ang)                    # perpendicular distance
        h_hit = kind_h[np.arange(e), first]
        s_hit = kind_s[np.arange(e), first]
        wall_hit = np.argmax(outside | OCCLUDER[rc, cc] & ~own, axis=1)
        d_wall = ts[wall_hit] * np.cos(col_ang)
        for pi, pitch in enumerate(pitches):
          elev = np.deg2rad(pitch + rows * vfov_deg)          # [E] elevation of each row
          tan = np.tan(elev)[:, None]                         # [rows, 1]
          z_at_hit = eye_height + d_hit[None, :] * tan        # ray height at obstacle
          z_at_wall = eye_height + d_wall[None, :] * tan
          fade_hit = 1.0 / (1.0 + 0.15 * d_hit[None, :])
          fade_wall = 1.0 / (1.0 + 0.15 * d_wall[None, :])
          img = np.where(z_at_hit <= h_hit[None, :], s_hit[None, :] * (0.6 + 0.4 * fade_hit),
                         np.where(z_at_wall <= WALL_HEIGHT, WALL_SHADE * (0.6 + 0.4 * fade_wall),
                                  CEILING_SHADE))
          # Floor where the ray reaches the ground before the obstacle.
          d_floor = np.where(tan < 0, eye_height / np.maximum(-tan, 1e-6), np.inf)
          floor = (tan < 0) & (d_floor < d_hit[None, :])
          img = np.where(floor, FLOOR_SHADE * (0.7 + 0.3 / (1.0 + 0.3 * d_floor)), img)
          out[r, c, yaw, pi] = img
  return np.clip(out, 0, 255).astype(np.uint8).reshape(H * W * 4 * len(pitches), e, e)


@functools.lru_cache(maxsize=None)
def line_of_sight_table(samples_per_cell: int = 8) -> np.ndarray:
  """los[agent_cell, object_cell]: the straight line between the two cell centres
  crosses no wall or tall fixture (the object's own cell excepted). [H*W, H*W] bool."""
  centers = (np.stack(np.meshgrid(np.arange(W), np.arange(H)), -1)
             .reshape(-1, 2) + 0.5)  # (col, row) + 0.5 in cell units
  n = centers.shape[0]
  k = samples_per_cell * max(H, W)
  ts = (np.arange(k) + 0.5) / k
  pts = centers[:, None, None, :] + ts[None, None, :, None] * (
      centers[None, :, None, :] - centers[:, None, None, :])          # [n, n, k, 2]
  cols = np.clip(np.floor(pts[..., 0]).astype(int), 0, W - 1)
  rows = np.clip(np.floor(pts[..., 1]).astype(int), 0, H - 1)
  flat = rows * W + cols
  occ = OCCLUDER.reshape(-1)[flat]
  target = np.arange(n)[None, :, None]
  source = np.arange(n)[:, None, None]
  return ~np.any(occ & (flat != target) & (flat != source), axis=2)
