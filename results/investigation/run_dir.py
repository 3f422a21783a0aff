"""Shared by the diagnostic scripts here: a run directory's trainer and restored state."""
import json

import jax
import jax.numpy as jnp

from roma_jax import checkpoint, train
from roma_jax.env import objects as O


def load_run(logdir, checkpoint_path=None):
  """(trainer, seeds, seed-vmapped TrainState restored from logdir/checkpoint.msgpack, or
  from `checkpoint_path`: an earlier checkpoint of the same run)."""
  info = json.load(open(f"{logdir}/config.json"))
  trainer = train.make_train(train.TrainConfig(**info["config"]))
  seeds = info["seeds"]
  keys = jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.uint32))
  state = checkpoint.restore(checkpoint_path or f"{logdir}/checkpoint.msgpack",
                             jax.jit(jax.vmap(trainer.init))(keys))
  return trainer, seeds, state


def finishing_action_name(obj_types, action, object_index) -> str:
  """"<Interaction> <ObjType>" of an interaction action, read through the frame's patch
  slots (object_index [N]) and the table of object types; "navigation <id>" otherwise."""
  if int(action) < O.NUM_NAV:
    return f"navigation {int(action)}"
  slot, kind = O.decode_interaction(int(action))
  name = O.ObjType(obj_types[object_index[slot]]).name if object_index[slot] >= 0 else "?"
  return f"{O.Interaction(kind).name} {name}"
