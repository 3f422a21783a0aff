"""Instance generator: a task spec (`roma_jax.env.tasks`) -> the traced `EnvParams`.

Builds the object table (fixtures, items, pre-allocated slice slots), the surface spots
that randomised layouts draw from, the oracle's plan as arrays, the render assets and
the reset cache (the first observation of the fixed layout from every spawn cell, made
with `core.build_reset_cache`). Apart from the dynamics in `core`, as Jumanji's
generators are.
"""
from __future__ import annotations

import functools
from typing import Union

import jax
import jax.numpy as jnp
import numpy as np

from roma_jax.env import core
from roma_jax.env import kitchen
from roma_jax.env import objects as O
from roma_jax.env import render
from roma_jax.env import tasks
from roma_jax.env.types import EnvConfig, EnvParams, NO_PARENT, ObjectTable

Cell = tasks.Cell


def _spot_surface(cell: Cell) -> tuple[float, float]:
  ch = kitchen.cell_char(*cell)
  return tasks.SURFACE_Z.get(ch, kitchen.COUNTER_Z), float(kitchen.CELL_SHADE[cell])


def _item_offset(i: int) -> tuple[float, float]:
  """Spread of a loose object within its counter cell (layout units, up to 0.1)."""
  return (((i * 7) % 5 - 2) * 0.05, ((i * 3) % 5 - 2) * 0.05)


# Inside a receptacle an object sits at its receptacle's position plus its own offset
# (core.world_positions), and offsets add up along a chain (burner -> pot -> potato slice).
# Half the loose spread, pots and pans centred on what holds them, and slices within 3 cm
# of their source keep every chain inside the fixture's cell: at 0.25 m cells the worst, a
# slice in a pot on a burner 6 cm off centre, reaches 0.115 of the 0.125 m half cell
# (tests/test_env_core.py checks the bound).
INNER_SPREAD = 0.5
CENTRED = (O.ObjType.Pot, O.ObjType.Pan)
SLICE_SPREAD = 0.3  # times _item_offset, in metres: a slice's own size, not scaled


def _inner_offset(t, loose: tuple[float, float]) -> tuple[float, float]:
  if t in CENTRED:
    return (0.0, 0.0)
  return (INNER_SPREAD * loose[0], INNER_SPREAD * loose[1])


def build_object_table(spec: tasks.TaskSpec, capacity: int, cell_size: float):
  """Returns (ObjectTable as NumPy arrays, movable mask, names -> index).

  Offsets inside a cell are written for kitchen.LAYOUT_CELL_SIZE and scale with cell_size,
  so every object stays inside its cell whatever the cell size.
  """
  rows: list[dict] = []
  names: dict[str, int] = {}
  scale = cell_size / kitchen.LAYOUT_CELL_SIZE

  def scaled(off):
    return (off[0] * scale, off[1] * scale)

  def add(name, t, pos, off, facing, surface, parent, **kw):
    idx = len(rows)
    rows.append(dict(alive=True, obj_type=int(t), base_pos=pos, offset=off, facing=facing,
                     surface=surface, parent=parent, is_open=False, is_on=False, sliced=False,
                     cooked=False, liquid=O.LIQUID_NONE, dirty=False, broken=False,
                     temperature=O.ROOM, slice_of=-1, controls=-1, movable=False) | kw)
    if name is not None:
      names[name] = idx
    return idx

  for fname in spec.fixtures:
    t, cell, z, off, _ = tasks.FIXTURES[fname]
    off = scaled(off)
    x, y = kitchen.cell_center(*cell, cell_size)
    add(fname, t, (x + off[0], y + off[1], z), (0.0, 0.0), kitchen.facing_into_room(*cell),
        float(kitchen.CELL_SHADE[cell]), NO_PARENT, is_open=fname in spec.open_at_start)
  for fname in spec.fixtures:
    ctrl = tasks.FIXTURES[fname][4]
    if ctrl is not None:
      if ctrl not in names:
        raise ValueError(f"task {spec.name}: {fname} controls {ctrl}, which is absent")
      rows[names[fname]]["controls"] = names[ctrl]

  for it in spec.items:
    i = len(rows)
    loose = scaled(it.offset if it.offset is not None else _item_offset(i))
    off = _inner_offset(it.obj_type, loose)
    facing = (i * 3) % 4
    if isinstance(it.where, str):
      parent = names[it.where]
      add(it.name, it.obj_type, (0.0, 0.0, 0.0), off, facing, 0.0, parent, dirty=it.dirty)
    else:
      spot = kitchen.SPOT_INDEX.get(tuple(it.where))
      host = kitchen.SURFACE_SPOTS[spot][1] if spot is not None else None
      z, shade = _spot_surface(it.where)
      x, y = kitchen.cell_center(*it.where, cell_size)
      parent = names[host] if host in names else NO_PARENT
      # On a counter or the table it sits at host + off (base_pos unused); loose, at its
      # loose spread (the layout before issue 66).
      add(it.name, it.obj_type, (x + loose[0], y + loose[1], z), off, facing, shade, parent,
          dirty=it.dirty, movable=spot is not None)
    if it.pre_sliced and it.obj_type not in O.SLICEABLE:
      raise ValueError(f"{it.name} is not sliceable")
    if it.num_slices is not None and not it.pre_sliced:
      raise ValueError(f"{it.name}: num_slices is for pre-sliced items")

  # Pre-allocated slice slots for every sliceable object (challenge B: slicing adds objects).
  for src in range(len(rows)):
    t = O.ObjType(rows[src]["obj_type"])
    if t in O.SLICEABLE:
      slice_type, count = O.SLICEABLE[t]
      item = next((it for it in spec.items if names.get(it.name) == src), None)
      pre = item is not None and item.pre_sliced
      if pre and item.num_slices is not None:
        count = item.num_slices
      for k in range(count):
        j = len(rows)
        dx, dy = SLICE_SPREAD * np.array(_item_offset(j))
        base = rows[src]["base_pos"]
        so = rows[src]["offset"]
        add(None, slice_type, (base[0] + dx, base[1] + dy, base[2]),
            (so[0] + dx, so[1] + dy), (rows[src]["facing"] + k) % 4,
            rows[src]["surface"],
            rows[src]["parent"], alive=pre, sliced=True, slice_of=src)
      if pre:
        rows[src]["alive"] = False

  if len(rows) > capacity:
    raise ValueError(f"task {spec.name} needs {len(rows)} objects > num_objects={capacity}")
  n = capacity
  def col(key, dtype, default):
    vals = [r[key] for r in rows]
    arr = np.array(vals, dtype)
    pad_shape = (n - len(rows),) + arr.shape[1:]
    return np.concatenate([arr, np.full(pad_shape, default, dtype)])
  table = dict(
      alive=col("alive", bool, False), obj_type=col("obj_type", np.int32, 0),
      base_pos=col("base_pos", np.float32, 0.0), offset=col("offset", np.float32, 0.0),
      facing=col("facing", np.int32, 0), surface=col("surface", np.float32, 0.0),
      parent=col("parent", np.int32, NO_PARENT), is_open=col("is_open", bool, False),
      is_on=col("is_on", bool, False), sliced=col("sliced", bool, False),
      cooked=col("cooked", bool, False), liquid=col("liquid", np.int32, 0),
      dirty=col("dirty", bool, False), broken=col("broken", bool, False),
      temperature=col("temperature", np.int32, O.ROOM), slice_of=col("slice_of", np.int32, -1),
      controls=col("controls", np.int32, -1))
  return table, col("movable", bool, False), names


def make_params(task: Union[str, tasks.TaskSpec], config: EnvConfig, randomize: bool = False,
                assets=None) -> EnvParams:
  """Traced parameters of `task` (a task name, or a variant spec of a registered task, e.g.
  from `place_item`) for an environment with static `config`.

  Includes the render assets (pixels) and the reset cache: the first observation of
  the fixed layout from every spawn cell, so that auto-resets need not render.
  """
  spec = tasks.as_spec(task)
  table, movable, names = build_object_table(spec, config.num_objects, config.cell_size)
  spots = kitchen.SURFACE_SPOTS
  spot_pos, spot_parent, spot_surface = [], [], []
  for cell, host in spots:
    z, shade = _spot_surface(cell)
    x, y = kitchen.cell_center(*cell, config.cell_size)
    spot_pos.append((x, y, z))
    spot_parent.append(names.get(host, NO_PARENT) if host else NO_PARENT)
    spot_surface.append(shade)
  plan_i = np.full(tasks.PLAN_LENGTH, -1, np.int32)
  plan_t = np.full(tasks.PLAN_LENGTH, -1, np.int32)
  for k, (inter, target) in enumerate(spec.plan):
    plan_i[k] = int(inter)
    plan_t[k] = names[target] if isinstance(target, str) else -(int(target) + 1)
  if assets is None and config.pixels:
    assets = render.make_assets(config)
  params = EnvParams(
      task_id=jnp.int32(tasks.TASK_NAMES.index(spec.name)),
      init_objects=ObjectTable(**{k: jnp.asarray(v) for k, v in table.items()}),
      randomize=jnp.bool_(randomize), movable=jnp.asarray(movable),
      spot_pos=jnp.asarray(np.array(spot_pos, np.float32)),
      spot_parent=jnp.asarray(np.array(spot_parent, np.int32)),
      spot_surface=jnp.asarray(np.array(spot_surface, np.float32)),
      plan_interaction=jnp.asarray(plan_i), plan_target=jnp.asarray(plan_t),
      walkable=jnp.asarray(kitchen.WALKABLE),
      line_of_sight=jnp.asarray(kitchen.line_of_sight_table()),
      spawn_mask=jnp.asarray(kitchen.WALKABLE),
      path_dist=jnp.asarray(kitchen.path_distances()),
      assets=assets)
  # Built for randomised layouts too (then unused) so that all params share one pytree
  # structure and can be stacked / vmapped together.
  return params.replace(reset_cache=_reset_cache_fn(config)(params))


@functools.lru_cache(maxsize=None)
def _reset_cache_fn(config: EnvConfig):
  return jax.jit(functools.partial(core.build_reset_cache, config))


def object_names(task: str, capacity: int = 40) -> dict[str, int]:
  """Name -> object-table index of a task's named objects (for tests and analysis)."""
  # The names and their order do not depend on the cell size.
  return build_object_table(tasks.get_task(task), capacity, kitchen.LAYOUT_CELL_SIZE)[2]
