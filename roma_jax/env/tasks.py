"""The tasks of paper App. D.2 (and App. E's no-transport variants) on Grid Kitchen.

A task is data: which fixtures and objects exist (task objects, their receptacles and
the paper's distractor types), where they start and in which state, a success
predicate over the object table, and a scripted plan for the oracle. `make_params`
turns a task into the traced `EnvParams`, so tasks can be vmapped like seeds.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Optional, Union

import jax
import jax.numpy as jnp
import numpy as np

from roma_jax.env import kitchen
from roma_jax.env import objects as O
from roma_jax.env.objects import Interaction as I
from roma_jax.env.objects import ObjType as T
from roma_jax.env.types import EnvConfig, EnvParams, NO_PARENT, ObjectTable

Cell = tuple[int, int]

# Fixtures: name -> (type, cell, z, (dx, dy) offset in metres, controls)
FIXTURES = {
    "Fridge": (T.Fridge, (0, 1), 1.0, (0.0, 0.0), None),
    "Microwave": (T.Microwave, (0, 3), 1.1, (0.0, 0.0), None),
    "CoffeeMachine": (T.CoffeeMachine, (0, 5), 1.05, (0.0, 0.0), None),
    "Toaster": (T.Toaster, (0, 7), 1.0, (0.0, 0.0), None),
    "CounterTop0": (T.CounterTop, (0, 4), 0.9, (0.0, 0.0), None),
    "CounterTop1": (T.CounterTop, (3, 10), 0.9, (0.0, 0.0), None),
    "CounterTop2": (T.CounterTop, (10, 5), 0.9, (0.0, 0.0), None),
    "Sink": (T.Sink, (2, 10), 0.85, (0.05, 0.0), None),
    "SinkBasin": (T.SinkBasin, (2, 10), 0.82, (-0.05, 0.0), None),
    "Faucet": (T.Faucet, (2, 10), 1.05, (0.18, 0.0), "SinkBasin"),
    "DiningTable": (T.DiningTable, (5, 6), 0.75, (0.0, 0.0), None),
    "GarbageCan": (T.GarbageCan, (4, 0), 0.2, (0.0, 0.0), None),
    **{f"StoveBurner{i}": (T.StoveBurner, (6 + i // 2, 10), 0.92,
                           (0.05, -0.12 + 0.24 * (i % 2)), None) for i in range(4)},
    **{f"StoveKnob{i}": (T.StoveKnob, (6 + i // 2, 10), 0.8,
                         (-0.22, -0.12 + 0.24 * (i % 2)), f"StoveBurner{i}") for i in range(4)},
}
STOVE = [f"StoveBurner{i}" for i in range(4)] + [f"StoveKnob{i}" for i in range(4)]
SINK = ["Faucet", "Sink", "SinkBasin"]
COUNTERS = ["CounterTop0", "CounterTop1", "CounterTop2"]
APPLIANCES = ["DiningTable", "Microwave", "CoffeeMachine", "Fridge"]
STOVE_TOP = {"pot": ((6, 10), (0.05, -0.12)), "pan": ((7, 10), (0.05, 0.12))}
SURFACE_Z = {"c": kitchen.COUNTER_Z, "M": kitchen.COUNTER_Z, "O": kitchen.COUNTER_Z,
             "T": kitchen.COUNTER_Z, "S": kitchen.COUNTER_Z, "K": 0.95, "D": 0.77, "G": 0.4}


@dataclasses.dataclass(frozen=True)
class Item:
  name: str
  obj_type: T
  where: Union[Cell, str]        # a surface cell, or the name of the receptacle it starts in
  dirty: bool = False
  pre_sliced: bool = False       # starts as its slices (e.g. toast_bread's bread)
  offset: Optional[tuple[float, float]] = None


@dataclasses.dataclass(frozen=True)
class TaskSpec:
  name: str
  description: str
  challenges: str
  fixtures: tuple[str, ...]
  items: tuple[Item, ...]
  plan: tuple[tuple[I, Union[str, T]], ...]   # oracle: (interaction, object name or any-of-type)
  open_at_start: tuple[str, ...] = ()


def _common(*names: str, **where) -> tuple[Item, ...]:
  """Distractor items at their usual places (overridable by keyword)."""
  places = dict(Plate=(10, 3), Bread=(0, 9), Egg=(8, 0), Cup=(9, 10), Tomato=(5, 0),
                Knife=(10, 7), Mug=(1, 0), Spatula=(9, 0), DishSponge=(1, 0),
                Lettuce=(10, 9), Apple=(4, 10), Potato=(8, 10), Bowl=(10, 1))
  places.update(where)
  out = []
  for n in names:
    if n in ("Pot", "Pan"):
      cell, off = STOVE_TOP[n.lower()]
      out.append(Item(n, T[n], where.get(n, cell), offset=None if n in where else off))
    else:
      out.append(Item(n, T[n], places[n]))
  return tuple(out)


def _replace(items, **changes) -> tuple[Item, ...]:
  return tuple(dataclasses.replace(it, **changes[it.name]) if it.name in changes else it
               for it in items)


DISTRACT = ("Plate", "Bread", "Egg", "Cup", "Pot", "Pan", "Tomato", "Knife")
_TASK_LIST = [
    TaskSpec("make_coffee", "Put the mug in the coffee machine and turn it on.", "A, C",
             tuple(APPLIANCES), _common(*DISTRACT, "Mug", Mug=(10, 9)),
             ((I.Pickup, "Mug"), (I.Put, "CoffeeMachine"), (I.ToggleOn, "CoffeeMachine"))),
    TaskSpec("clean_bowl", "Put the dirty bowl in the sink basin and turn on the faucet.",
             "A, C", tuple(COUNTERS + SINK + APPLIANCES),
             _replace(_common("Bread", "Egg", "Cup", "Pot", "Tomato", "DishSponge", "Knife",
                              "Bowl"), Bowl=dict(dirty=True)),
             ((I.Pickup, "Bowl"), (I.Put, "SinkBasin"), (I.ToggleOn, "Faucet"))),
    TaskSpec("tomato_in_garbage", "Put the tomato in the garbage can.", "A",
             tuple(APPLIANCES + ["GarbageCan"]), _common(*DISTRACT, Tomato=(9, 10), Cup=(10, 9)),
             ((I.Pickup, "Tomato"), (I.Put, "GarbageCan"))),
    TaskSpec("lettuce_in_fridge", "Put the lettuce in the (open) fridge.", "A",
             tuple(APPLIANCES), _common(*DISTRACT, "Lettuce"),
             ((I.Pickup, "Lettuce"), (I.Put, "Fridge")), open_at_start=("Fridge",)),
    TaskSpec("slice_bread", "Pick up the knife and slice the bread.", "A",
             tuple(COUNTERS + APPLIANCES), _common(*DISTRACT, Bread=(3, 10)),
             ((I.Pickup, "Knife"), (I.Slice, "Bread"))),
    TaskSpec("slice_lettuce_tomato", "Pick up the knife; slice the lettuce and the tomato.",
             "A, B", tuple(COUNTERS + APPLIANCES),
             _common(*DISTRACT, "Spatula", "Lettuce", Tomato=(5, 6), Lettuce=(5, 6)),
             ((I.Pickup, "Knife"), (I.Slice, "Lettuce"), (I.Slice, "Tomato"))),
    TaskSpec("slice_lettuce_apple_potato",
             "Pick up the knife; slice the lettuce, the apple and the potato.", "A, B",
             tuple(COUNTERS + APPLIANCES),
             _common(*DISTRACT, "Potato", "Lettuce", "Apple", Potato=(5, 6), Lettuce=(5, 6),
                     Apple=(5, 6)),
             ((I.Pickup, "Knife"), (I.Slice, "Lettuce"), (I.Slice, "Apple"),
              (I.Slice, "Potato"))),
    TaskSpec("cook_potato", "Put the potato in the pot on the stove and turn on its knob.",
             "A, B, C", tuple(STOVE + APPLIANCES),
             _common("Plate", "Bread", "Potato", "Egg", "Cup", "Pot", "Pan", "Tomato", "Knife",
                     Potato=(5, 6), Pot="StoveBurner0", Pan="StoveBurner3"),
             ((I.Pickup, "Potato"), (I.Put, "Pot"), (I.ToggleOn, "StoveKnob0"))),
    # The cup starts on the dining table, a 5-cell walk from the sink (cook_potato's
    # potato starts there too). It used to start in the far corner (10, 1), a 15-cell
    # walk that random exploration finished in 0.6% of episodes and no agent ever got a
    # reward from; that layout is kept as fill_cup_far (learning.md sec. 31).
    TaskSpec("fill_cup", "Put the cup in the sink basin and fill it with water.", "A, B, C",
             tuple(COUNTERS + SINK + APPLIANCES),
             _common("Bread", "Egg", "Cup", "Pot", "Pan", "Tomato", "Knife", Cup=(5, 6)),
             ((I.Pickup, "Cup"), (I.Put, "SinkBasin"), (I.Fill, "Cup"))),
    TaskSpec("toast_bread", "Put a bread slice in the toaster and turn it on.", "A, C",
             tuple(COUNTERS + APPLIANCES + ["Toaster"]),
             _replace(_common(*DISTRACT, Bread=(10, 5)), Bread=dict(pre_sliced=True))
             + (Item("Bread2", T.Bread, (1, 10)),),
             ((I.Pickup, T.BreadSliced), (I.Put, "Toaster"), (I.ToggleOn, "Toaster"))),
    TaskSpec("apple_on_plate_table", "Put the apple on the plate, then the plate on the table.",
             "A, B, C", tuple(COUNTERS + APPLIANCES),
             _common("Plate", "Bread", "Egg", "Cup", "Pot", "Pan", "Knife", "Spatula", "Apple",
                     Plate=(0, 4), Apple=(9, 10), Cup=(10, 9)),
             ((I.Pickup, "Apple"), (I.Put, "Plate"), (I.Pickup, "Plate"),
              (I.Put, "DiningTable"))),
    TaskSpec("make_salad", "Put a tomato slice and a lettuce slice on the plate.", "A, B, C",
             tuple(COUNTERS + APPLIANCES),
             _replace(_common(*DISTRACT, "Spatula", "Lettuce", Plate=(5, 6), Tomato=(5, 6),
                              Lettuce=(5, 6)),
                      Tomato=dict(pre_sliced=True), Lettuce=dict(pre_sliced=True)),
             ((I.Pickup, T.TomatoSliced), (I.Put, "Plate"), (I.Pickup, T.LettuceSliced),
              (I.Put, "Plate"))),
]
# No-transport variants (paper App. E): the task objects start at the same place.
_NT = {
    "make_coffee": dict(Mug=(0, 6)),
    "fill_cup": dict(Cup=(1, 10)),
    "toast_bread": dict(Bread=(0, 8)),
    "cook_potato": dict(Potato=(5, 10)),
    "slice_bread": dict(Knife=(3, 10)),
}
# Variant name -> the task whose success predicate it shares (the NT and far layouts).
_VARIANT_OF: dict[str, str] = {"fill_cup_far": "fill_cup"}
for _spec in list(_TASK_LIST):
  if _spec.name in _NT:
    _VARIANT_OF[_spec.name + "_nt"] = _spec.name
    _TASK_LIST.append(dataclasses.replace(
        _spec, name=_spec.name + "_nt", challenges="NT",
        description=_spec.description + " (no transport: task objects start together)",
        items=_replace(_spec.items, **{k: dict(where=v) for k, v in _NT[_spec.name].items()})))

# Beyond the paper: fill_cup with the cup in the corner farthest from the sink, a harder
# exploration problem (fill_cup's layout before learning.md sec. 31).
_FILL_CUP = next(t for t in _TASK_LIST if t.name == _VARIANT_OF["fill_cup_far"])
_TASK_LIST.append(dataclasses.replace(
    _FILL_CUP, name="fill_cup_far",
    description="Put the cup in the sink basin and fill it with water (far: the cup starts "
                "in the corner farthest from the sink)",
    items=_replace(_FILL_CUP.items, Cup=dict(where=(10, 1)))))

TASKS = {t.name: t for t in _TASK_LIST}
TASK_NAMES = tuple(TASKS)
PLAN_LENGTH = max(len(t.plan) for t in _TASK_LIST)


def get_task(name: str) -> TaskSpec:
  if name not in TASKS:
    raise ValueError(f"Unknown task {name!r}; valid tasks: {', '.join(TASK_NAMES)}")
  return TASKS[name]


def _as_spec(task: Union[str, TaskSpec]) -> TaskSpec:
  """A registered task's spec, or a variant of one (its name selects the predicate)."""
  if isinstance(task, TaskSpec):
    get_task(task.name)   # the success predicate and task id come from the name
    return task
  if isinstance(task, str):
    return get_task(task)
  raise TypeError(f"task must be a task name or a TaskSpec, got {type(task).__name__}")


def place_item(task: Union[str, TaskSpec], item: str, where: Union[Cell, str]) -> TaskSpec:
  """`task` with its item `item` starting at `where` (a surface cell or a receptacle name)
  instead; everything else unchanged. For placement studies: pass the result to
  `make_params`. Items may not share a starting cell."""
  spec = _as_spec(task)
  names = [it.name for it in spec.items]
  if item not in names:
    raise ValueError(f"Task {spec.name!r} has no item {item!r}; its items: {', '.join(names)}")
  taken = [it.name for it in spec.items if it.name != item and it.where == where]
  if taken:
    raise ValueError(f"{item} cannot start at {where!r} in {spec.name!r}: "
                     f"{', '.join(taken)} starts there")
  return dataclasses.replace(spec, items=_replace(spec.items, **{item: dict(where=where)}))


# ---------------------------------------------------------------- success predicates
def _any(mask):
  return jnp.any(mask)


def _of(o: ObjectTable, t: T):
  return o.alive & (o.obj_type == t)


def _parent_type(o: ObjectTable):
  return jnp.where(o.parent >= 0, o.obj_type[jnp.maximum(o.parent, 0)], -1)


def _in(o: ObjectTable, t: T, r: T):
  return _of(o, t) & (_parent_type(o) == r)


def _salad(o: ObjectTable):
  on_plate = lambda t: _in(o, t, T.Plate)
  # A plate holding both a tomato slice and a lettuce slice.
  plates = jnp.arange(o.alive.shape[0])
  has = lambda t: jnp.any(on_plate(t)[None, :] & (o.parent[None, :] == plates[:, None]), axis=1)
  return _any(has(T.TomatoSliced) & has(T.LettuceSliced) & _of(o, T.Plate))


def _apple_plate_table(o: ObjectTable):
  apple_on_plate = _in(o, T.Apple, T.Plate)
  plate = jnp.maximum(o.parent, 0)
  plate_on_table = (o.parent[plate] >= 0) & (o.obj_type[jnp.maximum(o.parent[plate], 0)]
                                             == T.DiningTable)
  return _any(apple_on_plate & plate_on_table)


PREDICATES: dict[str, Callable[[ObjectTable], jnp.ndarray]] = {
    "make_coffee": lambda o: _any(_of(o, T.Mug) & (o.liquid == O.LIQUID_COFFEE)),
    "clean_bowl": lambda o: _any(_of(o, T.Bowl) & ~o.dirty),
    "tomato_in_garbage": lambda o: _any(_in(o, T.Tomato, T.GarbageCan)),
    "lettuce_in_fridge": lambda o: _any(_in(o, T.Lettuce, T.Fridge)),
    "slice_bread": lambda o: _any(_of(o, T.BreadSliced)),
    "slice_lettuce_tomato": lambda o: _any(_of(o, T.LettuceSliced)) & _any(_of(o, T.TomatoSliced)),
    "slice_lettuce_apple_potato": lambda o: (_any(_of(o, T.LettuceSliced))
                                             & _any(_of(o, T.AppleSliced))
                                             & _any(_of(o, T.PotatoSliced))),
    "cook_potato": lambda o: _any((_of(o, T.Potato) | _of(o, T.PotatoSliced)) & o.cooked),
    "fill_cup": lambda o: _any(_of(o, T.Cup) & (o.liquid == O.LIQUID_WATER)),
    "toast_bread": lambda o: _any(_of(o, T.BreadSliced) & o.cooked),
    "apple_on_plate_table": _apple_plate_table,
    "make_salad": _salad,
}
for _variant, _base in _VARIANT_OF.items():
  PREDICATES[_variant] = PREDICATES[_base]
PREDICATE_LIST = tuple(PREDICATES[n] for n in TASK_NAMES)


def task_success(task_id, objects: ObjectTable):
  """Success predicate of the task `task_id` (traced: tasks can be vmapped)."""
  return jax.lax.switch(task_id, PREDICATE_LIST, objects)


# ---------------------------------------------------------------- building params
def _spot_surface(cell: Cell) -> tuple[float, float]:
  ch = kitchen.cell_char(*cell)
  return SURFACE_Z.get(ch, kitchen.COUNTER_Z), float(kitchen.CELL_SHADE[cell])


def _item_offset(i: int) -> tuple[float, float]:
  return (((i * 7) % 5 - 2) * 0.05, ((i * 3) % 5 - 2) * 0.05)


def build_object_table(spec: TaskSpec, capacity: int, cell_size: float):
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
    t, cell, z, off, _ = FIXTURES[fname]
    off = scaled(off)
    x, y = kitchen.cell_center(*cell, cell_size)
    add(fname, t, (x + off[0], y + off[1], z), (0.0, 0.0), kitchen.facing_into_room(*cell),
        float(kitchen.CELL_SHADE[cell]), NO_PARENT, is_open=fname in spec.open_at_start)
  for fname in spec.fixtures:
    ctrl = FIXTURES[fname][4]
    if ctrl is not None:
      if ctrl not in names:
        raise ValueError(f"task {spec.name}: {fname} controls {ctrl}, which is absent")
      rows[names[fname]]["controls"] = names[ctrl]

  for it in spec.items:
    i = len(rows)
    off = scaled(it.offset if it.offset is not None else _item_offset(i))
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
      add(it.name, it.obj_type, (x + off[0], y + off[1], z), off, facing, shade, parent,
          dirty=it.dirty, movable=spot is not None)
    if it.pre_sliced and it.obj_type not in O.SLICEABLE:
      raise ValueError(f"{it.name} is not sliceable")

  # Pre-allocated slice slots for every sliceable object (challenge B: slicing adds objects).
  for src in range(len(rows)):
    t = O.ObjType(rows[src]["obj_type"])
    if t in O.SLICEABLE:
      slice_type, count = O.SLICEABLE[t]
      pre = any(it.pre_sliced and names.get(it.name) == src for it in spec.items)
      for k in range(count):
        j = len(rows)
        dx, dy = _item_offset(j)  # 0.3 * this: a slice's own size, not scaled with the cell
        base = rows[src]["base_pos"]
        so = rows[src]["offset"]
        add(None, slice_type, (base[0] + 0.3 * dx, base[1] + 0.3 * dy, base[2]),
            (so[0] + 0.3 * dx, so[1] + 0.3 * dy), (rows[src]["facing"] + k) % 4,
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


def make_params(task: Union[str, TaskSpec], config: EnvConfig, randomize: bool = False,
                assets=None) -> EnvParams:
  """Traced parameters of `task` (a task name, or a variant spec of a registered task, e.g.
  from `place_item`) for an environment with static `config`.

  Includes the render assets (pixels) and the reset cache: the first observation of
  the fixed layout from every spawn cell, so that auto-resets need not render.
  """
  spec = _as_spec(task)
  table, movable, names = build_object_table(spec, config.num_objects, config.cell_size)
  spots = kitchen.SURFACE_SPOTS
  spot_pos, spot_parent, spot_surface = [], [], []
  for cell, host in spots:
    z, shade = _spot_surface(cell)
    x, y = kitchen.cell_center(*cell, config.cell_size)
    spot_pos.append((x, y, z))
    spot_parent.append(names.get(host, NO_PARENT) if host else NO_PARENT)
    spot_surface.append(shade)
  plan_i = np.full(PLAN_LENGTH, -1, np.int32)
  plan_t = np.full(PLAN_LENGTH, -1, np.int32)
  for k, (inter, target) in enumerate(spec.plan):
    plan_i[k] = int(inter)
    plan_t[k] = names[target] if isinstance(target, str) else -(int(target) + 1)
  if assets is None and config.pixels:
    from roma_jax.env import render
    assets = render.make_assets(config)
  params = EnvParams(
      task_id=jnp.int32(TASK_NAMES.index(spec.name)),
      init_objects=ObjectTable(**{k: jnp.asarray(v) for k, v in table.items()}),
      randomize=jnp.bool_(randomize), movable=jnp.asarray(movable),
      spot_pos=jnp.asarray(np.array(spot_pos, np.float32)),
      spot_parent=jnp.asarray(np.array(spot_parent, np.int32)),
      spot_surface=jnp.asarray(np.array(spot_surface, np.float32)),
      plan_interaction=jnp.asarray(plan_i), plan_target=jnp.asarray(plan_t),
      walkable=jnp.asarray(kitchen.WALKABLE), line_of_sight=jnp.asarray(kitchen.line_of_sight_table()),
      spawn_mask=jnp.asarray(kitchen.WALKABLE),
      path_dist=jnp.asarray(kitchen.path_distances()),
      assets=assets)
  # Built for randomised layouts too (then unused) so that all params share one pytree
  # structure and can be stacked / vmapped together.
  return params.replace(reset_cache=_reset_cache_fn(config)(params))


@functools.lru_cache(maxsize=None)
def _reset_cache_fn(config: EnvConfig):
  from roma_jax.env import core
  return jax.jit(functools.partial(core.build_reset_cache, config))


def object_names(task: str, capacity: int = 40) -> dict[str, int]:
  """Name -> object-table index of a task's named objects (for tests and analysis)."""
  # The names and their order do not depend on the cell size.
  return build_object_table(get_task(task), capacity, kitchen.LAYOUT_CELL_SIZE)[2]
