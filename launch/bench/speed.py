"""The speed suite (`python -m launch.bench --suite=speed`): a default-setting seed's cost
in this code against an older commit (--baseline, default 53ba103), in the same run.

For each of --agents, two worker processes (launch/bench/speed_worker.py) load one code
tree each: this checkout and --baseline unpacked with `git archive` under
runs/benchmarks/trees/. Both build the default setting (--setting, default shared_2000)
for --task, fill the replay with --warm_steps collections, compile, then --rounds
rounds time, worker after worker (interleaved, so a shared machine's load hits both
alike): the train step (5,000 samples + 2,000 updates), the same step with one update
(collection) and one evaluation. From the medians:

  * seconds per update = (step - collect step) / (updates_per_collect - 1); updates/s;
  * GFLOP per update (XLA's cost analysis of one gradient step; this code's at the mean
    slot width its updates ran at, interpolated between its branch widths), and the
    share of a float32 1024^3 matmul's rate measured in this process (the peak);
  * the projected wall time of one 500K-sample seed as launch/train.py runs it: init,
    compile of the train step and the evaluation, num_train_steps steps and
    1 + total_steps / eval_every evaluations; the ratio baseline / this code.

--torch (default on when torch is importable): the PyTorch peer (launch/bench/torch_peer.py)
of the same update on the same fixed batch, with 1 and 2 threads, timed in rounds
interleaved with this code's JAX gradient step in this process.

--appearance: the update's cost with 16x16 patches (the next issue's appearance work)
and a dense or a small conv patch encoder, per slot width, against the 8x8 dense one.

Writes <out>/speed_<task>.json and .md.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time

from absl import app
from absl import flags

from launch import _machine
from launch.bench import batches, common
from launch.bench.common import FLAGS, write

flags.DEFINE_list("agents", ["roma", "rodqn", "gt"], "Agents of the speed suite.")
flags.DEFINE_string("baseline", "53ba103", "Commit the speed suite compares against "
                    "(unpacked with git archive); 'none' times this code only.")
flags.DEFINE_integer("rounds", 3, "Interleaved timing rounds of the speed suite.")
flags.DEFINE_integer("warm_steps", 4, "Collections (5,000 samples each) that fill the replay "
                     "before the speed suite times anything.")
flags.DEFINE_bool("torch", True, "Speed suite: time the PyTorch peer beside the JAX update "
                  "(skipped with a note when torch is not installed).")
flags.DEFINE_bool("appearance", True, "Speed suite: the update's cost with 16x16 patches "
                  "and a small conv patch encoder.")
flags.DEFINE_integer("peer_calls", 30, "Timed updates per round and variant (torch peer).")

_REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
WORKER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "speed_worker.py")
TREES = os.path.join(_REPO, "runs", "benchmarks", "trees")
MATMUL_N, MATMUL_CALLS = 1024, 20


class SpeedError(Exception):
  """A speed-suite problem the user can fix (one line)."""


def baseline_tree(commit: str) -> tuple[str, str]:
  """(path, full sha) of `commit` unpacked under runs/benchmarks/trees/<sha>/."""
  try:
    sha = subprocess.run(["git", "-C", _REPO, "rev-parse", "--verify", f"{commit}^{{commit}}"],
                         capture_output=True, text=True, check=True).stdout.strip()
  except (OSError, subprocess.CalledProcessError):
    raise SpeedError(f"--baseline={commit}: not a commit of this repository (a clone with "
                     "its history is needed; or pass --baseline=none)") from None
  path = os.path.join(TREES, sha)
  if not os.path.exists(os.path.join(path, "roma_jax", "__init__.py")):
    os.makedirs(path + ".tmp", exist_ok=True)
    archive = subprocess.run(["git", "-C", _REPO, "archive", sha, "roma_jax"],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", path + ".tmp"], input=archive, check=True)
    os.replace(path + ".tmp", path)
  return path, sha


def head_commit() -> str:
  out = subprocess.run(["git", "-C", _REPO, "rev-parse", "HEAD"], capture_output=True,
                       text=True)
  return out.stdout.strip() or "unknown"


class Worker:
  """A speed_worker.py process over one code tree; `ask` sends a request, returns the
  answer (a worker's error becomes a SpeedError naming the tree)."""

  def __init__(self, name: str, tree: str):
    self.name = name
    env = dict(os.environ, PYTHONPATH=tree, PYTHONUNBUFFERED="1")
    self.proc = subprocess.Popen([sys.executable, WORKER], stdin=subprocess.PIPE,
                                 stdout=subprocess.PIPE, text=True, env=env, cwd=tree)

  def ask(self, **request) -> dict:
    self.proc.stdin.write(json.dumps(request) + "\n")
    self.proc.stdin.flush()
    line = self.proc.stdout.readline()
    if not line:
      raise SpeedError(f"the {self.name} worker exited (exit code {self.proc.wait()})")
    answer = json.loads(line)
    if "error" in answer:
      raise SpeedError(f"the {self.name} worker failed: {answer['error']}")
    return answer

  def close(self):
    if self.proc.poll() is None:
      self.proc.stdin.write(json.dumps({"op": "quit"}) + "\n")
      self.proc.stdin.flush()
      self.proc.wait(timeout=60)


def matmul_peak() -> float:
  """FLOP/s of a jitted float32 1024^3 matmul (the best of MATMUL_CALLS)."""
  import jax
  import jax.numpy as jnp
  a = jax.random.normal(jax.random.key(0), (MATMUL_N, MATMUL_N), jnp.float32)
  f = jax.jit(lambda x: x @ x)
  f(a).block_until_ready()
  best = float("inf")
  for _ in range(MATMUL_CALLS):
    t0 = time.perf_counter()
    f(a).block_until_ready()
    best = min(best, time.perf_counter() - t0)
  return 2 * MATMUL_N ** 3 / best


def mean_flops(flops: dict, slots: float | None) -> float:
  """FLOPs of one update: the single figure, or interpolated at the mean slot width."""
  if "all" in flops:
    return flops["all"]
  widths = sorted((int(w), f) for w, f in flops.items())
  if slots is None:
    return widths[-1][1]
  for (w0, f0), (w1, f1) in zip(widths, widths[1:]):
    if slots <= w1:
      return f0 + (f1 - f0) * (max(slots, w0) - w0) / (w1 - w0)
  return widths[-1][1]


def time_agent(agent: str, trees: dict, fields: dict) -> dict:
  """Both trees' setup and interleaved timings for one agent."""
  workers = {name: Worker(name, tree) for name, tree in trees.items()}
  try:
    setup = {}
    for name, w in workers.items():
      setup[name] = w.ask(op="setup", fields=fields, seed=FLAGS.seed,
                          warm_steps=FLAGS.warm_steps)
      print(f"  {agent} {name}: compiled the train step in "
            f"{setup[name]['compile_step_s']:.1f} s", flush=True)
    times = {name: {"step": [], "collect": [], "eval": [], "update_slots": []}
             for name in workers}
    for r in range(FLAGS.rounds):
      for name, w in workers.items():
        for what in ("collect", "step", "eval"):
          answer = w.ask(op="time", what=what)
          times[name][what].append(answer["seconds"])
          if what == "step" and answer.get("update_slots") is not None:
            times[name]["update_slots"].append(answer["update_slots"])
        print(f"  {agent} {name} round {r + 1}: step {times[name]['step'][-1]:.2f} s",
              flush=True)
  finally:
    for w in workers.values():
      w.close()
  return dict(setup=setup, times=times)


def figures(config, setup: dict, times: dict, peak: float) -> dict:
  med = {k: statistics.median(v) for k, v in times.items() if v and k != "update_slots"}
  slots = statistics.mean(times["update_slots"]) if times["update_slots"] else None
  per_update = (med["step"] - med["collect"]) / (config.updates_per_collect - 1)
  flops = mean_flops(setup["flops"], slots)
  num_evals = 1 + config.total_steps // config.eval_every
  projection = (setup["init_s"] + setup["compile_step_s"] + setup["compile_eval_s"]
                + config.num_train_steps * med["step"] + num_evals * med["eval"])
  return dict(step_s=med["step"], collect_step_s=med["collect"], eval_s=med["eval"],
              per_update_s=per_update, updates_per_s=1.0 / per_update,
              gflop_per_update=flops / 1e9, peak_share=flops / per_update / peak,
              mean_update_slots=slots, compile_step_s=setup["compile_step_s"],
              compile_eval_s=setup["compile_eval_s"], init_s=setup["init_s"],
              projected_500k_min=projection / 60.0,
              projection_parts_s=dict(
                  init_and_compile=setup["init_s"] + setup["compile_step_s"]
                  + setup["compile_eval_s"],
                  updates=config.num_updates * per_update,
                  collection=config.num_train_steps * (med["step"]
                                                       - config.updates_per_collect
                                                       * per_update),
                  evaluation=num_evals * med["eval"]))


def speed_setting() -> str:
  """--setting if given, else the default setting (the shared flag's default is another
  suite's)."""
  from roma_jax.config import DEFAULT_SETTING
  return FLAGS.setting if FLAGS["setting"].present else DEFAULT_SETTING


# ------------------------------------------------------------------ the torch peer
def peer_timings(agent: str) -> dict:
  """The JAX gradient step (this code) and the PyTorch peer with 1 and 2 threads on the
  same fixed batch, in interleaved rounds of FLAGS.peer_calls calls each."""
  import functools
  import jax
  import torch
  from launch.bench import torch_peer
  from roma_jax.agent import learner
  fixed = torch_peer.make_fixed_batch(agent, FLAGS.task, setting=speed_setting())
  key = torch_peer.loss_key(FLAGS.seed)
  max_slots = fixed.batch.obs.patch_mask.shape[1]
  jax_steps = {"jax": jax.jit(fixed.trainer.gradient_step),
               "jax_all_slots": jax.jit(functools.partial(fixed.trainer.gradient_step,
                                                          num_slots=max_slots))}
  args = (fixed.params, fixed.target_params, fixed.opt_state, fixed.batch, key)
  for step in jax_steps.values():
    jax.block_until_ready(step(*args))
  update = torch_peer.TorchUpdate(fixed.trainer, fixed.params, fixed.target_params,
                                  fixed.opt_state)
  b = torch_peer.batch_to_torch(fixed.batch, fixed.negative_index)
  check = torch_peer.check_against_jax(agent, fixed)
  times = {"jax": [], "jax_all_slots": [], "torch_1": [], "torch_2": []}
  previous = torch.get_num_threads()
  try:
    for _ in range(FLAGS.rounds):
      for name in times:
        if name.startswith("torch"):
          torch.set_num_threads(int(name[-1]))
          update.step(b)  # warm at this thread count
        for _ in range(FLAGS.peer_calls):
          t0 = time.perf_counter()
          if name in jax_steps:
            jax.block_until_ready(jax_steps[name](*args))
          else:
            update.step(b)
          times[name].append(time.perf_counter() - t0)
  finally:
    torch.set_num_threads(previous)
  med = {k: statistics.median(v) for k, v in times.items()}
  return dict(torch_version=torch.__version__, median_ms={k: 1e3 * v for k, v in med.items()},
              best_ms={k: 1e3 * min(v) for k, v in times.items()},
              ratio_torch_over_jax={k: med[k] / med["jax"] for k in ("torch_1", "torch_2")},
              ratio_torch_over_jax_all_slots={k: med[k] / med["jax_all_slots"]
                                              for k in ("torch_1", "torch_2")},
              batch_fill=int(learner.batch_fill(fixed.batch)), max_slots=max_slots,
              check={k: v for k, v in check.items() if isinstance(v, (int, float))})


# ------------------------------------------------------------------ appearance budget
def appearance_budget() -> dict:
  """roma's gradient step with 8x8 patches (today) and with 16x16 patches through the
  dense encoder or a small conv encoder (3x3 stride-2 convs of 16 and 32 channels, SAME),
  on a real default-setting batch whose patches are upsampled 2x (nearest), at slot
  widths 10, 15 and 20 (median ms of FLAGS.peer_calls calls, XLA's FLOPs)."""
  import functools
  import jax
  import jax.numpy as jnp
  from roma_jax.agent import learner, networks, objectives
  from roma_jax import config as config_lib
  config = config_lib.make_config(speed_setting(), agent="roma", task=FLAGS.task)
  trainer, _, batch_8 = batches.replay_batch(config, FLAGS.seed)

  def upsample(batch):
    up = lambda o: o.replace(patches=jnp.repeat(jnp.repeat(o.patches, 2, axis=2), 2, axis=3))
    batch = batch.replace(obs=up(batch.obs), next_obs=up(batch.next_obs))
    return batch.replace(multi_step=batch.multi_step.replace(obs=up(batch.multi_step.obs)))

  variants = {"8x8 dense (today)": (batch_8, dict()),
              "16x16 dense": (upsample(batch_8), dict()),
              "16x16 conv 16-32": (upsample(batch_8), dict(patch_convs=((16, 3, 2),
                                                                          (32, 3, 2))))}
  net_kw = dict(attention_norm=config.attention_norm,
                attention_logit_cap=config.attention_logit_cap)
  env = trainer.env.config
  bounds = objectives.return_bounds(env.success_reward, env.step_penalty, config.gamma)
  rows = {}
  for name, (batch, overrides) in variants.items():
    network = networks.make_network("roma", config.preset, **net_kw, **overrides)
    params = network.init(jax.random.key(0), jax.tree.map(lambda x: x[:2], batch.obs))
    optimizer = learner.make_optimizer(config)
    step = learner.make_gradient_step(config, learner.make_loss(config, network, bounds),
                                      optimizer)
    args = (params, params, optimizer.init(params), batch, jax.random.key(1))
    for width in (10, 15, 20):
      compiled = jax.jit(functools.partial(step, num_slots=width)).lower(*args).compile()
      jax.block_until_ready(compiled(*args))
      times = []
      for _ in range(FLAGS.peer_calls):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
      rows[f"{name} @ {width} slots"] = dict(
          median_ms=1e3 * statistics.median(times), best_ms=1e3 * min(times),
          gflop=compiled.cost_analysis()["flops"] / 1e9)
      print(f"  appearance {name} @ {width}: {rows[f'{name} @ {width} slots']['median_ms']:.2f}"
            " ms", flush=True)
  return rows


# ------------------------------------------------------------------ the suite
def _md(record: dict) -> str:
  m, c = record["machine"], record["config"]
  lines = [f"# A default-setting seed's cost: this code ({record['head'][:7]}) against "
           f"{record['baseline_commit'][:7] if record['baseline_commit'] else 'nothing'}",
           "", "## Machine", ""]
  lines += [f"- **{k}**: {v}" for k, v in m.items()]
  lines += ["", "## Train step", "",
            f"`{record['command']}`; setting {c['setting']} on {c['task']}: "
            f"{c['updates_per_collect']} updates per {c['samples_per_step']:,} samples, "
            f"{c['num_train_steps']} train steps. Medians of {record['rounds']} interleaved "
            f"rounds after {record['warm_steps']} warm-up collections; matmul peak "
            f"{record['peak_gflops']:.0f} GFLOP/s (float32 1024^3, this process).", "",
           "| agent | code | s / update | updates/s | GFLOP / update | % of peak | mean slots "
           "| compile s (step + eval) | 500K seed, min | baseline / this |",
           "|---|---|---|---|---|---|---|---|---|---|"]
  for agent, rows in record["agents"].items():
    for name, f in rows["figures"].items():
      ratio = rows.get("ratio")
      lines.append(
          f"| {agent} | {name} | {1e3 * f['per_update_s']:.2f} ms | {f['updates_per_s']:.0f} | "
          f"{f['gflop_per_update']:.3f} | {100 * f['peak_share']:.0f}% | "
          f"{'-' if f['mean_update_slots'] is None else format(f['mean_update_slots'], '.1f')} | "
          f"{f['compile_step_s']:.1f} + {f['compile_eval_s']:.1f} | "
          f"{f['projected_500k_min']:.1f} | "
          f"{'' if name != 'this' or ratio is None else format(ratio, '.2f') + 'x'} |")
  lines += ["", "The projection: init + compiles + train steps + evaluations (parts in the "
            ".json). Seconds per update = (train step - one-update step) / (m - 1)."]
  if record.get("peer"):
    lines += ["", "## PyTorch peer (same update, same fixed batch)", "",
              "| agent | JAX ms (this code) | JAX ms, every slot | torch ms, 1 thread | "
              "torch ms, 2 threads | torch 1 / JAX | torch 2 / JAX | torch 2 / JAX every slot "
              "| batch fill |", "|---|---|---|---|---|---|---|---|---|"]
    for agent, p in record["peer"].items():
      if "skipped" in p:
        lines.append(f"| {agent} | {p['skipped']} | | | | | |")
        continue
      md = p["median_ms"]
      lines.append(f"| {agent} | {md['jax']:.2f} | {md['jax_all_slots']:.2f} | "
                   f"{md['torch_1']:.2f} | {md['torch_2']:.2f} | "
                   f"{p['ratio_torch_over_jax']['torch_1']:.2f}x | "
                   f"{p['ratio_torch_over_jax']['torch_2']:.2f}x | "
                   f"{p['ratio_torch_over_jax_all_slots']['torch_2']:.2f}x | "
                   f"{p['batch_fill']} of {p['max_slots']} |")
    lines += ["", "Medians (JAX runs on XLA's two threads). The peer computes every slot (it "
              "mirrors the update's maths, not issue 65's slot widths); `JAX ms (this code)` "
              "runs at the narrowest width holding the batch, `every slot` at all of them. "
              "The peer's agreement with JAX on this batch is in the .json (`check`)."]
  if record.get("appearance"):
    lines += ["", "## Appearance budget (roma's gradient step, issue 66)", "",
              "| variant | median ms | GFLOP |", "|---|---|---|"]
    for name, a in record["appearance"].items():
      lines.append(f"| {name} | {a['median_ms']:.2f} | {a['gflop']:.3f} |")
  return "\n".join(lines) + "\n"


def suite_speed() -> dict:
  from roma_jax import config as config_lib
  common.ensure_task(FLAGS.task)
  agents = list(FLAGS.agents)
  bad = sorted(set(agents) - {"roma", "rodqn", "gt"})
  if bad or not agents:
    raise app.UsageError(f"--agents={','.join(agents)}: valid agents are roma, rodqn, gt")
  if FLAGS.rounds < 1 or FLAGS.warm_steps < 0:
    raise app.UsageError("--rounds must be >= 1 and --warm_steps >= 0")
  setting = speed_setting()
  try:
    trees = {"this": _REPO}
    baseline_commit = None
    if FLAGS.baseline.lower() != "none":
      trees["baseline"], baseline_commit = baseline_tree(FLAGS.baseline)
  except SpeedError as e:
    raise app.UsageError(str(e)) from None
  peak = matmul_peak()
  print(f"matmul peak {peak / 1e9:.0f} GFLOP/s", flush=True)
  record = dict(command=common.command(), machine=_machine.describe(), head=head_commit(),
                baseline=FLAGS.baseline, baseline_commit=baseline_commit, rounds=FLAGS.rounds,
                warm_steps=FLAGS.warm_steps, peak_gflops=peak / 1e9, agents={}, peer={})
  for agent in agents:
    fields = dict(config_lib.setting_overrides(setting, agent), task=FLAGS.task, agent=agent)
    config = config_lib.make_config(setting, task=FLAGS.task, agent=agent)
    try:
      timed = time_agent(agent, trees, fields)
    except SpeedError as e:
      raise app.UsageError(str(e)) from None
    figs = {name: figures(config, timed["setup"][name], timed["times"][name], peak)
            for name in trees}
    ratio = (figs["baseline"]["projected_500k_min"] / figs["this"]["projected_500k_min"]
             if "baseline" in figs else None)
    record["agents"][agent] = dict(figures=figs, ratio=ratio, raw=timed)
    for name, f in figs.items():
      print(f"{agent} {name}: {1e3 * f['per_update_s']:.2f} ms/update, 500K seed "
            f"{f['projected_500k_min']:.1f} min", flush=True)
  record["config"] = dict(setting=setting, task=FLAGS.task,
                          updates_per_collect=config.updates_per_collect,
                          samples_per_step=config.samples_per_step,
                          num_train_steps=config.num_train_steps)
  if FLAGS.torch:
    try:
      import torch  # noqa: F401
      for agent in agents:
        record["peer"][agent] = peer_timings(agent)
        print(f"peer {agent}: {record['peer'][agent]['median_ms']}", flush=True)
    except ImportError:
      record["peer"] = {a: dict(skipped="torch not installed (pip install torch==2.13.0)")
                        for a in agents}
  if FLAGS.appearance:
    record["appearance"] = appearance_budget()
  write(f"speed_{FLAGS.task}", record, _md(record))
  return record
