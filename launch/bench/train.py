"""The train suite (`python -m launch.bench --suite=train`): the fused jitted train step
of the DEFAULT TrainConfig (--task, --preset, --agent) against a Python-loop reference,
in the same run.

  * fused: jax.jit(trainer.train_step, donate_argnums=0): compile, then best/median
    seconds per step over --train_steps_timed calls (after one untimed call);
    samples/s and updates/s. Decomposition from two configs with collect_steps=50 and
    updates_per_collect 1 and 41: per update = (t(m=41) - t(m=1)) / 40, per collect
    step = (t(m=1) - per update) / 50.
  * projected wall time of a total_steps run as launch/train.py does it: init and
    compiles + num_train_steps x step + (1 + total_steps / eval_every) x evaluate.
  * FLOPs of one gradient update (XLA cost analysis of launch.bench.reference.make_update,
    checked against the fused step's update on the same batch and key), a float32
    1024x1024 matmul peak and the update's utilisation of it.
  * replay bytes per transition vs the raw uint8 observation bytes.
  * reference (launch/bench/reference.py): gymnasium vector env stepped from Python,
    jitted epsilon-greedy forward per step, NumPy obs+next_obs ring replay, jitted single
    update per call on a NumPy batch; --reference_steps env steps and 60 updates timed;
    its cost of one default train step vs the fused step.
Everything is compiled and warmed up first, then timed in --train_steps_timed interleaved
rounds (every part once per round), so load on a shared machine hits every figure alike
and the ratios stay fair. Writes <out>/train_<preset>_<agent>.json and .md.
"""
from __future__ import annotations

import dataclasses
import statistics
import time
import types

from absl import app

from launch import _machine
from launch.bench import common
from launch.bench.common import (FLAGS, best_median, compile_timed, ensure_task, timed_calls,
                                 write)
from launch.bench.env import make_vec

TARGET_RUN_MINUTES = 15.0   # a default 500K-sample run, cpu preset
TARGET_SPEEDUP = 10.0       # fused train step vs the Python-loop reference
TARGET_REPLAY_RATIO = 2.0   # replay bytes per transition / raw uint8 observation bytes
DECOMP_COLLECT_STEPS = 50
DECOMP_UPDATES = (1, 41)
REFERENCE_UPDATES = 60      # Python-loop reference updates timed (split over the rounds)
MATMUL_CALLS = 20           # 1024^3 float32 products per peak timing


def _train_table(rows: list[tuple[str, str, str]]) -> str:
  lines = ["| quantity | best | median |", "|---|---|---|"]
  lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
  return "\n".join(lines)


_MEASURED = ("init_s", "obs_bytes", "bpt", "num_params", "step_compile_s", "first",
             "eval_compile_s", "decomp_compile", "check", "flops_update", "flops_fused_estimate",
             "matmul_flops", "reference", "times", "cpu", "metrics", "step_chunk", "update_chunk")
_FIGURES = ("fused", "evaluation", "decomp", "parts", "peak", "util", "flops", "refres",
            "projection", "replay", "targets", "raw", "lo", "hi", "n_steps", "num_evals")


def _measure(base, rounds: int) -> types.SimpleNamespace:
  """Builds, compiles and warms up every part (the fused default step, evaluate, the two
  decomposition configs, the Python-loop reference, the matmul peak), then times them
  in `rounds` interleaved rounds. Returns the names of _MEASURED."""
  import jax
  from roma_jax import replay as rb
  from roma_jax import train
  from launch.bench import reference as ref
  n = base.num_envs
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

  step, step_compile_s = compile_timed(jax.jit(trainer.train_step, donate_argnums=0), state)
  state, _, first = timed_calls(step, state, 1)
  print(f"  fused default step: compile {step_compile_s:.1f}s, first call {first[0]:.2f}s",
        flush=True)
  eval_key = jax.random.key(FLAGS.seed + 1)
  evaluate, eval_compile_s = compile_timed(jax.jit(trainer.evaluate), state, eval_key)
  jax.block_until_ready(evaluate(state, eval_key))
  eval_flops_body = ref.flops_of(evaluate)  # one eval-loop step (XLA counts loops once)

  update_jit = jax.jit(ref.make_update(trainer))
  progs, decomp_compile, check, flops_inputs, fused_flops_body = {}, {}, None, None, None
  for mm in DECOMP_UPDATES:
    cfg = base.replace(collect_steps=DECOMP_COLLECT_STEPS, updates_per_collect=mm,
                       eval_every=n * DECOMP_COLLECT_STEPS)
    tr = train.make_train(cfg)
    st = jax.jit(tr.init)(key)
    fn, decomp_compile[mm] = compile_timed(jax.jit(tr.train_step, donate_argnums=0), st)
    if mm == 1:  # the warm-up call doubles as the check of the reference update
      fused_flops_body = ref.flops_of(fn)
      st, _, check, batch, inputs = ref.check_against_fused(tr, fn, st, update_jit)
      flops_inputs = (*inputs[:3], batch, inputs[3])
    else:
      st, _, _ = timed_calls(fn, st, 1)
    progs[mm] = [fn, st]
  compiled_update, _ = compile_timed(update_jit, *flops_inputs)
  flops_update = ref.flops_of(compiled_update)
  flops_fused_estimate = (None if fused_flops_body is None or eval_flops_body is None
                          else fused_flops_body - eval_flops_body)
  print(f"  compiled evaluate ({eval_compile_s:.1f}s) and T={DECOMP_COLLECT_STEPS} "
        + ", ".join(f"m={mm} ({s:.1f}s)" for mm, s in decomp_compile.items())
        + f"; reference update == fused update: {check['match']} (max |param diff| "
        f"{check['max_abs_param_diff']:.1e}, update size {check['max_abs_param_change']:.1e})",
        flush=True)
  matmul, matmul_flops = ref.matmul_timer(1024)
  vec_env = lambda num: make_vec(FLAGS.task, FLAGS.preset, num)
  reference = ref.PythonLoopReference(trainer, *ref_inputs, vec_env, FLAGS.seed)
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
    state, metrics, t = timed_calls(step, state, 1, cpu["fused"])
    times["fused"] += t
    t0 = time.perf_counter()
    jax.block_until_ready(evaluate(state, jax.random.fold_in(eval_key, r)))
    times["eval"].append(time.perf_counter() - t0)
    for mm in DECOMP_UPDATES:
      fn, st = progs[mm]
      progs[mm][1], _, t = timed_calls(fn, st, FLAGS.repeats, cpu[f"m{mm}"])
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
  return types.SimpleNamespace(init_s=init_s, obs_bytes=obs_bytes, bpt=bpt, num_params=num_params,
                               step_compile_s=step_compile_s, first=first,
                               eval_compile_s=eval_compile_s, decomp_compile=decomp_compile,
                               check=check, flops_update=flops_update,
                               flops_fused_estimate=flops_fused_estimate,
                               matmul_flops=matmul_flops, reference=reference, times=times,
                               cpu=cpu, metrics=metrics, step_chunk=step_chunk,
                               update_chunk=update_chunk)


def _figures(base, r: types.SimpleNamespace) -> types.SimpleNamespace:
  """The figures of the train suite from _measure's timings: the fused step and its
  parts, FLOPs and utilisation, the reference's speedups, the projection of a run, the
  replay's bytes and the targets. Returns the names of _FIGURES."""
  T, m = base.collect_steps, base.updates_per_collect
  rounds = len(r.times["fused"])
  (init_s, obs_bytes, bpt, num_params, step_compile_s, first, eval_compile_s, decomp_compile,
   check, flops_update, flops_fused_estimate, matmul_flops, reference, times, cpu, metrics,
   step_chunk, update_chunk) = (getattr(r, k) for k in _MEASURED)

  # ------------------------------------------------- 1. fused step and its parts
  fused = dict(compile_s=step_compile_s, first_call_s=first[0], **best_median(times["fused"]))
  for k in ("best", "median"):
    fused[f"{k}_samples_per_s"] = base.samples_per_step / fused[f"{k}_s"]
    fused[f"{k}_updates_per_s"] = m / fused[f"{k}_s"]
  evaluation = dict(compile_s=eval_compile_s, frames=base.eval_frames,
                    **best_median(times["eval"]))
  decomp = {mm: dict(collect_steps=DECOMP_COLLECT_STEPS, updates_per_collect=mm,
                     compile_s=decomp_compile[mm], **best_median(times[f"m{mm}"]))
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
                step=best_median(times["ref_step"]), update=best_median(times["ref_update"]),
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
                        "100K steps) and Python logging; jit(train_step), the program "
                        "launch/train.py runs for one seed (train.map_seeds squeezes it)")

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
  return types.SimpleNamespace(fused=fused, evaluation=evaluation, decomp=decomp, parts=parts,
                               peak=peak, util=util, flops=flops, refres=refres,
                               projection=projection, replay=replay, targets=targets, raw=raw,
                               lo=lo, hi=hi, n_steps=n_steps, num_evals=num_evals)


def suite_train() -> dict:
  """Fused jitted train step vs a Python-loop reference; projection of a default run.

  Everything is built, compiled and warmed up first; the timings are then taken in
  --train_steps_timed interleaved rounds (fused default step, evaluate, the two
  decomposition configs, reference collection and updates, matmul peak), so that the
  load of the shared machine affects every figure alike and the ratios stay fair.
  """
  import jax
  from roma_jax import train

  ensure_task(FLAGS.task)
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
  r = _measure(base, rounds)
  (init_s, obs_bytes, bpt, num_params, step_compile_s, first, eval_compile_s, decomp_compile,
   check, flops_update, flops_fused_estimate, matmul_flops, reference, times, cpu, metrics,
   step_chunk, update_chunk) = (getattr(r, k) for k in _MEASURED)
  fig = _figures(base, r)
  (fused, evaluation, decomp, parts, peak, util, flops, refres, projection, replay, targets, raw,
   lo, hi, n_steps, num_evals) = (getattr(fig, k) for k in _FIGURES)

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

  flag_values = common.flag_values(("suite", "task", "preset", "agent", "train_steps_timed",
                                    "reference_steps", "repeats", "out", "seed"))
  record = dict(
      suite="train", flags=flag_values, machine=machine,
      command=common.command(),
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
      f"`launch/bench/reference.py` (gymnasium vector env, jitted forward per step, NumPy "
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
  write(f"train_{FLAGS.preset}_{FLAGS.agent}", record, md)
  return record
