"""The tasks of paper App. D.2 (and App. E's no-transport variants) on Grid Kitchen.

A task is data: which fixtures and objects exist (task objects, their receptacles and
the paper's distractor types), where they start and in which state, a success
predicate over the object table, and a scripted plan for the oracle. This module holds
only that data; `roma_jax.env.generator.make_params` turns a task into the traced
`EnvParams`, so tasks can be vmapped like seeds.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Optional, Union

import jax
import jax.numpy as jnp

from roma_jax.env import kitchen
from roma_jax.env import objects as O
from roma_jax.env.objects import Interaction as I
from roma_jax.env.objects import ObjType as T
from roma_jax.env.types import ObjectTable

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
    # D.2 lists 2 faucets for clean_bowl and fill_cup; the second serves the same basin.
    "Faucet1": (T.Faucet, (2, 10), 1.05, (0.18, 0.15), "SinkBasin"),
    "DiningTable": (T.DiningTable, (5, 6), 0.75, (0.0, 0.0), None),
    "GarbageCan": (T.GarbageCan, (4, 0), 0.2, (0.0, 0.0), None),
    **{f"StoveBurner{i}": (T.StoveBurner, (6 + i // 2, 10), 0.92,
                           (0.05, -0.12 + 0.24 * (i % 2)), None) for i in range(4)},
    **{f"StoveKnob{i}": (T.StoveKnob, (6 + i // 2, 10), 0.8,
                         (-0.22, -0.12 + 0.24 * (i % 2)), f"StoveBurner{i}") for i in range(4)},
}
STOVE = [f"StoveBurner{i}" for i in range(4)] + [f"StoveKnob{i}" for i in range(4)]
SINK = ["Faucet", "Faucet1", "Sink", "SinkBasin"]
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
  num_slices: Optional[int] = None  # a pre-sliced item's slices (None: objects.SLICEABLE's)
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
    # reward from; that layout is kept as fill_cup_far (docs/notebook/notebook.md sec. 31).
    TaskSpec("fill_cup", "Put the cup in the sink basin and fill it with water.", "A, B, C",
             tuple(COUNTERS + SINK + APPLIANCES),
             _common("Bread", "Egg", "Cup", "Pot", "Pan", "Tomato", "Knife", Cup=(5, 6)),
             ((I.Pickup, "Cup"), (I.Put, "SinkBasin"), (I.Fill, "Cup"))),
    # D.2: BreadSliced 5 and Bread 2 (the sliced loaf and a whole one), no plate.
    TaskSpec("toast_bread", "Put a bread slice in the toaster and turn it on.", "A, C",
             tuple(COUNTERS + APPLIANCES + ["Toaster"]),
             _replace(_common("Bread", "Egg", "Cup", "Pot", "Pan", "Tomato", "Knife",
                              Bread=(10, 5)),
                      Bread=dict(pre_sliced=True, num_slices=5))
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
                      Tomato=dict(pre_sliced=True), Lettuce=dict(pre_sliced=True))
             + (Item("Bread2", T.Bread, (1, 10)),),   # D.2: Bread 2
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
# exploration problem (fill_cup's layout before docs/notebook/notebook.md sec. 31).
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


def as_spec(task: Union[str, TaskSpec]) -> TaskSpec:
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
  `generator.make_params`. Items may not share a starting cell."""
  spec = as_spec(task)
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


def _cooked_on_stove(o: ObjectTable):
  """A cooked (whole or sliced) potato in a Pot on a burner whose knob is on.

  D.2's task is "Cook Potato on Stove" (Put Potato in Pot, Turn on Stove Knob). The pot
  is its named task object and the pan a distractor, so a pan does not count; nor does
  the microwave, although THOR's isCooked (and ours) turns true there too.
  """
  n = o.alive.shape[0]
  knob_on = o.alive & (o.obj_type == T.StoveKnob) & o.is_on & (o.controls >= 0)
  lit = jnp.any(knob_on[:, None] & (o.controls[:, None] == jnp.arange(n)[None, :]), axis=0)
  pot = jnp.maximum(o.parent, 0)
  burner = jnp.maximum(o.parent[pot], 0)
  on_stove = ((o.parent >= 0) & (o.obj_type[pot] == T.Pot) & (o.parent[pot] >= 0)
              & (o.obj_type[burner] == T.StoveBurner) & lit[burner])
  potato = _of(o, T.Potato) | _of(o, T.PotatoSliced)
  return _any(potato & o.cooked & on_stove)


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
    "cook_potato": _cooked_on_stove,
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
