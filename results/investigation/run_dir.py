"""Shared by the diagnostic scripts here: a run directory's trainer and restored state."""
import json

import jax
import jax.numpy as jnp

from roma_jax import checkpoint, train


def load_run(logdir):
  """(trainer, seeds, seed-vmapped TrainState restored from logdir/checkpoint.msgpack)."""
  info = json.load(open(f"{logdir}/config.json"))
  trainer = train.make_train(train.TrainConfig(**info["config"]))
  seeds = info["seeds"]
  keys = jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.uint32))
  state = checkpoint.restore(f"{logdir}/checkpoint.msgpack", jax.jit(jax.vmap(trainer.init))(keys))
  return trainer, seeds, state
