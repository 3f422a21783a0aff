"""How many rewarded (task-completing) transitions a run's replay buffer holds, per seed.

Usage: python results/investigation/replay_rewards.py <logdir>
"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
from roma_jax import train, checkpoint

logdir = sys.argv[1]
info = json.load(open(f"{logdir}/config.json"))
cfg = train.TrainConfig(**info["config"])
tr = train.make_train(cfg)
keys = jax.vmap(jax.random.key)(jnp.asarray(info["seeds"], jnp.uint32))
state = checkpoint.restore(f"{logdir}/checkpoint.msgpack", jax.jit(jax.vmap(tr.init))(keys))
buf = state.buffer
print("env_steps:", np.asarray(state.env_steps).tolist())
stored = np.asarray(buf.size) if hasattr(buf, "size") else None
for i, s in enumerate(info["seeds"]):
  term = np.asarray(buf.terminated[i]).astype(bool)
  rew = np.asarray(buf.reward[i])
  print(f"seed {s}: terminal (task completed) transitions in replay: {int(term.sum())}, "
        f"reward > 0: {int((rew > 0).sum())}, of {rew.size} slots")
