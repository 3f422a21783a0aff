"""One code tree's side of `python -m launch.bench --suite=speed` (not for direct use).

    PYTHONPATH=<tree> python launch/bench/speed_worker.py

Run as a script with PYTHONPATH at a checkout of the project (this one, or an older
commit unpacked by the speed suite), it imports only that tree's `roma_jax` (and jax and
numpy), so one driver can time two versions of the code in alternating rounds. It reads
one JSON request per line on stdin and answers one JSON line on stdout:

  {"op": "setup", "fields": {...TrainConfig fields...}, "seed": 0, "warm_steps": 4}
      builds the run's trainer and the same config with one update per collection, fills
      the replay with `warm_steps` such collections, compiles the train step (timed) and
      the evaluation (timed) -> the compile and init seconds, the FLOPs of one update
      (XLA's cost analysis; per slot width where the tree updates at several) and the
      code's commit, if the tree is a git checkout.
  {"op": "time", "what": "step" | "collect" | "eval"}
      one call of the run's train step (collection + all its updates), of the
      one-update step (collection and one update) or of the evaluation -> seconds, and
      the mean slot width the updates ran at where the tree reports it.
  {"op": "quit"}
"""
from __future__ import annotations

import functools
import json
import sys
import time


def _drop_editable_finders():
  """An editable install of the project would fill in modules the older tree lacks from
  the current one; only the tree on PYTHONPATH may answer."""
  sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in type(f).__module__.lower()
                      and "editable" not in type(f).__name__.lower()]


_drop_editable_finders()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from roma_jax import replay as rb  # noqa: E402
from roma_jax import train  # noqa: E402


class Worker:
  def __init__(self):
    self.state = None

  def setup(self, fields: dict, seed: int, warm_steps: int) -> dict:
    t0 = time.perf_counter()
    config = train.TrainConfig(**fields)
    self.config = config
    self.run = train.make_train(config)
    self.one = train.make_train(config.replace(updates_per_collect=1))
    state = jax.jit(self.run.init)(jax.random.key(seed))
    jax.block_until_ready(state)
    init_s = time.perf_counter() - t0
    one = jax.jit(self.one.train_step, donate_argnums=0)
    t0 = time.perf_counter()
    self.one_step = one.lower(state).compile()
    compile_one_s = time.perf_counter() - t0
    for _ in range(warm_steps):
      state, _ = self.one_step(state)
    t0 = time.perf_counter()
    self.step = jax.jit(self.run.train_step, donate_argnums=0).lower(state).compile()
    compile_step_s = time.perf_counter() - t0
    self.eval_key = jax.random.key(seed + 1)
    t0 = time.perf_counter()
    self.evaluate = jax.jit(self.run.evaluate).lower(state, self.eval_key).compile()
    compile_eval_s = time.perf_counter() - t0
    jax.block_until_ready(state)
    self.state = state
    return dict(init_s=init_s, compile_step_s=compile_step_s, compile_eval_s=compile_eval_s,
                compile_one_s=compile_one_s, flops=self.update_flops(state),
                roma_jax=sys.modules["roma_jax"].__file__,
                config={k: getattr(config, k) for k in fields})

  def update_flops(self, state) -> dict:
    """XLA's FLOPs of one gradient step on a batch drawn from the warm replay: {"all": f}
    for code that always runs every slot, else {width: f} for each width it can run."""
    c = self.config
    key = jax.random.key(7)
    if c.prioritized_replay:
      batch, _ = jax.jit(rb.replay_sample_prioritized, static_argnums=(2, 4, 5))(
          state.buffer, key, c.batch_size, 0.6, c.n_step, c.gamma)
    else:
      batch = jax.jit(rb.replay_sample, static_argnums=(2, 3, 4))(
          state.buffer, key, c.batch_size, c.n_step, c.gamma)
    args = (state.params, state.target_params, state.opt_state, batch, key)
    flops = lambda fn: float(jax.jit(fn).lower(*args).compile().cost_analysis()["flops"])
    try:
      from roma_jax.agent import learner
      widths = learner.slot_widths(c, batch.obs.patch_mask.shape[1])
    except (ImportError, AttributeError):
      return {"all": flops(self.run.gradient_step)}
    return {str(w): flops(functools.partial(self.run.gradient_step, num_slots=w))
            for w in widths}

  def time(self, what: str) -> dict:
    t0 = time.perf_counter()
    if what == "eval":
      out = self.evaluate(self.state, self.eval_key)
      jax.block_until_ready(out)
      return dict(seconds=time.perf_counter() - t0)
    step = self.step if what == "step" else self.one_step
    self.state, metrics = step(self.state)
    jax.block_until_ready((self.state, metrics))
    seconds = time.perf_counter() - t0
    slots = metrics.get("update_slots")
    return dict(seconds=seconds, update_slots=None if slots is None else float(slots))


def main():
  worker = Worker()
  for line in sys.stdin:
    request = json.loads(line)
    op = request.pop("op")
    if op == "quit":
      break
    try:
      answer = getattr(worker, op)(**request)
    except Exception as e:  # the driver prints it as one line
      answer = dict(error=f"{type(e).__name__}: {e}")
    print(json.dumps(answer, default=lambda x: np.asarray(x).tolist()), flush=True)


if __name__ == "__main__":
  main()
