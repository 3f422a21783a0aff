"""Object types of Grid Kitchen and their affordances (AI2-THOR semantics).

Everything here is static NumPy data: the per-type table is indexed by the traced
`obj_type` arrays of the object table, so one table serves every task.
"""
from __future__ import annotations

import enum

import numpy as np


class ObjType(enum.IntEnum):
  CounterTop = 0
  DiningTable = 1
  Microwave = 2
  Plate = 3
  CoffeeMachine = 4
  Bread = 5
  BreadSliced = 6
  Fridge = 7
  Egg = 8
  Cup = 9
  Mug = 10
  Pot = 11
  Pan = 12
  Tomato = 13
  TomatoSliced = 14
  Lettuce = 15
  LettuceSliced = 16
  Potato = 17
  Apple = 18
  AppleSliced = 19
  PotatoSliced = 20
  Knife = 21
  Bowl = 22
  Sink = 23
  SinkBasin = 24
  Faucet = 25
  DishSponge = 26
  GarbageCan = 27
  Toaster = 28
  StoveBurner = 29
  StoveKnob = 30
  Spatula = 31


NUM_TYPES = len(ObjType)
T = ObjType


class Interaction(enum.IntEnum):
  """The paper's 8 object interactions (App. D.1), in Q-head order."""
  Pickup = 0
  Put = 1
  Open = 2
  Close = 3
  ToggleOn = 4
  ToggleOff = 5
  Slice = 6
  Fill = 7


class Nav(enum.IntEnum):
  """The paper's 8 navigation actions (App. D.1); flat action ids 0..7."""
  MoveAhead = 0
  MoveBack = 1
  MoveRight = 2
  MoveLeft = 3
  RotateRight = 4
  RotateLeft = 5
  LookUp = 6
  LookDown = 7


NUM_NAV = len(Nav)
NUM_INTERACTIONS = len(Interaction)


# Flat action ids: 0..NUM_NAV-1 navigate; NUM_NAV + slot * NUM_INTERACTIONS + interaction
# applies an interaction to a patch slot (App. D.1). Plain arithmetic, so these work on
# Python ints, numpy arrays and traced jax arrays alike.
def interaction_action(slot, interaction):
  """Flat action id of `interaction` applied to patch slot `slot`."""
  return NUM_NAV + slot * NUM_INTERACTIONS + interaction


def decode_interaction(action):
  """(slot, interaction) of an interaction action id; the inverse of interaction_action.
  Navigation ids (< NUM_NAV) give a negative slot: callers mask or clip them."""
  offset = action - NUM_NAV
  return offset // NUM_INTERACTIONS, offset % NUM_INTERACTIONS


# Liquids held by a fillable object.
LIQUID_NONE, LIQUID_WATER, LIQUID_COFFEE = 0, 1, 2
# Temperatures, as App. C.2's feature 14.
COLD, ROOM, HOT = 0, 1, 2

FOOD = (T.Bread, T.BreadSliced, T.Egg, T.Tomato, T.TomatoSliced, T.Lettuce,
        T.LettuceSliced, T.Potato, T.PotatoSliced, T.Apple, T.AppleSliced)
DISHES = (T.Plate, T.Cup, T.Mug, T.Bowl, T.Pot, T.Pan)
SMALL_TOOLS = (T.Knife, T.Spatula, T.DishSponge)
PICKUPABLE = FOOD + DISHES + SMALL_TOOLS

# Physical size in metres: the detector sees an object only when size / distance
# passes the threshold, so small objects (knife, egg, slices, knobs) must be approached.
_SIZE = {
    T.CounterTop: 0.9, T.DiningTable: 1.0, T.Microwave: 0.5, T.Plate: 0.24,
    T.CoffeeMachine: 0.35, T.Bread: 0.25, T.BreadSliced: 0.11, T.Fridge: 1.6,
    T.Egg: 0.06, T.Cup: 0.12, T.Mug: 0.12, T.Pot: 0.28, T.Pan: 0.28,
    T.Tomato: 0.1, T.TomatoSliced: 0.07, T.Lettuce: 0.2, T.LettuceSliced: 0.09,
    T.Potato: 0.11, T.Apple: 0.09, T.AppleSliced: 0.07, T.PotatoSliced: 0.07,
    T.Knife: 0.09, T.Bowl: 0.18, T.Sink: 0.8, T.SinkBasin: 0.45, T.Faucet: 0.16,
    T.DishSponge: 0.08, T.GarbageCan: 0.4, T.Toaster: 0.26, T.StoveBurner: 0.22,
    T.StoveKnob: 0.06, T.Spatula: 0.1,
}

# Receptacles: capacity and what they accept (AI2-THOR's receptacle rules, simplified).
_RECEPTACLES = {
    T.CounterTop: (8, PICKUPABLE),
    T.DiningTable: (8, PICKUPABLE),
    T.Fridge: (8, PICKUPABLE),
    T.GarbageCan: (8, FOOD + SMALL_TOOLS + (T.Cup, T.Mug, T.Plate, T.Bowl)),
    T.Microwave: (2, FOOD + (T.Plate, T.Bowl, T.Cup, T.Mug)),
    T.Plate: (4, FOOD),
    T.Bowl: (3, FOOD),
    T.Pot: (2, FOOD),
    T.Pan: (2, FOOD),
    T.StoveBurner: (1, (T.Pot, T.Pan)),
    T.Toaster: (1, (T.BreadSliced,)),
    T.CoffeeMachine: (1, (T.Mug, T.Cup)),
    T.SinkBasin: (3, FOOD + DISHES + (T.DishSponge,)),
}
OPENABLE = (T.Fridge, T.Microwave)
TOGGLEABLE = (T.Microwave, T.CoffeeMachine, T.Toaster, T.StoveKnob, T.Faucet)
SLICEABLE = {  # source type -> (slice type, number of slices)
    T.Bread: (T.BreadSliced, 3), T.Tomato: (T.TomatoSliced, 3),
    T.Lettuce: (T.LettuceSliced, 3), T.Apple: (T.AppleSliced, 2),
    T.Potato: (T.PotatoSliced, 2),
}
SLICE_TYPES = tuple(v[0] for v in SLICEABLE.values())
COOKABLE = (T.Potato, T.PotatoSliced, T.BreadSliced, T.Egg)
FILLABLE = (T.Cup, T.Mug, T.Bowl, T.Pot)
DIRTYABLE = (T.Plate, T.Cup, T.Mug, T.Bowl, T.Pot, T.Pan)
BREAKABLE = (T.Egg, T.Plate, T.Cup, T.Mug)
# Height above a receptacle's own z at which its contents rest.
_INNER_DZ = {T.CounterTop: 0.02, T.DiningTable: 0.02, T.Fridge: -0.5,
             T.Microwave: -0.05, T.Plate: 0.02, T.Bowl: 0.04, T.Pot: 0.06,
             T.Pan: 0.03, T.StoveBurner: 0.03, T.Toaster: 0.05,
             T.CoffeeMachine: -0.1, T.SinkBasin: -0.1, T.GarbageCan: 0.1}
# Base grey level of each type (0..255) in the ego image and sprite atlas.
_SHADE = {t: 60 + (int(t) * 97) % 170 for t in ObjType}


def _mask(types) -> np.ndarray:
  m = np.zeros(NUM_TYPES, bool)
  for t in types:
    m[int(t)] = True
  return m


SIZE = np.array([_SIZE[t] for t in ObjType], np.float32)
PICKUPABLE_MASK = _mask(PICKUPABLE)
OPENABLE_MASK = _mask(OPENABLE)
TOGGLEABLE_MASK = _mask(TOGGLEABLE)
SLICEABLE_MASK = _mask(SLICEABLE)
SLICE_TYPE_MASK = _mask(SLICE_TYPES)
COOKABLE_MASK = _mask(COOKABLE)
FILLABLE_MASK = _mask(FILLABLE)
DIRTYABLE_MASK = _mask(DIRTYABLE)
BREAKABLE_MASK = _mask(BREAKABLE)
RECEPTACLE_MASK = _mask(_RECEPTACLES)
CAPACITY = np.array([_RECEPTACLES.get(t, (0, ()))[0] for t in ObjType], np.int32)
# ACCEPTS[receptacle_type, object_type]
ACCEPTS = np.zeros((NUM_TYPES, NUM_TYPES), bool)
for _r, (_cap, _acc) in _RECEPTACLES.items():
  ACCEPTS[int(_r), [int(a) for a in _acc]] = True
INNER_DZ = np.array([_INNER_DZ.get(t, 0.02) for t in ObjType], np.float32)
SHADE = np.array([_SHADE[t] for t in ObjType], np.float32)


def type_names() -> list[str]:
  return [t.name for t in ObjType]
