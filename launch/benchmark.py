r"""Benchmarks of roma_jax.

    python -m launch.benchmark --suite=env [--preset=cpu] [--num_envs=1,10,1024]

Suites (one function each, registered in `SUITES`):
  env: Grid Kitchen throughput.
    * jax-scan: one jitted `lax.scan` over `--steps` steps of a vmapped
      AutoResetWrapper(env).step with a uniform random policy over the valid actions
      (the 8 navigation actions and the 8 interactions of every valid patch slot),
      for pixels in (True, False) and every N in --num_envs. Compile time is measured
      separately; a timing is `k` back-to-back calls (k chosen so it lasts about
      --min_time seconds), ended with block_until_ready. A checksum of every
      observation is accumulated so XLA cannot dead-code-eliminate the rendering.
    * gym-vector: `gymnasium.make_vec("roma_jax/<task>-v0", num_envs=N,
      vectorization_mode="vector_entry_point")` stepped from Python with a NumPy random
      policy over the valid actions (skipped with a note if the ids are not registered).
  Writes <out>/env_<preset>.json (all figures, machine, flags) and <out>/env_<preset>.md.
  train: the fused jitted train step of the DEFAULT TrainConfig (--task, --preset,
    --agent) against a Python-loop reference, in the same run.
    * fused: jax.jit(trainer.train_step, donate_argnums=0): compile, then best/median
      seconds per step over --train_steps_timed calls (after one untimed call);
      samples/s and updates/s. Decomposition from two configs with collect_steps=50 and
      updates_per_collect 1 and 41: per update = (t(m=41) - t(m=1)) / 40, per collect
      step = (t(m=1) - per update) / 50.
    * projected wall time of a total_steps run as launch/train.py does it: init and
      compiles + num_train_steps x step + (1 + total_steps / eval_every) x evaluate.
    * FLOPs of one gradient update (XLA cost analysis of launch/_reference.make_update,
      checked against the fused step's update on the same batch and key), a float32
      1024x1024 matmul peak and the update's utilisation of it.
    * replay bytes per transition vs the raw uint8 observation bytes.
    * reference (launch/_reference.py): gymnasium vector env stepped from Python, jitted
      epsilon-greedy forward per step, NumPy obs+next_obs ring replay, jitted single
      update per call on a NumPy batch; --reference_steps env steps and 60 updates
      timed; its cost of one default train step vs the fused step.
    Everything is compiled and warmed up first, then timed in --train_steps_timed
    interleaved rounds (every part once per round), so load on a shared machine hits
    every figure alike and the ratios stay fair.
  Writes <out>/train_<preset>_<agent>.json and .md.
  targets: the fused train step of the default config against n-step targets and
    prioritized replay (TARGET_VARIANTS), timed in --train_steps_timed interleaved
    rounds; the ratio to the default is the figure. Writes <out>/targets_<preset>_<agent>.*
  updates: the fused train step of a named setting (--setting, default shared_1000) at
    each of --updates_per_collect (default 1000,2000), timed in interleaved rounds: the
    ratio to the first value, one update's cost (slope), the rest of a step (intercept)
    and a 500K-sample projection. Writes <out>/updates_<preset>_<agent>_<task>_<setting>.*
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import statistics
import sys
import time
from typing import Callable

from absl import app
from absl import flags

from launch import _machine
from launch.runner import SETTINGS

SUITE_NAMES = ["env", "train", "targets", "updates"]

FLAGS = flags.FLAGS
flags.DEFINE_enum("suite", "env", SUITE_NAMES, "Which benchmark suite to run.")
flags.DEFINE_string("task", "toast_bread", "Grid Kitchen task (one of roma_jax.TASK_NAMES).")
flags.DEFINE_enum("preset", "cpu", ["cpu", "paper"], "Environment size preset.")
flags.DEFINE_list("num_envs", ["1", "10", "1024"], "Numbers of parallel environments.")
flags.DEFINE_integer("steps", 64, "Scan length (env steps per env) of one jitted call; "
                     "also the number of Python steps per gym-vector timing.")
flags.DEFINE_integer("repeats", 3, "Timed repetitions (best and median are reported).")
flags.DEFINE_float("min_time", 1.0, "A timing repeats the jitted call (jax-scan) or the "
                   "--steps Python steps (gym-vector) until it lasts at least this many "
                   "seconds (estimated from a warm-up).")
flags.DEFINE_string("out", "results/benchmarks", "Output directory for .json and .md.")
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

TARGET_STEPS_PER_S = 100_000  # pixel observations, cpu preset, 1024 envs
TARGET_NUM_ENVS = 1024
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


def _summary(times: list[float], env_steps: int) -> dict:
  best, median = min(times), statistics.median(times)
  return dict(times_s=times, best_s=best, median_s=median, env_steps=env_steps,
              best_steps_per_s=env_steps / best, median_steps_per_s=env_steps / median)


def _fmt_rate(x) -> str:
  if x is None:
    return "-"
  return f"{x / 1e6:.2f}M" if x >= 1e6 else f"{x / 1e3:.1f}K" if x >= 1e3 else f"{x:.0f}"


def _table(rows: list[dict]) -> str:
  head = ["part", "pixels", "num_envs", "layout", "reset", "env steps/timing", "compile s",
          "best s", "median s", "best steps/s", "median steps/s"]
  lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
  for r in rows:
    if r.get("skipped"):
      lines.append(f"| {r['part']} | {r.get('pixels', '-')} | {r.get('num_envs', '-')} | "
                   f"skipped: {r['skipped']} |" + " |" * (len(head) - 4))
      continue
    comp = r.get("compile_s")
    lines.append("| " + " | ".join([
        r["part"], str(r["pixels"]), str(r["num_envs"]), r.get("layout", "fixed"),
        r.get("reset", "exact"), str(r["env_steps"]),
        "-" if comp is None else f"{comp:.2f}", f"{r['best_s']:.3f}", f"{r['median_s']:.3f}",
        _fmt_rate(r["best_steps_per_s"]), _fmt_rate(r["median_steps_per_s"])]) + " |")
  return "\n".join(lines)


# ------------------------------------------------------------------- jax-scan part
def make_rollout(env, num_envs: int, steps: int, reset_ratio: int = 1) -> Callable:
  """Jittable (key, state, patch_mask, params) -> (state, patch_mask, key, reward, checksum).

  reset_ratio 1: AutoResetWrapper (every env its own exact reset); > 1:
  OptimisticAutoResetWrapper with num_envs // reset_ratio fresh resets per step.
  """
  import jax
  import jax.numpy as jnp
  import roma_jax
  from roma_jax.env.wrappers import OptimisticAutoResetWrapper

  if reset_ratio == 1:
    vstep = jax.vmap(roma_jax.AutoResetWrapper(env).step, in_axes=(0, 0, 0, None))
  else:
    vstep = OptimisticAutoResetWrapper(env, num_envs, reset_ratio).step

  def checksum(obs):
    # Sums every observation leaf, so the renderer cannot be dead-code-eliminated.
    return sum(jnp.sum(x, dtype=jnp.float32) if x.dtype == jnp.float32
               else jnp.sum(x, dtype=jnp.int32).astype(jnp.float32)
               for x in jax.tree.leaves(obs))

  def rollout(key, state, patch_mask, params):
    def body(carry, _):
      state, mask, key, ret, chk = carry
      key, k_act, k_env = jax.random.split(key, 3)
      actions = sample_valid_actions(jnp, jax.random.uniform(k_act, (num_envs,)), mask)
      state, ts = vstep(jax.random.split(k_env, num_envs), state, actions, params)
      ret = ret + jnp.sum(ts.reward)
      chk = chk + checksum(ts.observation)
      return (state, ts.observation.patch_mask, key, ret, chk), None

    init = (state, patch_mask, key, jnp.float32(0.0), jnp.float32(0.0))
    (state, mask, key, ret, chk), _ = jax.lax.scan(body, init, None, length=steps)
    return state, mask, key, ret, chk

  return rollout


def bench_jax_scan(task: str, preset: str, pixels: bool, num_envs: int, steps: int,
                   repeats: int, min_time: float, seed: int, randomize: bool = False,
                   reset_ratio: int = 1) -> dict:
  import jax
  import roma_jax

  env, params = roma_jax.make(task, preset=preset, pixels=pixels, randomize=randomize)
  key = jax.random.key(seed)
  key, k_reset = jax.random.split(key)
  state, ts = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(
      jax.random.split(k_reset, num_envs), params)
  mask = ts.observation.patch_mask
  rollout = jax.jit(make_rollout(env, num_envs, steps, reset_ratio))

  t0 = time.perf_counter()
  compiled = rollout.lower(key, state, mask, params).compile()
  compile_s = time.perf_counter() - t0

  t0 = time.perf_counter()
  out = compiled(key, state, mask, params)
  jax.block_until_ready(out)
  warm_s = time.perf_counter() - t0
  state, mask, key = out[:3]
  calls = max(1, math.ceil(min_time / max(warm_s, 1e-6)))

  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    for _ in range(calls):
      out = compiled(key, state, mask, params)
      state, mask, key = out[:3]
    jax.block_until_ready(out)
    times.append(time.perf_counter() - t0)
  result = dict(part="jax-scan", pixels=pixels, num_envs=num_envs, steps_per_call=steps,
                layout="random" if randomize else "fixed",
                reset="exact" if reset_ratio == 1 else f"optimistic 1/{reset_ratio}",
                calls_per_timing=calls, compile_s=compile_s, first_call_s=warm_s,
                mean_reward=float(out[3]) / (steps * num_envs),
                **_summary(times, num_envs * steps * calls))
  return result


# ----------------------------------------------------------------- gym-vector part
def gym_env_id(task: str) -> str:
  return f"roma_jax/{task}-v0"


def gym_available(task: str) -> tuple[bool, str]:
  try:
    import gymnasium
    import roma_jax  # noqa: F401  (registers the ids once the adapter exists)
  except ImportError as e:
    return False, f"import failed: {e}"
  env_id = gym_env_id(task)
  if env_id not in gymnasium.registry:
    return False, (f"gymnasium id {env_id!r} is not registered (roma_jax/env/gym_adapter.py "
                   "not available yet)")
  return True, ""


def _make_vec(task: str, preset: str, num_envs: int):
  import gymnasium
  kw = dict(num_envs=num_envs, vectorization_mode="vector_entry_point")
  try:
    return gymnasium.make_vec(gym_env_id(task), preset=preset, **kw), ""
  except TypeError as e:
    if preset != "cpu":
      raise
    return gymnasium.make_vec(gym_env_id(task), **kw), f"preset kwarg not accepted ({e})"


def _gym_policy(rng, obs, info, num_envs: int, num_actions: int):
  """NumPy random valid actions from obs['patch_mask'] (or info['action_mask'])."""
  import numpy as np
  if isinstance(obs, dict) and "patch_mask" in obs:
    return sample_valid_actions(np, rng.random(num_envs), np.asarray(obs["patch_mask"]))
  if isinstance(info, dict) and "action_mask" in info:
    am = np.asarray(info["action_mask"], bool)
    c = np.cumsum(am, axis=-1)
    pick = np.floor(rng.random(num_envs) * c[:, -1]).astype(np.int64)
    return np.argmax(am & (c == (pick + 1)[:, None]), axis=-1).astype(np.int32)
  raise ValueError("cannot find the valid-action mask: expected obs['patch_mask'] or "
                   f"info['action_mask']; observation type {type(obs).__name__}"
                   + (f" with keys {sorted(obs)}" if isinstance(obs, dict) else ""))


def bench_gym_vector(task: str, preset: str, num_envs: int, steps: int, repeats: int,
                     min_time: float, seed: int) -> dict:
  import numpy as np
  envs, note = _make_vec(task, preset, num_envs)
  try:
    rng = np.random.default_rng(seed)
    num_actions = int(getattr(envs.single_action_space, "n", 0))
    t0 = time.perf_counter()
    obs, info = envs.reset(seed=seed)
    obs, _, _, _, info = envs.step(_gym_policy(rng, obs, info, num_envs, num_actions))
    first_s = time.perf_counter() - t0           # includes any jit compilation
    for _ in range(5):
      obs, _, _, _, info = envs.step(_gym_policy(rng, obs, info, num_envs, num_actions))
    # A timing is `chunks` x `steps` Python steps, chunks chosen from a warm-up chunk so
    # that it lasts at least `min_time` seconds.
    t0 = time.perf_counter()
    for _ in range(steps):
      obs, _, _, _, info = envs.step(_gym_policy(rng, obs, info, num_envs, num_actions))
    chunks = max(1, math.ceil(min_time / max(time.perf_counter() - t0, 1e-6)))
    times = []
    for _ in range(repeats):
      t0 = time.perf_counter()
      for _ in range(chunks * steps):
        obs, _, _, _, info = envs.step(_gym_policy(rng, obs, info, num_envs, num_actions))
      times.append(time.perf_counter() - t0)
    result = dict(part="gym-vector", pixels=_gym_pixels(envs), num_envs=num_envs,
                  steps_per_call=steps, calls_per_timing=chunks, compile_s=first_s,
                  observation_space=str(envs.single_observation_space),
                  **_summary(times, num_envs * steps * chunks))
    if note:
      result["note"] = note
    return result
  finally:
    envs.close()


def _gym_pixels(envs):
  space = envs.single_observation_space
  keys = getattr(space, "spaces", None)
  return "patches" in keys if isinstance(keys, dict) else "?"


# ------------------------------------------------------------------------ suites
def _ensure_task(task: str):
  import roma_jax
  if task not in roma_jax.TASK_NAMES:
    raise app.UsageError(f"--task={task!r} is not a Grid Kitchen task; valid tasks: "
                         f"{', '.join(roma_jax.TASK_NAMES)}")


def _num_envs() -> list[int]:
  try:
    values = [int(n) for n in FLAGS.num_envs]
  except ValueError:
    raise app.UsageError(f"--num_envs must be a comma-separated list of integers, got "
                         f"{','.join(FLAGS.num_envs)!r}")
  if not values or min(values) < 1:
    raise app.UsageError("--num_envs values must be >= 1")
  return values


def _write(name: str, record: dict, md: str):
  os.makedirs(FLAGS.out, exist_ok=True)
  json_path = os.path.join(FLAGS.out, f"{name}.json")
  md_path = os.path.join(FLAGS.out, f"{name}.md")
  with open(json_path, "w") as f:
    json.dump(record, f, indent=2)
    f.write("\n")
  with open(md_path, "w") as f:
    f.write(md)
  print(f"\nwrote {json_path} and {md_path}")


def suite_env() -> dict:
  """Grid Kitchen env steps/s: jitted scan (pixels on/off) and gymnasium vector env."""
  import jax
  _ensure_task(FLAGS.task)
  num_envs = _num_envs()
  machine = _machine.describe()
  print(f"env suite: task={FLAGS.task} preset={FLAGS.preset} num_envs={num_envs} "
        f"steps={FLAGS.steps} repeats={FLAGS.repeats}")
  print(f"machine: {machine['cpu']}, {machine['cpu_usable']} cores, "
        f"{machine['memory_gib']} GiB, jax {machine['jax']} ({machine['backend']})")
  rows = []
  for pixels in (True, False):
    for n in num_envs:
      r = bench_jax_scan(FLAGS.task, FLAGS.preset, pixels, n, FLAGS.steps, FLAGS.repeats,
                         FLAGS.min_time, FLAGS.seed)
      print(f"  jax-scan pixels={pixels!s:5} N={n:5}: compile {r['compile_s']:6.2f}s, "
            f"best {_fmt_rate(r['best_steps_per_s'])} steps/s, "
            f"median {_fmt_rate(r['median_steps_per_s'])} steps/s", flush=True)
      rows.append(r)
      jax.clear_caches()
  # Randomised layouts cannot use the reset cache: exact vs optimistic resets.
  n = max(num_envs)
  for ratio in ((1, 16) if n % 16 == 0 else (1,)):
    r = bench_jax_scan(FLAGS.task, FLAGS.preset, True, n, FLAGS.steps, FLAGS.repeats,
                       FLAGS.min_time, FLAGS.seed, randomize=True, reset_ratio=ratio)
    print(f"  jax-scan pixels=True  N={n:5} random layout, reset={r['reset']}: "
          f"best {_fmt_rate(r['best_steps_per_s'])} steps/s", flush=True)
    rows.append(r)
    jax.clear_caches()
  gym_note = None
  if FLAGS.gym:
    ok, why = gym_available(FLAGS.task)
    if not ok:
      gym_note = f"gym-vector skipped: {why}"
      print(f"  NOTE: {gym_note}")
      rows.append(dict(part="gym-vector", skipped=why))
    else:
      for n in num_envs:
        try:
          r = bench_gym_vector(FLAGS.task, FLAGS.preset, n, FLAGS.steps, FLAGS.repeats,
                               FLAGS.min_time, FLAGS.seed)
        except Exception as e:  # report and keep the jax figures
          gym_note = f"gym-vector failed at N={n}: {type(e).__name__}: {e}"
          print(f"  NOTE: {gym_note}")
          rows.append(dict(part="gym-vector", num_envs=n, skipped=f"{type(e).__name__}: {e}"))
          break
        print(f"  gym-vector N={n:5}: first step {r['compile_s']:6.2f}s, "
              f"best {_fmt_rate(r['best_steps_per_s'])} steps/s, "
              f"median {_fmt_rate(r['median_steps_per_s'])} steps/s", flush=True)
        rows.append(r)

  # Target: >= 100K env steps/s with pixels, cpu preset, 1024 envs (jax-scan).
  hit = [r for r in rows if r["part"] == "jax-scan" and r["pixels"]
         and r["num_envs"] == TARGET_NUM_ENVS and r["layout"] == "fixed"]
  target = dict(description=f">= {TARGET_STEPS_PER_S:,} env steps/s with pixel observations, "
                f"cpu preset, {TARGET_NUM_ENVS} envs (jax-scan, best of repeats)",
                steps_per_s=TARGET_STEPS_PER_S)
  if FLAGS.preset != "cpu" or not hit:
    target["met"] = None
    target["status"] = ("not measured (needs --preset=cpu and 1024 in --num_envs)")
  else:
    best, median = hit[0]["best_steps_per_s"], hit[0]["median_steps_per_s"]
    target.update(met=best >= TARGET_STEPS_PER_S, measured_best=best, measured_median=median,
                  status=f"{'MET' if best >= TARGET_STEPS_PER_S else 'NOT MET'}: "
                  f"best {best:,.0f} steps/s (median {median:,.0f}), "
                  f"{best / TARGET_STEPS_PER_S:.2f}x the target")

  table = _table(rows)
  print("\n" + table)
  print(f"\nTarget {target['description']}: {target['status']}")
  if gym_note:
    print(f"Note: {gym_note}")
  flag_values = {k: FLAGS[k].value for k in ("suite", "task", "preset", "num_envs", "steps",
                                             "repeats", "min_time", "out", "gym", "seed")}
  record = dict(suite="env", flags=flag_values, machine=machine, target=target, results=rows,
                command=" ".join(["python -m launch.benchmark"] + sys.argv[1:]))
  md = "\n".join([
      f"# Grid Kitchen env benchmark (task `{FLAGS.task}`, preset `{FLAGS.preset}`)", "",
      f"Command: `{record['command']}`", "",
      "env steps/s = num_envs x steps / time. jax-scan: one jitted `lax.scan` of a vmapped "
      "AutoResetWrapper step with a random valid-action policy (compile timed separately); "
      "fixed layouts reset from the params' reset cache, random layouts render each reset, "
      "exactly or with optimistic resets (OptimisticAutoResetWrapper, 1 fresh reset per 16 "
      "envs). "
      "gym-vector: `gymnasium.make_vec(..., vectorization_mode=\"vector_entry_point\")` "
      "stepped from Python (its compile column is the first reset+step).", "",
      table, "",
      f"**Target** {target['description']}: **{target['status']}**", "",
      *( [f"Note: {gym_note}", ""] if gym_note else []),
      "## Machine", "", _machine.markdown(machine), ""])
  _write(f"env_{FLAGS.preset}", record, md)
  return record


# ------------------------------------------------------------------------ train suite
TARGET_RUN_MINUTES = 15.0   # a default 500K-sample run, cpu preset
TARGET_SPEEDUP = 10.0       # fused train step vs the Python-loop reference
TARGET_REPLAY_RATIO = 2.0   # replay bytes per transition / raw uint8 observation bytes
DECOMP_COLLECT_STEPS = 50
DECOMP_UPDATES = (1, 41)
REFERENCE_UPDATES = 60      # Python-loop reference updates timed (split over the rounds)
MATMUL_CALLS = 20           # 1024^3 float32 products per peak timing


def _timed_calls(fn, state, calls: int, cpu: list | None = None):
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


def _best_median(times: list[float]) -> dict:
  return dict(times_s=times, best_s=min(times), median_s=statistics.median(times))


def _compile(jitted, *args):
  t0 = time.perf_counter()
  compiled = jitted.lower(*args).compile()
  return compiled, time.perf_counter() - t0


def _train_table(rows: list[tuple[str, str, str]]) -> str:
  lines = ["| quantity | best | median |", "|---|---|---|"]
  lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
  return "\n".join(lines)


def suite_train() -> dict:
  """Fused jitted train step vs a Python-loop reference; projection of a default run.

  Everything is built, compiled and warmed up first; the timings are then taken in
  --train_steps_timed interleaved rounds (fused default step, evaluate, the two
  decomposition configs, reference collection and updates, matmul peak), so that the
  load of the shared machine affects every figure alike and the ratios stay fair.
  """
  import jax
  from roma_jax import replay as rb
  from roma_jax import train
  from launch import _reference as ref

  _ensure_task(FLAGS.task)
  if FLAGS.train_steps_timed < 1 or FLAGS.repeats < 1:
    raise app.UsageError("--train_steps_timed and --repeats must be >= 1")
  if FLAGS.reference_steps < FLAGS.train_steps_timed:
    raise app.UsageError("--reference_steps must be >= --train_steps_timed (one chunk of "
                         "reference steps per timed round)")
  t_suite = time.perf_counter()
  machine = _machine.describe()
  base = train.TrainConfig(task=FLAGS.task, agent=FLAGS.agent, preset=FLAGS.preset)
  T, m, n = base.collect_steps, base.updates_per_collect, base.num_envs
  rounds = FLAGS.train_steps_timed
  print(f"train suite: task={FLAGS.task} preset={FLAGS.preset} agent={FLAGS.agent}; default "
        f"TrainConfig: {n} envs x {T} collect steps = {base.samples_per_step} samples, "
        f"{m} updates of batch {base.batch_size} per train step")
  print(f"machine: {machine['cpu']}, {machine['cpu_usable']} cores, "
        f"{machine['memory_gib']} GiB, jax {machine['jax']} ({machine['backend']})", flush=True)
  key = jax.random.key(FLAGS.seed)
  copy = lambda tree: jax.tree.map(lambda x: x.copy(), tree)

  # ------------------------------------------------- setup: build, compile, warm up
  trainer = train.make_train(base)
  t0 = time.perf_counter()
  state = jax.jit(trainer.init)(key)
  jax.block_until_ready(state)
  init_s = time.perf_counter() - t0
  ref_inputs = copy((state.params, state.target_params, state.opt_state))
  fields = train.replay_fields(base.agent)
  obs_bytes = rb.observation_bytes(jax.tree.map(lambda x: x[0], state.obs), fields)
  bpt = rb.replay_bytes_per_transition(state.buffer)
  num_params = sum(x.size for x in jax.tree.leaves(state.params))

  step, step_compile_s = _compile(jax.jit(trainer.train_step, donate_argnums=0), state)
  state, _, first = _timed_calls(step, state, 1)
  print(f"  fused default step: compile {step_compile_s:.1f}s, first call {first[0]:.2f}s",
        flush=True)
  eval_key = jax.random.key(FLAGS.seed + 1)
  evaluate, eval_compile_s = _compile(jax.jit(trainer.evaluate), state, eval_key)
  jax.block_until_ready(evaluate(state, eval_key))
  eval_flops_body = ref.flops_of(evaluate)  # one eval-loop step (XLA counts loops once)

  update_jit = jax.jit(ref.make_update(trainer))
  progs, decomp_compile, check, flops_inputs, fused_flops_body = {}, {}, None, None, None
  for mm in DECOMP_UPDATES:
    cfg = base.replace(collect_steps=DECOMP_COLLECT_STEPS, updates_per_collect=mm,
                       eval_every=n * DECOMP_COLLECT_STEPS)
    tr = train.make_train(cfg)
    st = jax.jit(tr.init)(key)
    fn, decomp_compile[mm] = _compile(jax.jit(tr.train_step, donate_argnums=0), st)
    if mm == 1:  # the warm-up call doubles as the check of the reference update
      fused_flops_body = ref.flops_of(fn)
      st, _, check, batch, inputs = ref.check_against_fused(tr, fn, st, update_jit)
      flops_inputs = (*inputs[:3], batch, inputs[3])
    else:
      st, _, _ = _timed_calls(fn, st, 1)
    progs[mm] = [fn, st]
  compiled_update, _ = _compile(update_jit, *flops_inputs)
  flops_update = ref.flops_of(compiled_update)
  flops_fused_estimate = (None if fused_flops_body is None or eval_flops_body is None
                          else fused_flops_body - eval_flops_body)
  print(f"  compiled evaluate ({eval_compile_s:.1f}s) and T={DECOMP_COLLECT_STEPS} "
        + ", ".join(f"m={mm} ({s:.1f}s)" for mm, s in decomp_compile.items())
        + f"; reference update == fused update: {check['match']} (max |param diff| "
        f"{check['max_abs_param_diff']:.1e}, update size {check['max_abs_param_change']:.1e})",
        flush=True)
  matmul, matmul_flops = ref.matmul_timer(1024)
  make_vec = lambda num: _make_vec(FLAGS.task, FLAGS.preset, num)
  reference = ref.PythonLoopReference(trainer, *ref_inputs, make_vec, FLAGS.seed)
  print(f"  reference built: first env step {reference.first_step_s:.1f}s, first update "
        f"{reference.first_update_s:.1f}s (compiles)", flush=True)

  # ------------------------------------------------- timed, interleaved rounds
  step_chunk = FLAGS.reference_steps // rounds
  update_chunk = max(1, REFERENCE_UPDATES // rounds)
  times = dict(fused=[], eval=[], ref_step=[], ref_update=[], matmul=[],
               **{f"m{mm}": [] for mm in DECOMP_UPDATES})
  cpu = {k: [] for k in times}  # process CPU seconds (all threads), same layout
  metrics = None
  for r in range(rounds):
    state, metrics, t = _timed_calls(step, state, 1, cpu["fused"])
    times["fused"] += t
    t0 = time.perf_counter()
    jax.block_until_ready(evaluate(state, jax.random.fold_in(eval_key, r)))
    times["eval"].append(time.perf_counter() - t0)
    for mm in DECOMP_UPDATES:
      fn, st = progs[mm]
      progs[mm][1], _, t = _timed_calls(fn, st, FLAGS.repeats, cpu[f"m{mm}"])
      times[f"m{mm}"] += t
    times["ref_step"].append(reference.collect(step_chunk) / step_chunk)
    cpu["ref_step"].append(reference.last_cpu_s / step_chunk)
    times["ref_update"].append(reference.learn(update_chunk) / update_chunk)
    cpu["ref_update"].append(reference.last_cpu_s / update_chunk)
    times["matmul"].append(matmul(MATMUL_CALLS) / MATMUL_CALLS)
    print(f"  round {r + 1}/{rounds}: fused step {times['fused'][-1]:.2f}s, evaluate "
          f"{times['eval'][-1]:.2f}s, "
          + ", ".join(f"m={mm} {times[f'm{mm}'][-1] * 1e3:.0f}ms" for mm in DECOMP_UPDATES)
          + f", reference {times['ref_step'][-1] * 1e3:.2f}ms/step "
          f"{times['ref_update'][-1] * 1e3:.1f}ms/update, matmul "
          f"{matmul_flops / times['matmul'][-1] / 1e9:.0f} GFLOP/s", flush=True)
  reference.close()
  del progs, state, step, evaluate

  # ------------------------------------------------- 1. fused step and its parts
  fused = dict(compile_s=step_compile_s, first_call_s=first[0], **_best_median(times["fused"]))
  for k in ("best", "median"):
    fused[f"{k}_samples_per_s"] = base.samples_per_step / fused[f"{k}_s"]
    fused[f"{k}_updates_per_s"] = m / fused[f"{k}_s"]
  evaluation = dict(compile_s=eval_compile_s, frames=base.eval_frames,
                    **_best_median(times["eval"]))
  decomp = {mm: dict(collect_steps=DECOMP_COLLECT_STEPS, updates_per_collect=mm,
                     compile_s=decomp_compile[mm], **_best_median(times[f"m{mm}"]))
            for mm in DECOMP_UPDATES}
  lo, hi = DECOMP_UPDATES
  parts = {}
  med = statistics.median
  for k in ("best", "median", "cpu"):
    t_lo, t_hi = ((decomp[lo][f"{k}_s"], decomp[hi][f"{k}_s"]) if k != "cpu"
                  else (med(cpu[f"m{lo}"]), med(cpu[f"m{hi}"])))
    per_update = (t_hi - t_lo) / (hi - lo)
    per_collect = (t_lo - per_update) / DECOMP_COLLECT_STEPS
    parts[k] = dict(per_update_s=per_update, per_collect_step_s=per_collect,
                    predicted_default_step_s=T * per_collect + m * per_update,
                    update_fraction=m * per_update / (T * per_collect + m * per_update))
  fused["cpu_times_s"] = cpu["fused"]
  fused["cpu_median_s"] = med(cpu["fused"])

  # ------------------------------------------------- 3. FLOPs, peak, utilisation
  peak = dict(n=1024, calls=MATMUL_CALLS, times_s=times["matmul"],
              best_gflops=matmul_flops / min(times["matmul"]) / 1e9,
              median_gflops=matmul_flops / statistics.median(times["matmul"]) / 1e9)
  util = {}
  if flops_update:
    util = dict(
        update_phase=flops_update / parts["best"]["per_update_s"] / 1e9 / peak["best_gflops"],
        whole_step=flops_update * fused["best_updates_per_s"] / 1e9 / peak["best_gflops"])
  flops = dict(per_update=flops_update, per_update_fused_estimate=flops_fused_estimate,
               note="XLA cost analysis of one jitted gradient update (forward of obs and "
               "next_obs online + target, backward, AdamW; no replay sampling). The fused "
               "estimate is cost(train_step, T=50, m=1) - cost(evaluate): XLA counts a "
               "loop body once, so that is one update + one collect step - one eval step.")

  # ------------------------------------------------- 5. reference
  refres = dict(first_step_s=reference.first_step_s, first_update_s=reference.first_update_s,
                env_steps=step_chunk * rounds, updates=update_chunk * rounds,
                step=_best_median(times["ref_step"]), update=_best_median(times["ref_update"]),
                replay_bytes_per_transition=reference.replay.bytes_per_transition(),
                final_dqn_loss=float(reference.metrics["dqn_loss"]))
  if reference.note:
    refres["note"] = reference.note
  refres["step"]["cpu_median_s"] = med(cpu["ref_step"])
  refres["update"]["cpu_median_s"] = med(cpu["ref_update"])
  for k in ("best", "median", "cpu"):
    key_ = "cpu_median_s" if k == "cpu" else f"{k}_s"
    s_step, s_upd = refres["step"][key_], refres["update"][key_]
    refres[f"{k}_train_step_s"] = T * s_step + m * s_upd
    refres[f"{k}_speedup"] = refres[f"{k}_train_step_s"] / fused[key_]
    refres[f"{k}_collect_speedup"] = s_step / parts[k]["per_collect_step_s"]
    refres[f"{k}_update_speedup"] = s_upd / parts[k]["per_update_s"]
  # Upper bound of the speedup if the fused collection cost nothing (Amdahl):
  refres["max_speedup_free_collection"] = (refres["median_train_step_s"]
                                           / (m * parts["median"]["per_update_s"]))

  # ------------------------------------------------- 2. projection
  num_evals = 1 + base.total_steps // base.eval_every  # launch/train.py: at 0 and every
  n_steps = base.num_train_steps
  projection = dict(
      train_steps=n_steps, evaluations=num_evals, init_s=init_s,
      compile_s=step_compile_s + eval_compile_s,
      train_s=n_steps * fused["median_s"], eval_s=num_evals * evaluation["median_s"],
      update_fraction=parts["median"]["update_fraction"])
  # The measured step split by the decomposition's shares (robust to load differences
  # between the long default step and the short decomposition calls).
  projection["updates_s"] = projection["train_s"] * projection["update_fraction"]
  projection["collection_s"] = projection["train_s"] - projection["updates_s"]
  projection["total_s"] = (projection["init_s"] + projection["compile_s"]
                           + projection["train_s"] + projection["eval_s"])
  projection["total_min"] = projection["total_s"] / 60
  projection["total_min_best"] = (init_s + projection["compile_s"] + n_steps * fused["best_s"]
                                  + num_evals * evaluation["best_s"]) / 60
  projection["dominant"] = ("updates" if projection["updates_s"] >= projection["collection_s"]
                            else "collection")
  projection["note"] = ("target on median step and eval times; excludes checkpoint saves (every "
                        "100K steps) and Python logging; jit(train_step) without the "
                        "1-seed vmap launch/train.py adds")

  # ------------------------------------------------- 4. replay and targets
  raw = obs_bytes.pixels if FLAGS.agent != "gt" else obs_bytes.stored
  replay = dict(bytes_per_transition=bpt, raw_pixel_obs_bytes=obs_bytes.pixels,
                stored_obs_bytes=obs_bytes.stored, ratio=bpt / raw,
                ratio_basis="uint8 ego+patches" if FLAGS.agent != "gt"
                else "stored observation fields (gt stores float features, not patches)",
                reference_numpy_bytes_per_transition=refres["replay_bytes_per_transition"],
                buffer_mib=bpt * base.replay_capacity / 2 ** 20)

  def target(desc, value, limit, higher_better, fmt):
    met = value >= limit if higher_better else value <= limit
    return dict(description=desc, value=value, limit=limit, met=bool(met),
                status=f"{'MET' if met else 'NOT MET'}: {fmt.format(value)}")

  targets = dict(
      run_time=target(f"projected {base.total_steps:,}-sample default run <= "
                      f"{TARGET_RUN_MINUTES:g} min", projection["total_min"],
                      TARGET_RUN_MINUTES, False, "{:.1f} min"),
      speedup=target(f"fused train step >= {TARGET_SPEEDUP:g}x the Python-loop reference "
                     "(median)", refres["median_speedup"], TARGET_SPEEDUP, True, "{:.2f}x"),
      replay=target(f"replay bytes/transition <= {TARGET_REPLAY_RATIO:g}x raw observation "
                    "bytes", replay["ratio"], TARGET_REPLAY_RATIO, False, "{:.2f}x"))

  ms = lambda x: f"{x * 1e3:.2f} ms"
  sec = lambda x: f"{x:.3f} s"
  ratio = lambda x: f"{x:.2f}x"
  bm = lambda d, f, key="{}_s": (f(d[key.format("best")]), f(d[key.format("median")]))
  rows = [
      ("fused compile: train_step / evaluate (init incl. run)",
       f"{step_compile_s:.1f} s / {eval_compile_s:.1f} s ({init_s:.1f} s)", ""),
      (f"fused train step ({base.samples_per_step} samples + {m} updates)", *bm(fused, sec)),
      ("fused samples/s", *bm(fused, lambda x: f"{x:,.0f}", "{}_samples_per_s")),
      ("fused updates/s", *bm(fused, lambda x: f"{x:.1f}", "{}_updates_per_s")),
      (f"fused T={DECOMP_COLLECT_STEPS}, m={lo}", *bm(decomp[lo], ms)),
      (f"fused T={DECOMP_COLLECT_STEPS}, m={hi}", *bm(decomp[hi], ms)),
      ("fused per update", ms(parts["best"]["per_update_s"]),
       ms(parts["median"]["per_update_s"])),
      (f"fused per collect step ({n} envs)", ms(parts["best"]["per_collect_step_s"]),
       ms(parts["median"]["per_collect_step_s"])),
      ("fused default step predicted from the parts",
       sec(parts["best"]["predicted_default_step_s"]),
       sec(parts["median"]["predicted_default_step_s"])),
      (f"evaluate ({base.eval_frames} frames)", *bm(evaluation, sec)),
      (f"reference per env step ({n} envs)", *bm(refres["step"], ms)),
      ("reference per update", *bm(refres["update"], ms)),
      ("reference time of one default train step", *bm(refres, sec, "{}_train_step_s")),
      ("speedup fused / reference: train step", *bm(refres, ratio, "{}_speedup")),
      ("speedup: collection per step", *bm(refres, ratio, "{}_collect_speedup")),
      ("speedup: per update", *bm(refres, ratio, "{}_update_speedup")),
      ("by process CPU time (median): fused step / reference step / speedup",
       f"{fused['cpu_median_s']:.3f} s / {refres['cpu_train_step_s']:.3f} s",
       ratio(refres["cpu_speedup"])),
      ("by CPU time: per update fused / reference; per collect step",
       f"{ms(parts['cpu']['per_update_s'])} / {ms(refres['update']['cpu_median_s'])}",
       f"{ms(parts['cpu']['per_collect_step_s'])} / {ms(refres['step']['cpu_median_s'])}"),
      ("FLOPs per update (XLA cost analysis)", f"{flops_update / 1e9:.3f} GFLOP",
       f"fused-derived {(flops_fused_estimate or float('nan')) / 1e9:.3f} GFLOP"),
      ("matmul peak (f32 1024^3)", f"{peak['best_gflops']:.1f} GFLOP/s",
       f"{peak['median_gflops']:.1f} GFLOP/s"),
      ("utilisation of the peak: update phase / whole step (best)",
       f"{util.get('update_phase', float('nan')):.1%}",
       f"{util.get('whole_step', float('nan')):.1%}"),
      ("replay bytes/transition: fused / NumPy reference",
       f"{bpt:,.0f} / {replay['reference_numpy_bytes_per_transition']:,.0f}",
       f"raw obs {raw:,} B -> {replay['ratio']:.2f}x"),
      (f"projected {base.total_steps:,}-sample run", f"{projection['total_min_best']:.1f} min",
       f"{projection['total_min']:.1f} min"),
      ("projected run (median) split", f"updates {projection['updates_s'] / 60:.1f} min, "
       f"collection {projection['collection_s'] / 60:.1f} min",
       f"evals {projection['eval_s']:.0f} s, compile+init "
       f"{projection['compile_s'] + init_s:.0f} s"),
  ]
  table = _train_table(rows)
  suite_s = time.perf_counter() - t_suite
  dominated = (f"the projected run is dominated by {projection['dominant']}: updates "
               f"{projection['updates_s'] / 60:.1f} min, collection "
               f"{projection['collection_s'] / 60:.1f} min (the measured step split "
               f"{projection['update_fraction']:.0%} / {1 - projection['update_fraction']:.0%}"
               f" as the parts: {m} x {parts['median']['per_update_s'] * 1e3:.1f} ms of "
               f"updates vs {T} x {parts['median']['per_collect_step_s'] * 1e3:.2f} ms of "
               f"collection per step); even with free collection the reference could be "
               f"beaten by at most {refres['max_speedup_free_collection']:.2f}x")
  print("\n" + table + "\n")
  for t in targets.values():
    print(f"Target {t['description']}: {t['status']}")
  print(f"Reference update matches the fused update: {check['match']}")
  print(dominated.capitalize())
  print(f"suite wall time {suite_s:.0f} s")

  flag_values = {k: FLAGS[k].value for k in ("suite", "task", "preset", "agent",
                                             "train_steps_timed", "reference_steps",
                                             "repeats", "out", "seed")}
  record = dict(
      suite="train", flags=flag_values, machine=machine,
      command=" ".join(["python -m launch.benchmark"] + sys.argv[1:]),
      config=dataclasses.asdict(base), num_params=num_params, fused=fused,
      decomposition=dict(configs=[decomp[lo], decomp[hi]], **parts), evaluate=evaluation,
      flops=flops, matmul_peak=peak, utilisation=util, replay=replay,
      reference=refres, reference_check=check, projection=projection, targets=targets,
      last_train_metrics={k: float(v) for k, v in jax.device_get(metrics).items()},
      suite_wall_s=suite_s)
  md = "\n".join([
      f"# Train-step benchmark (task `{FLAGS.task}`, preset `{FLAGS.preset}`, "
      f"agent `{FLAGS.agent}`)", "",
      f"Command: `{record['command']}`", "",
      f"Default TrainConfig: {n} envs x {T} collect steps = {base.samples_per_step} samples "
      f"and {m} gradient updates of batch {base.batch_size} per train step; "
      f"{num_params:,} parameters. Fused = `jax.jit(trainer.train_step, donate_argnums=0)`. "
      f"Everything is compiled and warmed up first, then timed in {rounds} interleaved "
      f"rounds (one default step, one evaluate, {FLAGS.repeats} calls of each "
      f"decomposition config, {step_chunk} reference env steps, {update_chunk} reference "
      f"updates and {MATMUL_CALLS} matmuls per round), so machine load hits all figures "
      f"alike. Parts from two fused configs with collect_steps={DECOMP_COLLECT_STEPS}: per "
      f"update = (t(m={hi}) - t(m={lo})) / {hi - lo}, per collect step = (t(m={lo}) - per "
      f"update) / {DECOMP_COLLECT_STEPS}. Reference = the Python loop of "
      f"`launch/_reference.py` (gymnasium vector env, jitted forward per step, NumPy "
      f"obs+next_obs replay, jitted single update per call); its train step = {T} x per "
      f"step + {m} x per update. Its update reproduces the fused one on the same batch and "
      f"key (match: {check['match']}, max |param diff| {check['max_abs_param_diff']:.1e}). "
      f"Projection = init + compiles + {n_steps} x median step + {num_evals} x median "
      f"evaluate ({projection['note']}).", "",
      table, "",
      "## Targets", "",
      *[f"- {t['description']}: **{t['status']}**" for t in targets.values()],
      f"- {dominated}", "",
      "## Machine", "", _machine.markdown(machine), ""])
  _write(f"train_{FLAGS.preset}_{FLAGS.agent}", record, md)
  return record


TARGET_VARIANTS = {  # name -> TrainConfig overrides (beyond the paper except "default")
    "default": {},
    "n_step=3": dict(n_step=3),
    "prioritized": dict(prioritized_replay=True),
    "prioritized, n_step=3": dict(prioritized_replay=True, n_step=3),
}


def _interleaved_rounds(configs: dict) -> tuple[dict, dict]:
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
    fns[name], compile_s[name] = _compile(jax.jit(trainer.train_step, donate_argnums=0),
                                          state)
    states[name], _, _ = _timed_calls(fns[name], state, 1)
    print(f"  {name}: compile {compile_s[name]:.1f}s", flush=True)
  times = {name: [] for name in configs}
  for _ in range(FLAGS.train_steps_timed):
    for name in configs:
      states[name], _, t = _timed_calls(fns[name], states[name], 1)
      times[name] += t
  return compile_s, times


def suite_targets() -> dict:
  """The cost of the replay/target variants: the default fused train step against
  n-step targets and prioritized replay, same task, agent and preset, timed in
  interleaved rounds (one call of each per round) so a shared machine's load hits
  every variant alike; the figure to read is the ratio to the default."""
  from roma_jax import train
  _ensure_task(FLAGS.task)
  base = train.TrainConfig(task=FLAGS.task, agent=FLAGS.agent, preset=FLAGS.preset)
  machine_info = _machine.describe()
  print(f"targets suite: {FLAGS.agent} on {FLAGS.task}, preset {FLAGS.preset}, "
        f"{base.samples_per_step:,} samples and {base.updates_per_collect} updates per "
        f"step; {FLAGS.train_steps_timed} interleaved rounds", flush=True)
  compile_s, times = _interleaved_rounds(
      {name: base.replace(**overrides) for name, overrides in TARGET_VARIANTS.items()})
  default = statistics.median(times["default"])
  rows = []
  for name in TARGET_VARIANTS:
    median = statistics.median(times[name])
    rows.append(dict(variant=name, overrides=TARGET_VARIANTS[name],
                     compile_s=compile_s[name], **_best_median(times[name]),
                     samples_per_s=base.samples_per_step / median,
                     ratio_to_default=median / default))
  lines = [f"# Train-step cost of the target / replay variants ({FLAGS.agent}, "
           f"{FLAGS.task}, preset {FLAGS.preset})", "",
           "## Machine", "", _machine.markdown(machine_info), "", "## Timings", "",
           f"`python -m launch.benchmark --suite=targets --agent={FLAGS.agent} "
           f"--task={FLAGS.task} --train_steps_timed={FLAGS.train_steps_timed}`; one "
           f"train step = {base.samples_per_step:,} samples + {base.updates_per_collect} "
           "updates; rounds interleaved, so read the ratios.", "",
           "| variant | compile s | median s / step | best s / step | samples/s | "
           "median vs default |", "|---|---|---|---|---|---|"]
  lines += [f"| {r['variant']} | {r['compile_s']:.1f} | {r['median_s']:.2f} | "
            f"{r['best_s']:.2f} | {_fmt_rate(r['samples_per_s'])} | "
            f"{r['ratio_to_default']:.2f}x |" for r in rows]
  md = "\n".join(lines) + "\n"
  print("\n" + md)
  record = dict(suite="targets", task=FLAGS.task, agent=FLAGS.agent, preset=FLAGS.preset,
                rounds=FLAGS.train_steps_timed, machine=machine_info, rows=rows)
  _write(f"targets_{FLAGS.preset}_{FLAGS.agent}", record, md)
  return record


def parse_updates_per_collect(raw: list[str]) -> list[int]:
  """--updates_per_collect as ints: at least two distinct values >= 1, order kept."""
  try:
    values = [int(v) for v in raw]
  except ValueError:
    raise app.UsageError(f"--updates_per_collect must be integers, got {raw}") from None
  if len(values) < 2 or min(values) < 1 or len(set(values)) != len(values):
    raise app.UsageError("--updates_per_collect needs at least two distinct values >= 1, "
                         f"got {raw}")
  return values


def suite_updates() -> dict:
  """The compute cost of more updates per collection: the fused train step of one named
  setting (--setting) at each of --updates_per_collect, same task, agent and preset,
  timed in interleaved rounds. Reports the ratio to the first value, the cost of one
  update from the two extreme values (slope), what is left per step (collection,
  replay insertion, the target sync: the intercept) and the projected train-step time
  of a 500K-sample run (evaluation and compile excluded)."""
  from roma_jax import settings
  _ensure_task(FLAGS.task)
  values = parse_updates_per_collect(FLAGS.updates_per_collect)
  configs = {f"m={m}": settings.make_config(FLAGS.setting, task=FLAGS.task,
                                            agent=FLAGS.agent, preset=FLAGS.preset,
                                            updates_per_collect=m) for m in values}
  first = next(iter(configs.values()))
  machine_info = _machine.describe()
  print(f"updates suite: {FLAGS.agent} on {FLAGS.task}, setting {FLAGS.setting}, preset "
        f"{FLAGS.preset}, {first.samples_per_step:,} samples per step, updates per "
        f"collection {values}; {FLAGS.train_steps_timed} interleaved rounds", flush=True)
  compile_s, times = _interleaved_rounds(configs)
  medians = {name: statistics.median(t) for name, t in times.items()}
  lo, hi = min(values), max(values)
  per_update = (medians[f"m={hi}"] - medians[f"m={lo}"]) / (hi - lo)
  rest = medians[f"m={lo}"] - lo * per_update
  steps_500k = math.ceil(500_000 / first.samples_per_step)
  base_median = medians[f"m={values[0]}"]
  rows = [dict(variant=name, updates_per_collect=config.updates_per_collect,
               compile_s=compile_s[name], **_best_median(times[name]),
               samples_per_s=config.samples_per_step / medians[name],
               ratio=medians[name] / base_median,
               projected_500k_min=steps_500k * medians[name] / 60)
          for name, config in configs.items()]
  command = (f"python -m launch.benchmark --suite=updates --agent={FLAGS.agent} "
             f"--task={FLAGS.task} --setting={FLAGS.setting} --updates_per_collect="
             f"{','.join(map(str, values))} --train_steps_timed={FLAGS.train_steps_timed}")
  lines = [f"# Train-step cost of updates per collection ({FLAGS.agent}, {FLAGS.task}, "
           f"setting {FLAGS.setting}, preset {FLAGS.preset})", "",
           "## Machine", "", _machine.markdown(machine_info), "", "## Timings", "",
           f"`{command}`; one train step = {first.samples_per_step:,} samples + m updates; "
           "rounds interleaved, so read the ratios. The 500K projection is "
           f"{steps_500k} train steps at the median (no evaluation, no compile).", "",
           f"| m | compile s | median s / step | best s / step | samples/s | median vs "
           f"m={values[0]} | 500K samples, min |", "|---|---|---|---|---|---|---|"]
  lines += [f"| {r['updates_per_collect']} | {r['compile_s']:.1f} | {r['median_s']:.2f} | "
            f"{r['best_s']:.2f} | {_fmt_rate(r['samples_per_s'])} | {r['ratio']:.2f}x | "
            f"{r['projected_500k_min']:.1f} |" for r in rows]
  lines += ["", f"- one update (slope from m={lo} to m={hi}): {per_update * 1e3:.1f} ms",
            f"- the rest of a step (intercept: collection, insertion, sync): {rest:.2f} s"
            + (" (below zero: within these rounds' timing noise)" if rest < 0 else "")]
  md = "\n".join(lines) + "\n"
  print("\n" + md)
  record = dict(suite="updates", task=FLAGS.task, agent=FLAGS.agent, preset=FLAGS.preset,
                setting=FLAGS.setting, rounds=FLAGS.train_steps_timed, command=command,
                machine=machine_info, rows=rows, per_update_s=per_update,
                rest_per_step_s=rest)
  _write(f"updates_{FLAGS.preset}_{FLAGS.agent}_{FLAGS.task}_{FLAGS.setting}", record, md)
  return record


SUITES: dict[str, Callable[[], dict]] = {
    "env": suite_env,
    "train": suite_train,
    "targets": suite_targets,
    "updates": suite_updates,
}
assert sorted(SUITES) == sorted(SUITE_NAMES)


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  SUITES[FLAGS.suite]()


if __name__ == "__main__":
  app.run(main)
