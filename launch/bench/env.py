"""The env suite: Grid Kitchen throughput (`python -m launch.bench --suite=env`).

  * jax-scan: one jitted `lax.scan` over `--steps` steps of a vmapped
    AutoResetWrapper(env).step (and, at the largest N, of NextStepAutoReset, the
    wrapper training uses: one observation per step) with a uniform random policy over the valid actions
    (the 8 navigation actions and the 8 interactions of every valid patch slot),
    for pixels in (True, False) and every N in --num_envs. Compile time is measured
    separately; a timing is `k` back-to-back calls (k chosen so it lasts about
    --min_time seconds), ended with block_until_ready. A checksum of every
    observation is accumulated so XLA cannot dead-code-eliminate the rendering.
  * gym-vector: `gymnasium.make_vec("roma_jax/<task>-v0", num_envs=N,
    vectorization_mode="vector_entry_point")` stepped from Python with a NumPy random
    policy over the valid actions (skipped with a note if the ids are not registered).
Writes <out>/env_<preset>.json (all figures, machine, flags) and <out>/env_<preset>.md.
"""
from __future__ import annotations

import math
import time
from typing import Callable

from launch import _machine
from launch.bench import common
from launch.bench.common import (FLAGS, ensure_task, fmt_rate, parse_num_envs,
                                 sample_valid_actions, summary, write)

TARGET_STEPS_PER_S = 100_000  # pixel observations, cpu preset, 1024 envs
# The varied appearance (16x16 patches drawn analytically) on the wrapper training uses:
# issue 66's floor.
TARGET_VARIED_STEPS_PER_S = 50_000
TARGET_NUM_ENVS = 1024


def env_table(rows: list[dict]) -> str:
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
        fmt_rate(r["best_steps_per_s"]), fmt_rate(r["median_steps_per_s"])]) + " |")
  return "\n".join(lines)


# ------------------------------------------------------------------- jax-scan part
def make_rollout(env, num_envs: int, steps: int, reset_ratio: int = 1,
                 next_step: bool = False) -> Callable:
  """Jittable (key, state, patch_mask, params) -> (state, patch_mask, key, reward, checksum).

  reset_ratio 1: AutoResetWrapper (every env its own exact reset); > 1:
  OptimisticAutoResetWrapper with num_envs // reset_ratio fresh resets per step;
  next_step: NextStepAutoReset (state is then its NextStepState).
  """
  import jax
  import jax.numpy as jnp
  import roma_jax
  from roma_jax.env.wrappers import NextStepAutoReset, OptimisticAutoResetWrapper

  if next_step:
    nstep = jax.vmap(NextStepAutoReset(env).step, in_axes=(0, 0, 0, None))
    vstep = lambda *a: nstep(*a)[:2]
  elif reset_ratio == 1:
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
                   reset_ratio: int = 1, next_step: bool = False) -> dict:
  import jax
  import roma_jax
  from roma_jax.env.wrappers import NextStepAutoReset

  env, params = roma_jax.make(task, preset=preset, pixels=pixels, randomize=randomize)
  key = jax.random.key(seed)
  key, k_reset = jax.random.split(key)
  reset = NextStepAutoReset(env).reset if next_step else env.reset
  state, ts = jax.jit(jax.vmap(reset, in_axes=(0, None)))(
      jax.random.split(k_reset, num_envs), params)
  mask = ts.observation.patch_mask
  rollout = jax.jit(make_rollout(env, num_envs, steps, reset_ratio, next_step))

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
  reset_kind = ("next-step" if next_step else "exact" if reset_ratio == 1
                else f"optimistic 1/{reset_ratio}")
  result = dict(part="jax-scan", pixels=pixels, num_envs=num_envs, steps_per_call=steps,
                layout="random" if randomize else "fixed", reset=reset_kind,
                calls_per_timing=calls, compile_s=compile_s, first_call_s=warm_s,
                mean_reward=float(out[3]) / (steps * num_envs),
                **summary(times, num_envs * steps * calls))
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


def make_vec(task: str, preset: str, num_envs: int):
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
  envs, note = make_vec(task, preset, num_envs)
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
                  **summary(times, num_envs * steps * chunks))
    if note:
      result["note"] = note
    return result
  finally:
    envs.close()


def _gym_pixels(envs):
  space = envs.single_observation_space
  keys = getattr(space, "spaces", None)
  return "patches" in keys if isinstance(keys, dict) else "?"


def suite_env() -> dict:
  """Grid Kitchen env steps/s: jitted scan (pixels on/off) and gymnasium vector env."""
  import jax
  ensure_task(FLAGS.task)
  num_envs = parse_num_envs()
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
            f"best {fmt_rate(r['best_steps_per_s'])} steps/s, "
            f"median {fmt_rate(r['median_steps_per_s'])} steps/s", flush=True)
      rows.append(r)
      jax.clear_caches()
  # The wrapper training uses: the step after an episode ends only resets, so each
  # step observes once.
  n = max(num_envs)
  r = bench_jax_scan(FLAGS.task, FLAGS.preset, True, n, FLAGS.steps, FLAGS.repeats,
                     FLAGS.min_time, FLAGS.seed, next_step=True)
  print(f"  jax-scan pixels=True  N={n:5} next-step reset: "
        f"best {fmt_rate(r['best_steps_per_s'])} steps/s", flush=True)
  rows.append(r)
  jax.clear_caches()
  # Randomised layouts cannot use the reset cache: exact vs optimistic resets.
  for ratio in ((1, 16) if n % 16 == 0 else (1,)):
    r = bench_jax_scan(FLAGS.task, FLAGS.preset, True, n, FLAGS.steps, FLAGS.repeats,
                       FLAGS.min_time, FLAGS.seed, randomize=True, reset_ratio=ratio)
    print(f"  jax-scan pixels=True  N={n:5} random layout, reset={r['reset']}: "
          f"best {fmt_rate(r['best_steps_per_s'])} steps/s", flush=True)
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
              f"best {fmt_rate(r['best_steps_per_s'])} steps/s, "
              f"median {fmt_rate(r['median_steps_per_s'])} steps/s", flush=True)
        rows.append(r)

  # Targets, 1024 envs with pixels, fixed layout: cpu >= 100K steps/s (AutoResetWrapper,
  # exact resets from the cache); varied >= 50K (NextStepAutoReset, one render a step).
  varied = FLAGS.preset == "varied"
  goal = TARGET_VARIED_STEPS_PER_S if varied else TARGET_STEPS_PER_S
  wrapper = "next-step" if varied else "exact"
  hit = [r for r in rows if r["part"] == "jax-scan" and r["pixels"]
         and r["num_envs"] == TARGET_NUM_ENVS and r["layout"] == "fixed"
         and r["reset"] == wrapper]
  target = dict(description=f">= {goal:,} env steps/s with pixel observations, "
                f"{FLAGS.preset} preset, {TARGET_NUM_ENVS} envs (jax-scan, "
                f"{'NextStepAutoReset' if varied else 'AutoResetWrapper'}, best of repeats)",
                steps_per_s=goal)
  if FLAGS.preset == "paper" or not hit:
    target["met"] = None
    target["status"] = ("not measured (needs --preset=cpu or varied and 1024 in --num_envs)")
  else:
    best, median = hit[0]["best_steps_per_s"], hit[0]["median_steps_per_s"]
    target.update(met=best >= goal, measured_best=best, measured_median=median,
                  status=f"{'MET' if best >= goal else 'NOT MET'}: "
                  f"best {best:,.0f} steps/s (median {median:,.0f}), "
                  f"{best / goal:.2f}x the target")

  table = env_table(rows)
  print("\n" + table)
  print(f"\nTarget {target['description']}: {target['status']}")
  if gym_note:
    print(f"Note: {gym_note}")
  flag_values = common.flag_values(("suite", "task", "preset", "num_envs", "steps", "repeats",
                                    "min_time", "out", "gym", "seed"))
  record = dict(suite="env", flags=flag_values, machine=machine, target=target, results=rows,
                command=common.command())
  md = "\n".join([
      f"# Grid Kitchen env benchmark (task `{FLAGS.task}`, preset `{FLAGS.preset}`)", "",
      f"Command: `{record['command']}`", "",
      "env steps/s = num_envs x steps / time. jax-scan: one jitted `lax.scan` of a vmapped "
      "AutoResetWrapper step with a random valid-action policy (compile timed separately); "
      "fixed layouts reset from the params' reset cache, random layouts render each reset, "
      "exactly or with optimistic resets (OptimisticAutoResetWrapper, 1 fresh reset per 16 "
      "envs); next-step: NextStepAutoReset, the wrapper training uses (the step after an "
      "episode ends only resets; the varied appearance renders once a step). "
      "gym-vector: `gymnasium.make_vec(..., vectorization_mode=\"vector_entry_point\")` "
      "stepped from Python (its compile column is the first reset+step).", "",
      table, "",
      f"**Target** {target['description']}: **{target['status']}**", "",
      *( [f"Note: {gym_note}", ""] if gym_note else []),
      "## Machine", "", _machine.markdown(machine), ""])
  write(f"env_{FLAGS.preset}", record, md)
  return record
