"""The training loop of launch/train.py as a function, and the launchers' shared CLI parts.

    from launch.runner import run_training
    rows = run_training(config, seeds=[0, 1, 2], logdir="runs/fill_gt")

Defines no absl flags on purpose: absl keeps one global flag registry, so launch.train
and launch.experiment (which both have --seed, --num_seeds, --total_steps, ...) could not
share a module that defines them. Importing it does not import jax.

Writes <logdir>/metrics.csv (one row per evaluation per seed, appended as it goes),
<logdir>/config.json, checkpoints <logdir>/checkpoint.msgpack (atomically replaced, every
`checkpoint_every` samples and every `checkpoint_every_s` seconds; with
keep_checkpoints_from, earlier ones kept as <logdir>/snapshots/checkpoint_<steps>.msgpack)
and, if tensorboardX is installed, TensorBoard events. Progress goes to `log`: a line per
evaluation and at least every `progress_every_s` seconds (one per train step at most).
"""
from __future__ import annotations

import csv
import dataclasses
import json
import logging
import os
import sys
import time
from typing import Callable, Sequence

from roma_jax import config as config_lib

AGENTS = config_lib.AGENTS
SETTINGS = config_lib.SETTING_NAMES
# grad_norm: the mean global gradient norm before the clip over the last collection's
# updates (compare it with max_grad_norm).
# wall_s: seconds since the run began (compiles included), continued across resumes.
# Files written before a column existed lack it (a resumed run fills it with ""); files
# written with intrinsic_reward (curiosity_scale's bonus, a retired switch: tag
# retired-switches) still read, and a resumed run drops that column.
CSV_COLUMNS = ("env_steps", "seed", "success_rate", "return", "loss", "dqn_loss", "model_loss",
               "grad_norm", "epsilon", "train_success_rate", "train_return", "updates",
               "wall_s")
MAX_SEED = 2 ** 32 - 1  # seeds are uint32 PRNG keys
# The --setting and --set help both launchers give.
SETTING_HELP = ("Named hyperparameters (roma_jax.config.SETTINGS) that --set overrides: "
                + "; ".join(f"{k}: {v[0]}" for k, v in config_lib.SETTINGS.items()) + ".")
SET_HELP = ("key=value: any TrainConfig field over --setting's values, typed by the field "
            "(true/false, 5e4, none), e.g. --set=learning_rate=1e-4; repeatable. --set=help "
            "lists the fields.")


class RunSetupError(ValueError):
  """A problem with the arguments or the logdir of a run that the caller can fix (the
  launchers print it as a one-line usage error)."""


# ------------------------------------------------------------------------- CLI helpers
def quiet_startup() -> None:
  """Silences the start-up messages a CPU user cannot act on (jax's INFO line about the
  missing TPU backend); jax's warnings stay. Call before jax initialises a backend."""
  logging.getLogger("jax._src.xla_bridge").setLevel(logging.WARNING)


def run_cli(main: Callable, prog: str) -> None:
  """absl's app.run(main), with every usage error (a bad flag value, an unknown flag,
  app.UsageError or RunSetupError from main) printed as one line on stderr, exit code 2:
  no --help dump, no traceback."""
  from absl import app, flags

  def parse(argv):
    try:
      return flags.FLAGS(argv)
    except flags.Error as e:
      usage_exit(prog, f"{e}; see --help")

  def wrapped(argv):
    try:
      return main(argv)
    except (app.UsageError, RunSetupError) as e:
      usage_exit(prog, str(e))

  quiet_startup()
  app.run(wrapped, flags_parser=parse)


def usage_exit(prog: str, message: str) -> None:
  message = " ".join(str(message).split())  # one line
  print(f"{prog}: error: {message}", file=sys.stderr, flush=True)
  sys.exit(2)


def print_fields_and_exit() -> None:
  """`--set=help`: every TrainConfig field with its type, default and help."""
  width = max(map(len, config_lib.FIELD_NAMES))
  print("TrainConfig fields for --set key=value (roma_jax/config.py):")
  for name, text in config_lib.field_help().items():
    print(f"  {name:<{width}}  {text}")
  sys.exit(0)


def check_seeds(first: int, count: int) -> None:
  if count < 1:
    raise RunSetupError(f"--num_seeds must be >= 1, got {count}")
  if first < 0:
    raise RunSetupError(f"--seed must be >= 0, got {first}")
  if first + count - 1 > MAX_SEED:
    raise RunSetupError(f"--seed + --num_seeds - 1 must be <= {MAX_SEED} (uint32 keys), got "
                        f"{first + count - 1}")


def check_logdir(logdir: str, flag: str = "--logdir") -> None:
  """RunSetupError unless `logdir` is (or can be made) a writable folder. Creates nothing."""
  if not logdir or not logdir.strip():
    raise RunSetupError(f"{flag} is empty")
  path = os.path.abspath(logdir)
  if os.path.exists(path) and not os.path.isdir(path):
    raise RunSetupError(f"{flag}={logdir}: exists and is not a folder")
  parent = path
  while not os.path.exists(parent):
    parent = os.path.dirname(parent)
  if not os.path.isdir(parent):
    raise RunSetupError(f"{flag}={logdir}: {parent} is a file, not a folder")
  if not os.access(parent, os.W_OK | os.X_OK):
    raise RunSetupError(f"{flag}={logdir}: {parent} is not writable")
  if parent != path and os.path.realpath(parent).startswith(("/proc", "/sys")):
    raise RunSetupError(f"{flag}={logdir}: cannot create folders under {parent}")


def round_total_steps(total_steps: int, samples_per_step: int,
                      log: Callable[[str], None]) -> int:
  """total_steps rounded up to whole collections (num_envs x collect_steps samples),
  saying so when it changes."""
  rounded = -(-total_steps // samples_per_step) * samples_per_step
  if rounded != total_steps:
    log(f"note: total_steps {total_steps:,} rounded up to {rounded:,}, a multiple of the "
        f"{samples_per_step:,} samples per collection (num_envs x collect_steps)")
  return rounded


def saved_run(logdir: str) -> tuple[dict, list[int]]:
  """(config fields, seeds) of the run in `logdir` (its config.json). A field added since
  that run counts as its default (new fields default to the behaviour before them); a
  retired one is dropped at its old default (config_lib.config_from_record)."""
  path = os.path.join(logdir, "config.json")
  if not os.path.exists(path):
    raise RunSetupError(f"--resume: {logdir} holds no run (no config.json)")
  try:
    with open(path) as f:
      info = json.load(f)
    saved = info["config"]
    seeds = [int(s) for s in info["seeds"]]
  except (ValueError, KeyError, TypeError) as e:
    raise RunSetupError(f"--resume: {path} is unreadable ({type(e).__name__}: {e})") from e
  try:
    fields = jsonable(dataclasses.asdict(config_lib.config_from_record(saved)))
  except (ValueError, TypeError) as e:
    raise RunSetupError(f"--resume: {path}: {e}") from e
  return fields, seeds


def config_diff(saved: dict, wanted: dict, ignore=("total_steps",)) -> list[str]:
  keys = sorted((set(saved) | set(wanted)) - set(ignore))
  return [k for k in keys if saved.get(k, "<missing>") != wanted.get(k, "<missing>")]


def describe_diff(saved: dict, wanted: dict, keys, saved_as: str = "run has") -> str:
  return "; ".join(f"{k}: {saved_as} {saved.get(k, '<missing>')!r}, requested "
                   f"{wanted.get(k, '<missing>')!r}" for k in keys)


def jsonable(obj):
  return json.loads(json.dumps(obj))


def _clock(seconds: float) -> str:
  seconds = max(int(round(seconds)), 0)
  h, rest = divmod(seconds, 3600)
  return f"{h}:{rest // 60:02d}:{rest % 60:02d}" if h else f"{rest // 60}:{rest % 60:02d}"


# ------------------------------------------------------------------------- files
class MetricsLog:
  """metrics.csv, appended and flushed per evaluation so that a crash loses nothing."""

  def __init__(self, path: str, resume_from_steps: int | None):
    self.path = path
    self.rows_kept = []
    if resume_from_steps is not None and os.path.exists(path):
      # Drop rows written after the checkpoint: the resumed run writes them again.
      with open(path) as f:
        rows = [r for r in csv.DictReader(f) if int(r["env_steps"]) <= resume_from_steps]
      self._rewrite(rows)
      self.rows_kept = rows
    elif not os.path.exists(path) or resume_from_steps is None:
      self._rewrite([])

  def _rewrite(self, rows):
    tmp = self.path + ".tmp"
    with open(tmp, "w", newline="") as f:
      w = csv.DictWriter(f, fieldnames=CSV_COLUMNS, extrasaction="ignore")  # retired columns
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


# ------------------------------------------------------------------------- the loop
def run_training(config, seeds: Sequence[int], logdir: str, *, resume: bool = False,
                 checkpoint_every: int = 100_000, checkpoint_every_s: float | None = 600.0,
                 keep_checkpoints_from: int | None = None, distributed: bool = False,
                 progress_every_s: float = 30.0,
                 log: Callable[[str], None] = _print) -> list[dict]:
  """Trains `config` for every seed (vmapped, one process) and returns the rows of the
  last evaluation (one per seed; empty if a resumed run had nothing left to do).

  resume: continue the run in `logdir` from its checkpoint; only config.total_steps may
    differ from the saved run (to extend it). Without it, a logdir holding a checkpoint
    is refused. Both problems raise RunSetupError (a ValueError) before anything is
    written. The wall clock (metrics' wall_s) continues from the checkpoint's.
  checkpoint_every: samples between checkpoints; checkpoint_every_s: seconds between
    checkpoints as well (None: by samples only). The last train step always saves one.
  keep_checkpoints_from: keep every checkpoint written at this many env steps or more as
    <logdir>/snapshots/checkpoint_<steps>.msgpack (each costs one checkpoint's size on
    disk), e.g. to read a run's values before and after it breaks. None: only the latest.
  distributed: call jax.distributed.initialize() first; process k then trains seeds
    s + k * len(seeds) into <logdir>/process_<k>.
  progress_every_s: a progress line at least this often (between train steps).
  log: receives the progress lines.
  """
  seeds = [int(s) for s in seeds]
  if not seeds:
    raise RunSetupError("run_training needs at least one seed")
  check_seeds(min(seeds), 1)
  check_seeds(max(seeds), 1)
  if checkpoint_every <= 0:
    raise RunSetupError(f"checkpoint_every must be positive, got {checkpoint_every}")
  if checkpoint_every_s is not None and not checkpoint_every_s > 0:
    raise RunSetupError(f"checkpoint_every_s must be positive (or None), got "
                        f"{checkpoint_every_s}")
  if keep_checkpoints_from is not None and keep_checkpoints_from < 0:
    raise RunSetupError(f"keep_checkpoints_from must be >= 0 env steps (or unset), got "
                        f"{keep_checkpoints_from}")
  try:
    config.validate()
  except ValueError as e:
    raise RunSetupError(str(e)) from e
  quiet_startup()
  import jax
  import numpy as np
  from roma_jax import checkpoint, train

  if distributed:
    # Coordinator address, process count and id come from the environment / cluster.
    jax.distributed.initialize()
    logdir = os.path.join(logdir, f"process_{jax.process_index()}")
    seeds = [s + jax.process_index() * len(seeds) for s in seeds]
  check_logdir(logdir)
  run_info = dict(config=dataclasses.asdict(config), seeds=seeds)
  ckpt_path = os.path.join(logdir, "checkpoint.msgpack")
  config_path = os.path.join(logdir, "config.json")
  if resume:
    if not os.path.exists(ckpt_path):
      raise RunSetupError(f"--resume: no checkpoint at {ckpt_path} (the run stopped before "
                          "its first one; start it again without --resume)")
    saved, saved_seeds = saved_run(logdir)
    wanted = jsonable(run_info["config"])
    diff = config_diff(saved, wanted)
    if diff:
      raise RunSetupError(f"--resume: the config differs from the run in {logdir}: "
                          f"{describe_diff(saved, wanted, diff)}")
    if saved_seeds != seeds:
      raise RunSetupError(f"--resume: the run in {logdir} trains seeds {saved_seeds}, "
                          f"requested {seeds}")
  elif os.path.exists(ckpt_path):
    raise RunSetupError(f"{logdir} already holds a run; pass --resume to continue it "
                        "or choose another --logdir")
  try:
    os.makedirs(logdir, exist_ok=True)
    with open(config_path + ".tmp", "w") as f:
      json.dump(run_info, f, indent=2)
    os.replace(config_path + ".tmp", config_path)
  except OSError as e:
    raise RunSetupError(f"--logdir={logdir}: cannot write there ({e.strerror or e})") from e

  trainer = train.make_train(config)
  keys = jax.vmap(jax.random.key)(np.asarray(seeds, np.uint32))
  state = jax.jit(jax.vmap(trainer.init))(keys)
  wall_offset = 0.0
  if resume:
    state, meta = checkpoint.restore(ckpt_path, state, with_meta=True)
    wall_offset = float(meta.get("wall_s", 0.0))
    log(f"resumed from {ckpt_path} at {int(np.asarray(state.env_steps)[0]):,} env steps "
        f"({_clock(wall_offset)} of training so far)")
  state = train.shard_over_seeds(state, len(seeds))
  train_step = jax.jit(train.map_seeds(trainer.train_step), donate_argnums=0)
  evaluate = jax.jit(jax.vmap(trainer.evaluate))
  eval_keys = lambda steps: jax.vmap(lambda k: jax.random.fold_in(k, steps))(keys)

  start_steps = int(np.asarray(state.env_steps)[0])
  metrics_log = MetricsLog(os.path.join(logdir, "metrics.csv"),
                           start_steps if resume else None)
  if resume and not meta.get("wall_s") and metrics_log.rows_kept:  # an older checkpoint
    wall_offset = max(float(r["wall_s"] or 0) for r in metrics_log.rows_kept)
  tb = _tensorboard(logdir)
  log(f"training {config.agent} on {config.task}: {len(seeds)} seed(s) {seeds_text(seeds)}, "
      f"{config.total_steps:,} samples each in {config.num_train_steps} train steps of "
      f"{config.samples_per_step:,} samples and {config.updates_per_collect} updates; "
      f"logdir {logdir}")
  log("compiling (about a minute on CPU; the wall clock includes it)")
  t0 = time.time()
  wall = lambda: wall_offset + time.time() - t0
  # Compiled ahead, so the rates (and the ETA) of the first progress line are steady ones.
  train_step = train_step.lower(state).compile()
  evaluate = evaluate.lower(state, eval_keys(start_steps)).compile()
  log(f"compiled in {_clock(time.time() - t0)}; a progress line per evaluation and at least "
      f"every {progress_every_s:g} s")
  last_metrics = None
  last_success = None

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
                       epsilon=m.get("epsilon", 1.0),
                       train_success_rate=m.get("train_success_rate", float("nan")),
                       train_return=m.get("train_return", float("nan")),
                       updates=int(m.get("updates", 0)), wall_s=round(wall(), 2)))
      if tb is not None:
        for k in ("success_rate", "return", "loss", "model_loss"):
          if np.isfinite(rows[-1][k]):  # losses are NaN before the first update
            tb.add_scalar(f"seed_{seed}/{k}", rows[-1][k], steps)
    metrics_log.append(rows)
    return rows

  def save_checkpoint(state, steps):
    checkpoint.save(ckpt_path, state, meta=dict(env_steps=steps, wall_s=round(wall(), 3)))
    if keep_checkpoints_from is not None and steps >= keep_checkpoints_from:
      checkpoint.keep_copy(ckpt_path, os.path.join(logdir, "snapshots",
                                                   f"checkpoint_{steps}.msgpack"))

  rows = do_eval(state, 0) if start_steps == 0 else []
  earlier = rows or [r for r in metrics_log.rows_kept
                     if r["env_steps"] == metrics_log.rows_kept[-1]["env_steps"]]
  if earlier:  # the last evaluation so far (a resumed run's from metrics.csv)
    last_success = (int(earlier[0]["env_steps"]),
                    float(np.mean([float(r["success_rate"]) for r in earlier])))
  steps = start_steps
  rate_from = (time.time(), start_steps)  # rates count from here (compiled, evaluated)
  last_line = last_ckpt = time.time()
  while steps < config.total_steps:
    state, metrics = train_step(state)
    steps += config.samples_per_step
    metrics = jax.device_get(metrics)
    metrics["loss"] = metrics["dqn_loss"] + config.model_beta * metrics.get(
        "model_loss", np.zeros_like(metrics["dqn_loss"]))
    last_metrics = metrics
    evaluated = steps % config.eval_every == 0 or steps >= config.total_steps
    if evaluated:
      rows = do_eval(state, steps)
      last_success = (steps, float(np.mean([r["success_rate"] for r in rows])))
    now = time.time()
    if evaluated or now - last_line >= progress_every_s:
      log(progress_line(steps, config, len(seeds), now, t0, start_steps, rate_from,
                        wall(), last_success, metrics))
      last_line = now
    if (steps % checkpoint_every == 0 or steps >= config.total_steps
        or (checkpoint_every_s is not None and now - last_ckpt >= checkpoint_every_s)):
      save_checkpoint(state, steps)
      last_ckpt = time.time()
  final = ", ".join(f"seed {r['seed']}: {r['success_rate']:.1%}" for r in rows) or "n/a"
  size = os.path.getsize(ckpt_path) / 2 ** 20 if os.path.exists(ckpt_path) else 0.0
  log(f"done: {config.agent} on {config.task}, {steps:,} samples/seed, "
      f"{_clock(time.time() - t0)} in this session, {_clock(wall())} in all; final "
      f"success rate {final}\n"
      f"  curve:      {os.path.join(logdir, 'metrics.csv')} (one row per evaluation)\n"
      f"  config:     {config_path}\n"
      f"  checkpoint: {ckpt_path} ({size:.1f} MB; extend with --resume "
      f"--logdir={logdir} --total_steps=N)")
  if tb is not None:
    tb.close()
  return rows


def seeds_text(seeds) -> str:
  return f"[{seeds[0]}]" if len(seeds) == 1 else f"[{seeds[0]}..{seeds[-1]}]"


def progress_line(steps, config, num_seeds, now, t0, start_steps, rate_from, wall_s,
                  last_success, metrics) -> str:
  """[  10,000/25,000  40%] 52 samples/s 21 updates/s | eval success 12.5% at 10,000 |
  loss 0.0123 eps 0.95 | elapsed 3:12 ETA 4:48 (rates over all seeds; ETA >= 0)."""
  import numpy as np
  t_ref, s_ref = rate_from
  if steps > s_ref and now > t_ref:  # since the loop began (compiles excluded)
    per_seed = (steps - s_ref) / (now - t_ref)
  else:
    per_seed = (steps - start_steps) / max(now - t0, 1e-9)
  remaining = max(config.total_steps - steps, 0)
  eta = remaining / per_seed if per_seed > 0 else float("inf")
  updates_per_s = per_seed * num_seeds * config.updates_per_collect / config.samples_per_step
  success = ("eval success n/a" if last_success is None else
             f"eval success {last_success[1]:5.1%} at {last_success[0]:,}")
  pct = 100.0 * steps / config.total_steps
  return (f"[{steps:>9,}/{config.total_steps:,} {pct:3.0f}%] {per_seed * num_seeds:,.0f} "
          f"samples/s {updates_per_s:,.1f} updates/s | {success} | loss "
          f"{np.mean(metrics['loss']):.4f} eps {np.mean(metrics['epsilon']):.2f} | elapsed "
          f"{_clock(wall_s)} ETA {_clock(eta) if np.isfinite(eta) else 'n/a'}")
