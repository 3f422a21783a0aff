"""The training loop of launch/train.py as a function, for launchers and library callers.

    from launch.runner import run_training
    rows = run_training(config, seeds=[0, 1, 2], logdir="runs/fill_gt")

Defines no absl flags on purpose: absl keeps one global flag registry, so launch.train
and launch.experiment (which both have --seed, --num_seeds, --total_steps, ...) could not
share a module that defines them.

Writes <logdir>/metrics.csv (one row per evaluation per seed, appended as it goes),
<logdir>/config.json, checkpoints <logdir>/checkpoint.msgpack (atomically replaced; with
keep_checkpoints_from, earlier ones kept as <logdir>/snapshots/checkpoint_<steps>.msgpack)
and, if tensorboardX is installed, TensorBoard events.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import os
import time
from typing import Callable, Sequence

AGENTS = ("roma", "rodqn", "gt")  # == roma_jax.agent.networks.AGENTS (no jax import here)
SETTINGS = ("paper", "shared", "shared_1000", "shared_2000")  # == roma_jax.settings.SETTING_NAMES
# grad_norm: the mean global gradient norm before the clip over the last collection's
# updates (compare it with max_grad_norm). intrinsic_reward: the mean curiosity bonus
# per replayed sample over those updates (TrainConfig.curiosity_scale; NaN when it is off).
# Files written before a column existed lack it (a resumed run fills it with "").
CSV_COLUMNS = ("env_steps", "seed", "success_rate", "return", "loss", "dqn_loss", "model_loss",
               "grad_norm", "intrinsic_reward", "epsilon", "train_success_rate",
               "train_return", "updates", "wall_s")


class RunSetupError(ValueError):
  """A problem with the arguments or the logdir of a run that the caller can fix (the
  launchers turn it into a usage error)."""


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


def _print(message: str) -> None:
  print(message, flush=True)


def run_training(config, seeds: Sequence[int], logdir: str, *, resume: bool = False,
                 checkpoint_every: int = 100_000, keep_checkpoints_from: int | None = None,
                 distributed: bool = False, log: Callable[[str], None] = _print) -> list[dict]:
  """Trains `config` for every seed (vmapped, one process) and returns the rows of the
  last evaluation (one per seed; empty if a resumed run had nothing left to do).

  resume: continue the run in `logdir` from its checkpoint; only config.total_steps may
    differ from the saved run (to extend it). Without it, a logdir holding a checkpoint
    is refused. Both problems raise RunSetupError (a ValueError).
  keep_checkpoints_from: keep every checkpoint written at this many env steps or more as
    <logdir>/snapshots/checkpoint_<steps>.msgpack (each costs one checkpoint's size on
    disk), e.g. to read a run's values before and after it breaks. None: only the latest.
  distributed: call jax.distributed.initialize() first; process k then trains seeds
    s + k * len(seeds) into <logdir>/process_<k>.
  log: receives the progress lines.
  """
  import jax
  import numpy as np
  from roma_jax import checkpoint, train

  seeds = [int(s) for s in seeds]
  if not seeds:
    raise RunSetupError("run_training needs at least one seed")
  if checkpoint_every <= 0:
    raise RunSetupError(f"checkpoint_every must be positive, got {checkpoint_every}")
  if keep_checkpoints_from is not None and keep_checkpoints_from < 0:
    raise RunSetupError(f"keep_checkpoints_from must be >= 0 env steps (or unset), got "
                        f"{keep_checkpoints_from}")
  if distributed:
    # Coordinator address, process count and id come from the environment / cluster.
    jax.distributed.initialize()
    logdir = os.path.join(logdir, f"process_{jax.process_index()}")
    seeds = [s + jax.process_index() * len(seeds) for s in seeds]
  os.makedirs(logdir, exist_ok=True)
  run_info = dict(config=dataclasses.asdict(config), seeds=seeds)
  ckpt_path = os.path.join(logdir, "checkpoint.msgpack")
  config_path = os.path.join(logdir, "config.json")
  if resume:
    if not os.path.exists(ckpt_path):
      raise RunSetupError(f"--resume: no checkpoint at {ckpt_path}")
    with open(config_path) as f:
      saved = json.load(f)
    # A resumed run may be extended (another --total_steps); everything else must match.
    # A TrainConfig field added after the run was saved counts as its default value: new
    # fields default to the behaviour the code had before them.
    defaults = json.loads(json.dumps(dataclasses.asdict(train.TrainConfig())))
    comparable = lambda info: {**info, "config": {
        k: v for k, v in {**defaults, **info["config"]}.items() if k != "total_steps"}}
    if comparable(saved) != comparable(json.loads(json.dumps(run_info))):
      raise RunSetupError(f"--resume: the flags differ from the run in {logdir} "
                          f"(saved {config_path}); rerun with the same flags")
    with open(config_path, "w") as f:
      json.dump(run_info, f, indent=2)
  else:
    if os.path.exists(ckpt_path):
      raise RunSetupError(f"{logdir} already holds a run; pass --resume to continue it "
                          "or choose another --logdir")
    with open(config_path, "w") as f:
      json.dump(run_info, f, indent=2)

  trainer = train.make_train(config)
  keys = jax.vmap(jax.random.key)(np.asarray(seeds, np.uint32))
  state = jax.jit(jax.vmap(trainer.init))(keys)
  if resume:
    state = checkpoint.restore(ckpt_path, state)
    log(f"resumed from {ckpt_path} at {int(np.asarray(state.env_steps)[0]):,} env steps")
  state = train.shard_over_seeds(state, len(seeds))
  train_step = jax.jit(jax.vmap(trainer.train_step), donate_argnums=0)
  evaluate = jax.jit(jax.vmap(trainer.evaluate))
  eval_keys = lambda steps: jax.vmap(lambda k: jax.random.fold_in(k, steps))(keys)

  start_steps = int(np.asarray(state.env_steps)[0])
  metrics_log = MetricsLog(os.path.join(logdir, "metrics.csv"),
                           start_steps if resume else None)
  tb = _tensorboard(logdir)
  log(f"training {config.agent} on {config.task}: {len(seeds)} seed(s), "
      f"{config.total_steps:,} samples each, {config.num_train_steps} train steps of "
      f"{config.samples_per_step:,} samples and {config.updates_per_collect} updates; "
      f"logdir {logdir}")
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
                       grad_norm=m.get("grad_norm", float("nan")),
                       intrinsic_reward=m.get("intrinsic_reward", float("nan")),
                       epsilon=m.get("epsilon", 1.0),
                       train_success_rate=m.get("train_success_rate", float("nan")),
                       train_return=m.get("train_return", float("nan")),
                       updates=int(m.get("updates", 0)), wall_s=round(time.time() - t0, 2)))
      if tb is not None:
        for k in ("success_rate", "return", "loss", "model_loss"):
          if np.isfinite(rows[-1][k]):  # losses are NaN before the first update
            tb.add_scalar(f"seed_{seed}/{k}", rows[-1][k], steps)
    metrics_log.append(rows)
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
      log(f"[{steps:>8,}/{config.total_steps:,}] {rate:8,.0f} samples/s | eval success "
          f"{sr:5.1%} return {np.mean([r['return'] for r in rows]):7.2f} | loss "
          f"{np.mean(metrics['loss']):.4f} eps {np.mean(metrics['epsilon']):.2f} | "
          f"ETA {eta / 60:5.1f} min")
    if steps % checkpoint_every == 0 or steps >= config.total_steps:
      checkpoint.save(ckpt_path, state)
      if keep_checkpoints_from is not None and steps >= keep_checkpoints_from:
        checkpoint.keep_copy(ckpt_path, os.path.join(logdir, "snapshots",
                                                     f"checkpoint_{steps}.msgpack"))
  final = ", ".join(f"seed {r['seed']}: {r['success_rate']:.1%}" for r in rows) or "n/a"
  log(f"done: {config.agent} on {config.task}, {steps:,} samples/seed in "
      f"{(time.time() - t0) / 60:.1f} min; final success rate {final}; metrics in "
      f"{os.path.join(logdir, 'metrics.csv')}")
  if tb is not None:
    tb.close()
  return rows
