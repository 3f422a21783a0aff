"""A real replay batch for the benchmarks that time one update on a fixed batch (the speed
suite's appearance budget, the PyTorch peer). No absl flags here, so torch_peer can use it."""
from __future__ import annotations


def replay_batch(config, seed: int):
  """(trainer, state, batch) for `config`: one train step of one update per collection
  fills the replay with one collection and moves the params one update from init; then a
  batch is drawn as train.py's update loop draws it (prioritized with the current
  importance exponent, or uniform; n-step targets)."""
  import jax
  from roma_jax import replay as rb
  from roma_jax import train
  trainer = train.make_train(config)
  filler = train.make_train(config.replace(updates_per_collect=1))
  state = jax.jit(filler.init)(jax.random.key(seed))
  state, _ = jax.jit(filler.train_step)(state)
  key = jax.random.fold_in(jax.random.key(seed), 2)
  if config.prioritized_replay:
    batch, _ = jax.jit(rb.replay_sample_prioritized, static_argnums=(2, 4, 5))(
        state.buffer, key, config.batch_size,
        train.importance_exponent_at(config, state.env_steps), config.n_step, config.gamma)
  else:
    batch = jax.jit(rb.replay_sample, static_argnums=(2, 3, 4))(
        state.buffer, key, config.batch_size, config.n_step, config.gamma)
  return trainer, state, batch
