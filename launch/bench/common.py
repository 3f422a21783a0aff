"""What the benchmark suites share: the flags, the valid-action sampler, timers, the
interleaved rounds, and the writers of the result files.

Every suite writes <out>/<name>.json (all figures, the machine from launch/_machine.py,
the flags and the command) and <out>/<name>.md. <out> is --out, by default
runs/benchmarks/ (untracked); results/benchmarks/, the committed figures, only with
--update_committed.
"""
from __future__ import annotations

import json
import os
import statistics
import sys
import time

from absl import app
from absl import flags

from launch.runner import SETTINGS

SUITE_NAMES = ["env", "train", "targets", "updates", "speed"]
DEFAULT_OUT = os.path.join("runs", "benchmarks")
COMMITTED_OUT = os.path.join("results", "benchmarks")
_REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

FLAGS = flags.FLAGS
flags.DEFINE_enum("suite", "env", SUITE_NAMES, "Which benchmark suite to run.")
flags.DEFINE_string("task", "toast_bread", "Grid Kitchen task (one of roma_jax.TASK_NAMES).")
flags.DEFINE_enum("preset", "cpu", ["cpu", "paper", "varied"], "Environment preset.")
flags.DEFINE_list("num_envs", ["1", "10", "1024"], "Numbers of parallel environments.")
flags.DEFINE_integer("steps", 64, "Scan length (env steps per env) of one jitted call; "
                     "also the number of Python steps per gym-vector timing.")
flags.DEFINE_integer("repeats", 3, "Timed repetitions (best and median are reported).")
flags.DEFINE_float("min_time", 1.0, "A timing repeats the jitted call (jax-scan) or the "
                   "--steps Python steps (gym-vector) until it lasts at least this many "
                   "seconds (estimated from a warm-up).")
flags.DEFINE_string("out", None, f"Output folder of the .json and .md files (default "
                    f"{DEFAULT_OUT}, outside the tracked results; {COMMITTED_OUT}, the "
                    "committed figures, only with --update_committed).")
flags.DEFINE_bool("update_committed", False, f"Write into {COMMITTED_OUT}/, replacing the "
                  "committed figures (run on a quiet machine; the files state it).")
flags.DEFINE_bool("gym", True, "Also benchmark the gymnasium vector env (env suite).")
flags.DEFINE_integer("seed", 0, "PRNG seed.")
flags.DEFINE_enum("agent", "roma", ["roma", "rodqn", "gt"], "Agent (train suite).")
flags.DEFINE_integer("train_steps_timed", 2, "Timed calls of the default fused train step "
                     "(train suite; after one untimed call): the number of interleaved "
                     "timing rounds.")
# launch.runner's copy of roma_jax.settings.SETTING_NAMES, so that flag parsing does not import
# jax (tests/test_benchmark.py checks they match).
flags.DEFINE_enum("setting", "shared_1000", list(SETTINGS),
                  "Named setting (roma_jax.settings) of the updates suite.")
flags.DEFINE_list("updates_per_collect", ["1000", "2000"], "Updates per collection the "
                  "updates suite times (at least two distinct values; the first is the "
                  "ratios' reference).")
flags.DEFINE_integer("reference_steps", 200, "Env steps of the Python-loop reference's timed "
                     "collection (train suite; split over the rounds).")

NUM_NAV = 8
NUM_INTERACTIONS = 8


# ------------------------------------------------------------------------ helpers
def sample_valid_actions(xp, u, patch_mask):
  """Uniform random flat actions among the valid ones.

  `u` is uniform in [0, 1) with shape [B]; `patch_mask` is bool [B, N_max]. Valid actions
  are the 8 navigation actions and, for every valid slot, its 8 interactions (flat id
  8 + slot * 8 + interaction); padded slots are never chosen. Works with numpy or
  jax.numpy as `xp`.
  """
  mask = xp.asarray(patch_mask, dtype=bool)
  count = NUM_NAV + NUM_INTERACTIONS * xp.sum(mask, axis=-1)
  k = xp.minimum(xp.floor(u * count).astype(xp.int32), count - 1)
  j = xp.maximum(k - NUM_NAV, 0)
  rank, inter = j // NUM_INTERACTIONS, j % NUM_INTERACTIONS
  ranked = xp.cumsum(mask, axis=-1)                     # 1-based rank of each valid slot
  slot = xp.argmax(mask & (ranked == (rank + 1)[..., None]), axis=-1)
  flat = NUM_NAV + slot * NUM_INTERACTIONS + inter
  return xp.where(k < NUM_NAV, k, flat).astype(xp.int32)


def summary(times: list[float], env_steps: int) -> dict:
  best, median = min(times), statistics.median(times)
  return dict(times_s=times, best_s=best, median_s=median, env_steps=env_steps,
              best_steps_per_s=env_steps / best, median_steps_per_s=env_steps / median)


def fmt_rate(x) -> str:
  if x is None:
    return "-"
  return f"{x / 1e6:.2f}M" if x >= 1e6 else f"{x / 1e3:.1f}K" if x >= 1e3 else f"{x:.0f}"


def ensure_task(task: str):
  import roma_jax
  if task not in roma_jax.TASK_NAMES:
    raise app.UsageError(f"--task={task!r} is not a Grid Kitchen task; valid tasks: "
                         f"{', '.join(roma_jax.TASK_NAMES)}")


def parse_num_envs() -> list[int]:
  try:
    values = [int(n) for n in FLAGS.num_envs]
  except ValueError:
    raise app.UsageError(f"--num_envs must be a comma-separated list of integers, got "
                         f"{','.join(FLAGS.num_envs)!r}")
  if not values or min(values) < 1:
    raise app.UsageError("--num_envs values must be >= 1")
  return values


def _is_committed_folder(path: str) -> bool:
  return os.path.realpath(path) == os.path.realpath(os.path.join(_REPO, COMMITTED_OUT))


def output_dir() -> str:
  """Where this run writes: --out, else DEFAULT_OUT; COMMITTED_OUT only with
  --update_committed (issue 64: a user's run never replaces the project's figures)."""
  if FLAGS.update_committed:
    if FLAGS.out is not None and not _is_committed_folder(FLAGS.out):
      raise app.UsageError(f"--update_committed writes to {COMMITTED_OUT}/; drop "
                           f"--out={FLAGS.out} (or drop --update_committed)")
    return os.path.join(_REPO, COMMITTED_OUT)
  out = DEFAULT_OUT if FLAGS.out is None else FLAGS.out
  if _is_committed_folder(out):
    raise app.UsageError(f"--out={out} holds the committed figures: add --update_committed "
                         f"to replace them, or choose another folder (default {DEFAULT_OUT})")
  return out


def check_output_flags():
  """Refuses a bad --out / --update_committed pair before any work."""
  output_dir()


def command() -> str:
  """The command line of this run, as the result files embed it."""
  return " ".join([entry_point()] + sys.argv[1:])


def entry_point() -> str:
  """`python -m launch.bench`, or the old alias `python -m launch.benchmark` if this run
  was started with it."""
  return ("python -m launch.benchmark" if os.path.basename(sys.argv[0]) == "benchmark.py"
          else "python -m launch.bench")


def flag_values(names) -> dict:
  """The named flags' values for the result file (--out as the folder written to)."""
  out = FLAGS.out or (COMMITTED_OUT if FLAGS.update_committed else DEFAULT_OUT)
  return {k: (out if k == "out" else FLAGS[k].value) for k in names}


def write(name: str, record: dict, md: str):
  """Writes <output_dir()>/<name>.json and .md."""
  out = output_dir()
  os.makedirs(out, exist_ok=True)
  json_path = os.path.join(out, f"{name}.json")
  md_path = os.path.join(out, f"{name}.md")
  with open(json_path, "w") as f:
    json.dump(record, f, indent=2)
    f.write("\n")
  with open(md_path, "w") as f:
    f.write(md)
  print(f"\nwrote {json_path} and {md_path}")


# ------------------------------------------------------------------------ timers
def timed_calls(fn, state, calls: int, cpu: list | None = None):
  """Calls the (donating) fn(state) -> (state, metrics) `calls` times; per-call wall
  seconds (per-call process CPU seconds are appended to `cpu` if given)."""
  import jax
  times, metrics = [], None
  for _ in range(calls):
    t0, c0 = time.perf_counter(), time.process_time()
    state, metrics = fn(state)
    jax.block_until_ready((state, metrics))
    times.append(time.perf_counter() - t0)
    if cpu is not None:
      cpu.append(time.process_time() - c0)
  return state, metrics, times


def best_median(times: list[float]) -> dict:
  return dict(times_s=times, best_s=min(times), median_s=statistics.median(times))


def compile_timed(jitted, *args):
  t0 = time.perf_counter()
  compiled = jitted.lower(*args).compile()
  return compiled, time.perf_counter() - t0


def interleaved_rounds(configs: dict) -> tuple[dict, dict]:
  """Compiles and warms up (one untimed call, which also fills the replay) the fused
  train step of every TrainConfig in `configs` (name -> config), then times
  --train_steps_timed rounds of one call each, interleaved, so a shared machine's load
  hits every variant alike. Returns (compile seconds, per-call seconds) by name."""
  import jax
  from roma_jax import train
  fns, states, compile_s = {}, {}, {}
  for name, config in configs.items():
    trainer = train.make_train(config)
    state = jax.jit(trainer.init)(jax.random.key(FLAGS.seed))
    fns[name], compile_s[name] = compile_timed(jax.jit(trainer.train_step, donate_argnums=0),
                                          state)
    states[name], _, _ = timed_calls(fns[name], state, 1)
    print(f"  {name}: compile {compile_s[name]:.1f}s", flush=True)
  times = {name: [] for name in configs}
  for _ in range(FLAGS.train_steps_timed):
    for name in configs:
      states[name], _, t = timed_calls(fns[name], states[name], 1)
      times[name] += t
  return compile_s, times
