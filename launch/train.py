"""Train ROMA (or a baseline) on a Grid Kitchen task.

    python -m launch.train --task=toast_bread                 # ROMA, 500K samples, cpu preset
    python -m launch.train --task=fill_cup --agent=gt --num_seeds=3 --logdir=runs/fill_gt
    python -m launch.train --logdir=runs/fill_gt --resume     # continue after a crash

Writes <logdir>/metrics.csv (one row per evaluation per seed, appended as it goes),
<logdir>/config.json, checkpoints <logdir>/checkpoint.msgpack (atomically replaced) and,
if tensorboardX is installed (pip install -e ".[tensorboard]"), TensorBoard events.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import os
import time

from absl import app, flags

FLAGS = flags.FLAGS
_AGENTS = ("roma", "rodqn", "gt")
flags.DEFINE_string("task", "toast_bread", "Grid Kitchen task (see README).")
flags.DEFINE_enum("agent", "roma", _AGENTS, "Agent: ROMA, Relational Object-DQN, ground truth.")
flags.DEFINE_enum("preset", "cpu", ["cpu", "paper"], "Environment and network sizes.")
flags.DEFINE_integer("seed", 0, "First seed; seeds are seed .. seed+num_seeds-1.")
flags.DEFINE_integer("num_seeds", 1, "Independent seeds trained together (vmapped).")
flags.DEFINE_integer("total_steps", 500_000, "Environment samples per seed.")
flags.DEFINE_string("logdir", "runs/default", "Where metrics, config and checkpoints go.")
flags.DEFINE_bool("resume", False, "Continue the run in --logdir from its checkpoint.")
flags.DEFINE_integer("checkpoint_every", 100_000, "Environment steps between checkpoints.")
flags.DEFINE_bool("randomize_layout", False, "Random object placements every episode.")
flags.DEFINE_bool("distributed", False, "Call jax.distributed.initialize() first (multi-host: "
                  "process k trains seeds seed + k*num_seeds ... into <logdir>/process_<k>).")
# Hyperparameter overrides (Table 3 defaults live in roma_jax.train.TrainConfig).
flags.DEFINE_float("learning_rate", None, "AdamW learning rate.")
flags.DEFINE_integer("updates_per_collect", None, "Gradient steps per collection phase (m).")
flags.DEFINE_integer("collect_steps", None, "Steps per env per collection phase (T / envs).")
flags.DEFINE_integer("num_envs", None, "Parallel environments per seed.")
flags.DEFINE_integer("batch_size", None, "Replay batch size.")
flags.DEFINE_integer("replay_capacity", None, "Replay capacity (transitions).")
flags.DEFINE_float("gamma", None, "Discount.")
flags.DEFINE_float("target_smoothing", None, "Soft target update coefficient (eta_2).")
flags.DEFINE_float("max_grad_norm", None, "Global-norm gradient clip.")
flags.DEFINE_integer("epsilon_decay_steps", None, "Steps to anneal epsilon 1 -> 0.1.")
flags.DEFINE_integer("eval_every", None, "Environment steps between evaluations.")
flags.DEFINE_integer("eval_frames", None, "Frames per evaluation.")
flags.DEFINE_float("model_beta", None, "Object-model loss coefficient.")
flags.DEFINE_float("model_tau", None, "Object-model temperature.")
flags.DEFINE_float("model_clip", None, "Object-model clip m (<= 0 disables it).")
flags.DEFINE_integer("max_episode_steps", None, "Episode time limit.")

_OVERRIDES = ("learning_rate", "updates_per_collect", "collect_steps", "num_envs", "batch_size",
              "replay_capacity", "gamma", "target_smoothing", "max_grad_norm",
              "epsilon_decay_steps", "eval_every", "eval_frames", "model_beta", "model_tau",
              "model_clip", "max_episode_steps")
CSV_COLUMNS = ("env_steps", "seed", "success_rate", "return", "loss", "dqn_loss", "model_loss",
               "epsilon", "train_success_rate", "train_return", "updates", "wall_s")


def config_from_flags():
  from roma_jax.train import TrainConfig
  import roma_jax
  if FLAGS.task not in roma_jax.TASK_NAMES:
    raise app.UsageError(f"--task={FLAGS.task!r} is not a task; valid: "
                         f"{', '.join(roma_jax.TASK_NAMES)}")
  if FLAGS.num_seeds < 1:
    raise app.UsageError(f"--num_seeds must be >= 1, got {FLAGS.num_seeds}")
  overrides = {k: FLAGS[k].value for k in _OVERRIDES if FLAGS[k].value is not None}
  if "model_clip" in overrides and overrides["model_clip"] <= 0:
    overrides["model_clip"] = None
  config = TrainConfig(task=FLAGS.task, agent=FLAGS.agent, preset=FLAGS.preset,
                       total_steps=FLAGS.total_steps,
                       randomize_layout=FLAGS.randomize_layout, **overrides)
  try:
    return config.validate()
  except ValueError as e:
    raise app.UsageError(str(e)) from e


class MetricsLog:
  """metrics.csv, appended and flushed per evaluation so that a crash loses nothing."""

  def __init__(self, path: str, resume_from_steps: int | None):
    self.path = path
    if resume_from_steps is not None and os.path.exists(path):
      # Drop rows written after the checkpoint: the resumed run writes them again.
      with open(path) as f:
        rows = [r for r in csv.DictReader(f) if int(r["env_steps"]) <= resume_from_steps]
      self._rewrite(rows)
    elif not os.path.exists(path) or resume_from_steps is None:
      self._rewrite([])

  def _rewrite(self, rows):
    tmp = self.path + ".tmp"
    with open(tmp, "w", newline="") as f:
      w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
      w.writeheader()
      w.writerows(rows)
    os.replace(tmp, self.path)

  def append(self, rows):
    with open(self.path, "a", newline="") as f:
      w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
      w.writerows(rows)
      f.flush()
      os.fsync(f.fileno())


def _tensorboard(logdir):
  try:
    from tensorboardX import SummaryWriter
  except ImportError:
    return None
  return SummaryWriter(logdir)


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  config = config_from_flags()
  import jax
  import numpy as np
  from roma_jax import checkpoint, train

  logdir, first_seed = FLAGS.logdir, FLAGS.seed
  if FLAGS.distributed:
    # Coordinator address, process count and id come from the environment / cluster.
    jax.distributed.initialize()
    logdir = os.path.join(logdir, f"process_{jax.process_index()}")
    first_seed += jax.process_index() * FLAGS.num_seeds
  os.makedirs(logdir, exist_ok=True)
  seeds = list(range(first_seed, first_seed + FLAGS.num_seeds))
  run_info = dict(config=dataclasses.asdict(config), seeds=seeds)
  ckpt_path = os.path.join(logdir, "checkpoint.msgpack")
  config_path = os.path.join(logdir, "config.json")
  if FLAGS.resume:
    if not os.path.exists(ckpt_path):
      raise app.UsageError(f"--resume: no checkpoint at {ckpt_path}")
    with open(config_path) as f:
      saved = json.load(f)
    # A resumed run may be extended (another --total_steps); everything else must match.
    comparable = lambda info: {**info, "config": {k: v for k, v in info["config"].items()
                                                  if k != "total_steps"}}
    if comparable(saved) != comparable(json.loads(json.dumps(run_info))):
      raise app.UsageError(f"--resume: the flags differ from the run in {logdir} "
                           f"(saved {config_path}); rerun with the same flags")
    with open(config_path, "w") as f:
      json.dump(run_info, f, indent=2)
  else:
    if os.path.exists(ckpt_path):
      raise app.UsageError(f"{logdir} already holds a run; pass --resume to continue it "
                           "or choose another --logdir")
    with open(config_path, "w") as f:
      json.dump(run_info, f, indent=2)

  trainer = train.make_train(config)
  keys = jax.vmap(jax.random.key)(np.asarray(seeds, np.uint32))
  state = jax.jit(jax.vmap(trainer.init))(keys)
  if FLAGS.resume:
    state = checkpoint.restore(ckpt_path, state)
    print(f"resumed from {ckpt_path} at {int(np.asarray(state.env_steps)[0]):,} env steps")
  state = train.shard_over_seeds(state, len(seeds))
  train_step = jax.jit(jax.vmap(trainer.train_step), donate_argnums=0)
  evaluate = jax.jit(jax.vmap(trainer.evaluate))
  eval_keys = lambda steps: jax.vmap(lambda k: jax.random.fold_in(k, steps))(keys)

  start_steps = int(np.asarray(state.env_steps)[0])
  log = MetricsLog(os.path.join(logdir, "metrics.csv"),
                   start_steps if FLAGS.resume else None)
  tb = _tensorboard(logdir)
  print(f"training {config.agent} on {config.task}: {len(seeds)} seed(s), "
        f"{config.total_steps:,} samples each, {config.num_train_steps} train steps of "
        f"{config.samples_per_step:,} samples and {config.updates_per_collect} updates; "
        f"logdir {logdir}", flush=True)
  t0 = time.time()
  last_metrics = None

  def do_eval(state, steps):
    ev = jax.device_get(evaluate(state, eval_keys(steps)))
    rows = []
    for i, seed in enumerate(seeds):
      m = {k: float(np.asarray(v)[i]) for k, v in (last_metrics or {}).items()}
      rows.append(dict(env_steps=steps, seed=seed, success_rate=float(ev["success_rate"][i]),
                       **{"return": float(ev["episode_return"][i])},
                       loss=m.get("loss", float("nan")), dqn_loss=m.get("dqn_loss", float("nan")),
                       model_loss=m.get("model_loss", float("nan")),
                       epsilon=m.get("epsilon", 1.0),
                       train_success_rate=m.get("train_success_rate", float("nan")),
                       train_return=m.get("train_return", float("nan")),
                       updates=int(m.get("updates", 0)), wall_s=round(time.time() - t0, 2)))
      if tb is not None:
        for k in ("success_rate", "return", "loss", "model_loss"):
          if np.isfinite(rows[-1][k]):  # losses are NaN before the first update
            tb.add_scalar(f"seed_{seed}/{k}", rows[-1][k], steps)
    log.append(rows)
    return rows

  rows = do_eval(state, 0) if start_steps == 0 else []
  steps = start_steps
  while steps < config.total_steps:
    state, metrics = train_step(state)
    steps += config.samples_per_step
    metrics = jax.device_get(metrics)
    metrics["loss"] = metrics["dqn_loss"] + config.model_beta * metrics.get(
        "model_loss", np.zeros_like(metrics["dqn_loss"]))
    last_metrics = metrics
    if steps % config.eval_every == 0 or steps >= config.total_steps:
      rows = do_eval(state, steps)
      elapsed = time.time() - t0
      rate = (steps - start_steps) * len(seeds) / max(elapsed, 1e-9)
      eta = (config.total_steps - steps) * len(seeds) / max(rate, 1e-9)
      sr = np.mean([r["success_rate"] for r in rows])
      print(f"[{steps:>8,}/{config.total_steps:,}] {rate:8,.0f} samples/s | eval success "
            f"{sr:5.1%} return {np.mean([r['return'] for r in rows]):7.2f} | loss "
            f"{np.mean(metrics['loss']):.4f} eps {np.mean(metrics['epsilon']):.2f} | "
            f"ETA {eta / 60:5.1f} min", flush=True)
    if steps % FLAGS.checkpoint_every == 0 or steps >= config.total_steps:
      checkpoint.save(ckpt_path, state)
  final = ", ".join(f"seed {r['seed']}: {r['success_rate']:.1%}" for r in rows) or "n/a"
  print(f"done: {config.agent} on {config.task}, {steps:,} samples/seed in "
        f"{(time.time() - t0) / 60:.1f} min; final success rate {final}; metrics in "
        f"{os.path.join(logdir, 'metrics.csv')}")
  if tb is not None:
    tb.close()


if __name__ == "__main__":
  app.run(main)
