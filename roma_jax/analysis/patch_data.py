"""A labelled dataset of Grid Kitchen object patches, for linear probes (paper Table 1).

`collect(config, ...)` draws random layouts of several tasks (`make_params(task, config,
randomize=True)`), randomises the object states each type allows (cooked, dirty, open,
on, liquid, sliced, held, a food item put into a receptacle), observes each episode from
random agent poses (cell, yaw, pitch) with `core.observe` and keeps every visible patch
with its labels. Everything is vmapped and jitted: one compilation serves every task.

`PatchDataset` holds NumPy arrays only; `split_by_episode` splits it by episode (never by
patch: the patches of one episode share a layout), `save` / `load` use one .npz file.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import zipfile
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from roma_jax.env import core
from roma_jax.env import generator
from roma_jax.env import kitchen
from roma_jax.env import objects as O
from roma_jax.env import tasks as tasks_lib
from roma_jax.env.types import EnvConfig, EnvParams, EnvState, HELD, PITCHES

FORMAT_VERSION = 1
# Tasks whose layouts together hold all 32 object types (type_coverage).
DEFAULT_TASKS = ("toast_bread", "cook_potato", "fill_cup", "make_coffee", "clean_bowl",
                 "apple_on_plate_table", "make_salad", "slice_lettuce_apple_potato",
                 "tomato_in_garbage")
# The binary states, in the column order of PatchDataset.states.
STATE_NAMES = ("cooked", "sliced", "open", "on", "dirty", "filled", "held", "contains")
# Per state, the object types that can have it (objects.py's affordance masks).
STATE_TYPE_MASKS = {
    "cooked": O.COOKABLE_MASK, "sliced": O.SLICE_TYPE_MASK | O.SLICEABLE_MASK,
    "open": O.OPENABLE_MASK, "on": O.TOGGLEABLE_MASK, "dirty": O.DIRTYABLE_MASK,
    "filled": O.FILLABLE_MASK, "held": O.PICKUPABLE_MASK, "contains": O.RECEPTACLE_MASK,
}
_ARRAYS = ("patches", "category", "episode", "task", "states", "liquid", "distance",
           "object_index")
# Small receptacles a food item may be put into (so that `contains` varies for them).
_FOOD_MASK = np.isin(np.arange(O.NUM_TYPES), [int(t) for t in O.FOOD])
_HOSTS = (O.T.Plate, O.T.Bowl, O.T.Pot, O.T.Pan, O.T.Toaster, O.T.Microwave, O.T.Fridge,
          O.T.CoffeeMachine, O.T.SinkBasin)


@dataclasses.dataclass(frozen=True)
class PatchDataset:
  """M labelled patches. Arrays (first axis M):

  patches uint8 [M, P, P, 1]; category int32 (objects.ObjType); episode int32 (global
  episode id); task int32 (index into `task_names`); states bool [M, len(state_names)];
  liquid int32 (objects.LIQUID_*); distance float32 (metres); object_index int32 (row of
  the episode's object table). `info` is JSON-able: the EnvConfig, seed and sizes.
  """
  patches: np.ndarray
  category: np.ndarray
  episode: np.ndarray
  task: np.ndarray
  states: np.ndarray
  liquid: np.ndarray
  distance: np.ndarray
  object_index: np.ndarray
  task_names: tuple = DEFAULT_TASKS
  state_names: tuple = STATE_NAMES
  info: dict = dataclasses.field(default_factory=dict)

  def __post_init__(self):
    m = len(self.category)
    bad = [n for n in _ARRAYS if len(getattr(self, n)) != m]
    if bad:
      raise ValueError(f"PatchDataset arrays {bad} do not have {m} rows like `category`")
    if self.states.ndim != 2 or self.states.shape[1] != len(self.state_names):
      raise ValueError(f"states has shape {self.states.shape}; expected [M, "
                       f"{len(self.state_names)}] for state_names {self.state_names}")

  def __len__(self) -> int:
    return len(self.category)

  @property
  def patch_size(self) -> int:
    return self.patches.shape[1]

  def state(self, name: str) -> np.ndarray:
    """bool [M]: the binary state `name`."""
    if name not in self.state_names:
      raise ValueError(f"Unknown state {name!r}; valid states: {', '.join(self.state_names)}")
    return self.states[:, self.state_names.index(name)]

  def subset(self, rows) -> "PatchDataset":
    """The rows `rows` (indices or a bool mask) as a new dataset."""
    return dataclasses.replace(self, **{n: getattr(self, n)[rows] for n in _ARRAYS})

  def episodes(self) -> np.ndarray:
    return np.unique(self.episode)

  def split_by_episode(self, fraction: float = 0.8, seed: int = 0):
    """(first, second): a random `fraction` of the episodes and the rest, so that no
    episode has patches on both sides."""
    first = episode_split_mask(self.episode, fraction, seed)
    return self.subset(first), self.subset(~first)

  def save(self, path: str) -> None:
    """One .npz (uncompressed) with the arrays, the names and a format version."""
    meta = dict(format="roma_jax.PatchDataset", version=FORMAT_VERSION,
                task_names=list(self.task_names), state_names=list(self.state_names),
                info=self.info)
    with open(path, "wb") as f:
      np.savez(f, meta=np.array(json.dumps(meta)),
               **{n: getattr(self, n) for n in _ARRAYS})

  @classmethod
  def load(cls, path: str) -> "PatchDataset":
    try:
      with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        arrays = {n: z[n] for n in _ARRAYS}
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
      raise ValueError(f"{path} is not a readable PatchDataset .npz "
                       f"({type(e).__name__}: {e})") from None
    if meta.get("format") != "roma_jax.PatchDataset" or meta.get("version") != FORMAT_VERSION:
      raise ValueError(f"{path} holds format {meta.get('format')!r} version "
                       f"{meta.get('version')!r}; expected roma_jax.PatchDataset version "
                       f"{FORMAT_VERSION}")
    return cls(**arrays, task_names=tuple(meta["task_names"]),
               state_names=tuple(meta["state_names"]), info=meta["info"])


def episode_split_mask(episode: np.ndarray, fraction: float, seed: int) -> np.ndarray:
  """bool [M]: True for the rows of a random `fraction` of the episodes (at least one
  episode on each side)."""
  if not 0.0 < fraction < 1.0:
    raise ValueError(f"fraction must be in (0, 1), got {fraction}")
  eps = np.unique(episode)
  if len(eps) < 2:
    raise ValueError(f"an episode split needs >= 2 episodes, the data has {len(eps)}")
  order = np.random.default_rng(seed).permutation(eps)
  n_first = int(np.clip(round(fraction * len(eps)), 1, len(eps) - 1))
  return np.isin(episode, order[:n_first])


def concatenate(parts: Sequence[PatchDataset]) -> PatchDataset:
  """The rows of `parts` in order (same names; info from the first)."""
  first = parts[0]
  for p in parts[1:]:
    if p.task_names != first.task_names or p.state_names != first.state_names:
      raise ValueError("concatenate needs datasets with the same task_names and state_names")
  return dataclasses.replace(first, **{n: np.concatenate([getattr(p, n) for p in parts])
                                       for n in _ARRAYS})


# ---------------------------------------------------------------------------- collect
def _observe(config: EnvConfig, params: EnvParams, state: EnvState, key):
  """core.observe with a key of its own per observation (the varied appearance draws
  its per-step crop and clutter from it)."""
  return core.observe(config, params, state, key)


def _tbl(a):
  return jnp.asarray(a)


def randomize_states(objects, key, probability: float = 0.5):
  """Object states drawn at random where the type allows them: cooked, dirty, open, on,
  liquid (none / water / coffee), sliced (a sliceable source replaced by its slices), one
  food item put into a small receptacle that accepts it. Each with `probability`."""
  o = objects
  n = o.alive.shape[0]
  ks = jax.random.split(key, 9)
  coin = lambda k: jax.random.uniform(k, (n,)) < probability
  typ = o.obj_type
  cooked = jnp.where(_tbl(O.COOKABLE_MASK)[typ], coin(ks[0]), o.cooked)
  dirty = jnp.where(_tbl(O.DIRTYABLE_MASK)[typ], coin(ks[1]), o.dirty)
  is_open = jnp.where(_tbl(O.OPENABLE_MASK)[typ], coin(ks[2]), o.is_open)
  is_on = jnp.where(_tbl(O.TOGGLEABLE_MASK)[typ], coin(ks[3]), o.is_on)
  liquid = jnp.where(_tbl(O.FILLABLE_MASK)[typ], jax.random.randint(ks[4], (n,), 0, 3),
                     o.liquid)
  # Slicing: an alive source with slice slots dies and its slices appear (as Slice does).
  ar = jnp.arange(n)
  has_slices = jnp.any((o.slice_of[None, :] == ar[:, None]), axis=1)
  cut = o.alive & has_slices & coin(ks[5])
  src = jnp.maximum(o.slice_of, 0)
  new_slice = (o.slice_of >= 0) & cut[src]
  alive = (o.alive & ~cut) | new_slice
  cooked = jnp.where(new_slice, cooked[src], cooked)
  # Containment: one alive food item (not a fixture's content) into an accepting host.
  host_mask = jnp.zeros(O.NUM_TYPES, bool).at[jnp.array([int(t) for t in _HOSTS])].set(True)
  food = _tbl(_FOOD_MASK)[typ] & alive & (o.parent != HELD)
  item = jax.random.categorical(ks[6], jnp.where(food, 0.0, -jnp.inf))
  accepts = alive & host_mask[typ] & _tbl(O.ACCEPTS)[typ, typ[item]] & (ar != item)
  host = jax.random.categorical(ks[7], jnp.where(accepts, 0.0, -jnp.inf))
  move = jnp.any(food) & jnp.any(accepts) & (jax.random.uniform(ks[8]) < probability)
  parent = jnp.where(move & (ar == item), host, o.parent)
  # Slices of the moved item follow it.
  parent = jnp.where(move & (o.slice_of == item), host, parent)
  return o.replace(cooked=cooked, dirty=dirty, is_open=is_open, is_on=is_on, liquid=liquid,
                   alive=alive, parent=parent)


def _hold_one(state: EnvState, key, probability: float):
  """With `probability`, the agent holds a random alive pickupable object."""
  o = state.objects
  k_pick, k_coin = jax.random.split(key)
  can = o.alive & _tbl(O.PICKUPABLE_MASK)[o.obj_type]
  pick = jax.random.categorical(k_pick, jnp.where(can, 0.0, -jnp.inf))
  hold = jnp.any(can) & (jax.random.uniform(k_coin) < probability)
  parent = jnp.where(hold & (jnp.arange(can.shape[0]) == pick), HELD, o.parent)
  return state.replace(objects=o.replace(parent=parent),
                       held=jnp.where(hold, pick, -1).astype(jnp.int32))


def _random_pose(params: EnvParams, key):
  k_cell, k_yaw, k_pitch = jax.random.split(key, 3)
  flat = params.walkable.reshape(-1)
  count = jnp.cumsum(flat)
  cell = jnp.sum(count <= jax.random.randint(k_cell, (), 0, count[-1]))
  agent_cell = jnp.stack([cell // kitchen.W, cell % kitchen.W]).astype(jnp.int32)
  return (agent_cell, jax.random.randint(k_yaw, (), 0, 4).astype(jnp.int32),
          jax.random.randint(k_pitch, (), 0, len(PITCHES)).astype(jnp.int32))


def _episode(config: EnvConfig, poses: int, state_probability: float, hold_probability: float,
             params: EnvParams, key):
  """Patches and labels of one episode seen from `poses` random poses ([poses, N_max, ...])."""
  k_reset, k_states, k_hold, k_poses = jax.random.split(key, 4)
  state, _ = core.reset(config, k_reset, params)
  state = state.replace(objects=randomize_states(state.objects, k_states, state_probability))
  state = _hold_one(state, k_hold, hold_probability)
  o = state.objects
  n = o.alive.shape[0]
  contains_all = jnp.any(o.alive[:, None] & (o.parent[:, None] == jnp.arange(n)[None, :]),
                         axis=0)

  def one(k):
    k_pose, k_obs = jax.random.split(k)
    cell, yaw, pitch = _random_pose(params, k_pose)
    obs, idx, mask, dist = _observe(config, params,
                                    state.replace(agent_cell=cell, yaw=yaw, pitch=pitch), k_obs)
    contains = contains_all[jnp.maximum(idx, 0)] & mask
    return obs.patches, mask, obs.gt_features, idx, contains

  return jax.vmap(one)(jax.random.split(k_poses, poses))


@functools.lru_cache(maxsize=None)
def _collect_fn(config: EnvConfig, poses: int, state_probability: float,
                hold_probability: float):
  ep = functools.partial(_episode, config, poses, state_probability, hold_probability)
  return jax.jit(jax.vmap(ep, in_axes=(None, 0)))


def collect(config: EnvConfig, task_names: Sequence[str] = DEFAULT_TASKS,
            episodes_per_task: int = 40, poses_per_episode: int = 24, seed: int = 0,
            state_probability: float = 0.5, hold_probability: float = 0.3) -> PatchDataset:
  """Every visible patch of `episodes_per_task` random-layout episodes per task, each seen
  from `poses_per_episode` random poses, with its labels. Deterministic given `seed`."""
  if not config.pixels:
    raise ValueError("collect needs config.pixels=True (the symbolic path has no patches)")
  for name, value in (("episodes_per_task", episodes_per_task),
                      ("poses_per_episode", poses_per_episode)):
    if value < 1:
      raise ValueError(f"{name} must be >= 1, got {value}")
  task_names = tuple(task_names)
  for name in task_names:
    tasks_lib.get_task(name)   # a one-line error naming the valid tasks
  fn = _collect_fn(config, poses_per_episode, float(state_probability),
                   float(hold_probability))
  keys = jax.random.split(jax.random.PRNGKey(seed), len(task_names))
  parts = []
  for t, name in enumerate(task_names):
    params = generator.make_params(name, config, randomize=True)
    patches, mask, gt, idx, contains = jax.device_get(
        fn(params, jax.random.split(keys[t], episodes_per_task)))
    # [E, K, N, ...] -> visible rows only.
    e, k, nmax = mask.shape
    episode = np.broadcast_to((t * episodes_per_task + np.arange(e))[:, None, None],
                              (e, k, nmax))
    m = mask.astype(bool)
    g = gt[m]
    states = np.stack([
        g[:, 9] > 0,            # cooked
        g[:, 10] > 0,           # sliced
        g[:, 11] > 0,           # open
        g[:, 5] > 0,            # on
        g[:, 8] > 0,            # dirty
        g[:, 7] > 0,            # filled (any liquid)
        g[:, 12] > 0,           # held
        contains[m],            # contains: some alive object has this one as parent
    ], axis=1)
    parts.append(PatchDataset(
        patches=patches[m].astype(np.uint8), category=g[:, 0].astype(np.int32),
        episode=episode[m].astype(np.int32), task=np.full(m.sum(), t, np.int32),
        states=states.astype(bool), liquid=g[:, 7].astype(np.int32),
        distance=g[:, 3].astype(np.float32), object_index=idx[m].astype(np.int32),
        task_names=task_names))
  info = dict(config=dataclasses.asdict(config), seed=seed,
              episodes_per_task=episodes_per_task, poses_per_episode=poses_per_episode,
              state_probability=state_probability, hold_probability=hold_probability)
  return dataclasses.replace(concatenate(parts), info=info)


def type_coverage(task_names: Sequence[str] = DEFAULT_TASKS) -> list[str]:
  """Names of the object types that appear in the tasks' object tables."""
  seen = set()
  for name in task_names:
    table = generator.build_object_table(tasks_lib.get_task(name), 64,
                                         kitchen.LAYOUT_CELL_SIZE)[0]
    seen |= set(int(t) for t, a in zip(table["obj_type"], table["alive"] | (
        table["slice_of"] >= 0)))
  return [O.ObjType(t).name for t in sorted(seen)]
