import time, jax, jax.numpy as jnp, numpy as np, sys, json
from roma_jax import train


def main():
  global base, cfg, e, ev, f, i, k, keys, kw, m, rand, s, seeds, st, step, t0, total, tr, types, v
  kw = dict(a.split("=") for a in sys.argv[1:])
  seeds = int(kw.pop("seeds", 2))
  total = int(kw.pop("total", 60000))
  types = {f.name: f.type for f in __import__("dataclasses").fields(train.TrainConfig)}
  base = dict(collect_steps=100, updates_per_collect=100, eval_every=5000, eval_frames=2000,
              max_episode_steps=100, replay_capacity=50_000, epsilon_decay_steps=total // 2)
  for k, v in kw.items():
    base[k] = v if k in ("task", "agent") else (int(v) if "int" in str(types[k]) else float(v))
  cfg = train.TrainConfig(total_steps=total, **base)
  tr = train.make_train(cfg)
  keys = jax.vmap(jax.random.key)(jnp.arange(seeds))
  st = jax.jit(jax.vmap(tr.init))(keys)
  step = jax.jit(train.map_seeds(tr.train_step), donate_argnums=0)
  ev = jax.jit(jax.vmap(tr.evaluate))
  rand = jax.jit(jax.vmap(train.make_train(cfg.replace(eval_epsilon=1.0)).evaluate))(st, keys)
  print(kw, "random:", np.round(np.asarray(rand["success_rate"]), 3), flush=True)
  t0 = time.time()
  for i in range(cfg.num_train_steps):
    st, m = step(st)
    s = int(np.asarray(st.env_steps)[0])
    if s % cfg.eval_every == 0:
      e = ev(st, jax.vmap(lambda k: jax.random.fold_in(k, s))(keys))
      f = lambda k: np.round(np.asarray(m[k]), 3).tolist()
      print(s, f"{time.time()-t0:.0f}s sr", np.round(np.asarray(e["success_rate"]), 2).tolist(),
            "train_sr", f("train_success_rate"), "q", f("q_mean"), "gn", f("grad_norm"),
            *(("ml", f("model_loss"), "pc", f("positive_cosine")) if "model_loss" in m else ()), flush=True)


if __name__ == "__main__":
  main()
