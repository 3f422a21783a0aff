"""Linear probes of Grid Kitchen's object patches: how much of an object's category and
state a linear map reads from its pixels (paper Table 1's probes, on the appearance).

    python -m launch.probe_appearance                          # legacy appearance, cpu preset
    python -m launch.probe_appearance --preset=paper
    python -m launch.probe_appearance --appearance=varied --patch_size=16

Collects a labelled patch dataset (roma_jax.analysis.patch_data: random layouts of
several tasks, random object states, random agent poses), splits it 80/20 by episode
and reports, per control (mean brightness, brightness + std, raw pixels, the agent's
object encoder and a small CNN at random init, a supervised MLP and CNN: the learnable
ceiling), category accuracy and mAP of a linear probe, state-given-type mAP and per-state
AP, plus the held-out exact-duplicate rate, against the targets of a non-trivial
appearance. Writes <out>.json and <out>.md (default
results/benchmarks/appearance_<appearance>_<preset>); --dataset_out also saves the dataset.
"""
from __future__ import annotations

import json
import math
import os
import time

from absl import app, flags

from launch import _machine
from launch import runner
from roma_jax import config as config_lib
from roma_jax.env.types import APPEARANCES

FLAGS = flags.FLAGS
flags.DEFINE_string("appearance", None, "EnvConfig.appearance of the patches: "
                    + ", ".join(APPEARANCES) + " (default: the preset's).")
flags.DEFINE_string("preset", "cpu", "Environment and network preset: "
                    + ", ".join(config_lib.PRESETS) + ".")
flags.DEFINE_integer("patch_size", None, "Patch size P override (default: the preset's).")
flags.DEFINE_list("tasks", None, "Tasks to draw layouts from (default: "
                  "patch_data.DEFAULT_TASKS, which hold all 32 object types).")
flags.DEFINE_integer("episodes_per_task", 40, "Random-layout episodes per task.")
flags.DEFINE_integer("poses_per_episode", 24, "Random agent poses observed per episode.")
flags.DEFINE_integer("seed", 0, "Seed of the dataset, the split and the probes.")
flags.DEFINE_string("out", None, "Output path without extension (default: results/"
                    "benchmarks/appearance_<appearance>_<preset>).")
flags.DEFINE_string("dataset_out", None, "Also save the patch dataset to this .npz.")
flags.DEFINE_list("controls", None, "Controls to probe (default: all of "
                  "probes.FEATURE_MAPS, in its order).")

_PROG = "launch.probe_appearance"
# Targets of an appearance whose category and state must be learned, not looked up.
TARGETS = (
    # (control or "dataset", metric, "<=" or ">=", threshold)
    ("dataset", "exact_duplicate_rate", "<=", 0.01),
    ("raw pixels", "category_map", "<=", 0.60),
    ("random agent encoder", "category_map", "<=", 0.60),
    ("random CNN", "category_map", "<=", 0.60),
    ("raw pixels", "state_given_type_map", "<=", 0.75),
    ("random agent encoder", "state_given_type_map", "<=", 0.75),
    ("random CNN", "state_given_type_map", "<=", 0.75),
    ("supervised CNN", "category_map", ">=", 0.85),
)


def _say(line: str) -> None:
  print(line, flush=True)


def env_config():
  from roma_jax.env.types import get_preset
  if FLAGS.preset not in config_lib.PRESETS:
    raise app.UsageError(f"--preset={FLAGS.preset!r} is not one of: "
                         f"{', '.join(config_lib.PRESETS)}")
  overrides = {}
  if FLAGS.appearance is not None:
    if FLAGS.appearance not in APPEARANCES:
      raise app.UsageError(f"--appearance={FLAGS.appearance!r} is not one of: "
                           f"{', '.join(APPEARANCES)}")
    overrides["appearance"] = FLAGS.appearance
  if FLAGS.patch_size is not None:
    if FLAGS.patch_size < 4:
      raise app.UsageError(f"--patch_size must be >= 4, got {FLAGS.patch_size}")
    overrides["patch_size"] = FLAGS.patch_size
  try:
    return get_preset(FLAGS.preset, **overrides)
  except ValueError as e:
    raise app.UsageError(f"--appearance={FLAGS.appearance!r}: {e}") from None


def evaluate_targets(record: dict) -> list[dict]:
  rows = []
  for control, metric, op, threshold in TARGETS:
    source = record["dataset"] if control == "dataset" else record["controls"].get(control, {})
    value = source.get(metric)
    met = None if value is None or not math.isfinite(value) else (
        value <= threshold if op == "<=" else value >= threshold)
    rows.append(dict(control=control, metric=metric, op=op, threshold=threshold,
                     value=value, met=met))
  return rows


def _f(v, digits=3):
  return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else \
      f"{v:.{digits}f}"


def markdown(record: dict) -> str:
  d = record["dataset"]
  states = record["state_names"]
  lines = [f"# Linear probes of the patch appearance `{record['appearance']}` "
           f"(preset {record['preset']}, P={d['patch_size']})", "",
           f"`{record['command']}`; {_f(record['wall_s'], 0)} s.", "",
           "## Dataset", "",
           f"- patches: {d['patches']:,} ({d['train_patches']:,} train / "
           f"{d['test_patches']:,} held out, split 80/20 by episode)",
           f"- episodes: {d['episodes']} ({', '.join(d['tasks'])}), "
           f"{d['poses_per_episode']} random poses each",
           f"- distinct patches: {d['distinct_patches']:,}",
           f"- held-out exact-duplicate rate: {_f(d['exact_duplicate_rate'])}", "",
           "## Probes", "",
           "Linear probes (softmax for the category, logistic per state given the type "
           "one-hot; weight decay chosen on a by-episode validation part), on the held-out "
           "episodes. Category mAP: mean one-vs-rest AP over the types (weighted: by their "
           "number of held-out patches). State-given-type mAP: mean AP over the states "
           "that vary within some type that can have them.", "",
           "| control | feature dim | category acc | category mAP | weighted mAP | "
           "state-given-type mAP | " + " | ".join(f"{s} AP" for s in states) + " |",
           "|---|---|---|---|---|---|" + "---|" * len(states)]
  for name, r in record["controls"].items():
    if "error" in r:
      lines.append(f"| {name} | {r['error']} |")
      continue
    lines.append(f"| {name} | {r['feature_dim']} | {_f(r['category_accuracy'])} | "
                 f"{_f(r['category_map'])} | {_f(r.get('category_weighted_map'))} | "
                 f"{_f(r['state_given_type_map'])} | "
                 + " | ".join(_f(r["state_ap"].get(s)) for s in states) + " |")
  sup = [(n, r) for n, r in record["controls"].items() if "training" in r]
  if sup:
    lines += ["", "Supervised rows: their own category head on the held-out episodes, and "
              "their training (early stopping on the validation loss).", ""]
    for n, r in sup:
      t = r["training"]
      lines.append(f"- {n}: head accuracy {_f(r['head_category_accuracy'])}, head mAP "
                   f"{_f(r['head_category_map'])}; {t['steps']} steps, best at "
                   f"{t['best_step']}, stopped by {t['stopped']}")
  lines += ["", "## Targets", "", "| target | value | |", "|---|---|---|"]
  for t in record["targets"]:
    status = "n/a" if t["met"] is None else ("MET" if t["met"] else "NOT MET")
    lines.append(f"| {t['control']} {t['metric']} {t['op']} {t['threshold']} | "
                 f"{_f(t['value'])} | {status} |")
  lines += ["", "## Machine", "", _machine.markdown(record["machine"]), ""]
  return "\n".join(lines)


def _jsonable(x):
  if isinstance(x, dict):
    return {str(k): _jsonable(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [_jsonable(v) for v in x]
  if isinstance(x, float) and not math.isfinite(x):
    return None
  if hasattr(x, "item"):
    return _jsonable(x.item())
  return x


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments {argv[1:]} (flags are --name=value)")
  for name in ("episodes_per_task", "poses_per_episode"):
    if FLAGS[name].value < 1:
      raise app.UsageError(f"--{name} must be >= 1, got {FLAGS[name].value}")
  config = env_config()
  from roma_jax.analysis import patch_data, probes
  from roma_jax.env import tasks as tasks_lib
  task_names = tuple(FLAGS.tasks) if FLAGS.tasks else patch_data.DEFAULT_TASKS
  bad = [t for t in task_names if t not in tasks_lib.TASK_NAMES]
  if bad:
    raise app.UsageError(f"--tasks: {bad} not among: {', '.join(tasks_lib.TASK_NAMES)}")
  controls = tuple(FLAGS.controls) if FLAGS.controls else probes.FEATURE_MAPS
  bad = [c for c in controls if c not in probes.FEATURE_MAPS]
  if bad:
    raise app.UsageError(f"--controls: {bad} not among: {', '.join(probes.FEATURE_MAPS)}")
  out = FLAGS.out or os.path.join("results", "benchmarks",
                                  f"appearance_{config.appearance}_{FLAGS.preset}")
  for ext in (".json", ".md"):
    out = out[:-len(ext)] if out.endswith(ext) else out
  start = time.time()
  _say(f"collecting patches: {len(task_names)} tasks x {FLAGS.episodes_per_task} episodes "
       f"x {FLAGS.poses_per_episode} poses (P={config.patch_size})")
  data = patch_data.collect(config, task_names, FLAGS.episodes_per_task,
                            FLAGS.poses_per_episode, seed=FLAGS.seed)
  collect_s = time.time() - start
  _say(f"  {len(data):,} patches in {collect_s:.1f} s")
  if FLAGS.dataset_out:
    data.save(FLAGS.dataset_out)
    _say(f"  saved {FLAGS.dataset_out}")
  train, test = data.split_by_episode(0.8, FLAGS.seed)
  dataset = dict(patches=len(data), train_patches=len(train), test_patches=len(test),
                 episodes=int(len(data.episodes())), tasks=list(task_names),
                 poses_per_episode=FLAGS.poses_per_episode, patch_size=data.patch_size,
                 distinct_patches=probes.distinct_count(data.patches),
                 exact_duplicate_rate=probes.exact_duplicate_rate(train.patches, test.patches),
                 collect_s=collect_s)
  _say(f"  distinct patches {dataset['distinct_patches']:,}; held-out exact duplicates "
       f"{dataset['exact_duplicate_rate']:.3f}")
  controls = probes.probe_all(train, test, network_preset=FLAGS.preset, controls=controls,
                              seed=FLAGS.seed, progress=lambda line: _say(f"  {line}"))
  args = " ".join(f"--{k}={FLAGS[k].value}" for k in ("appearance", "preset", "patch_size",
                                                     "episodes_per_task", "poses_per_episode",
                                                     "seed") if FLAGS[k].value is not None)
  record = dict(appearance=config.appearance, preset=FLAGS.preset,
                command=f"python -m {_PROG} {args}", env_config=data.info["config"],
                state_names=list(data.state_names), dataset=dataset, controls=controls,
                probe_config=probes.ProbeConfig().__dict__,
                supervised_config=probes.SupervisedConfig().__dict__,
                wall_s=time.time() - start, machine=_machine.describe())
  record["targets"] = evaluate_targets(record)
  record = _jsonable(record)
  os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
  with open(out + ".json", "w") as f:
    json.dump(record, f, indent=2)
    f.write("\n")
  md = markdown(record)
  with open(out + ".md", "w") as f:
    f.write(md)
  _say("\n" + md[md.index("| control |"):md.index("## Machine")])
  _say(f"wrote {out}.json and {out}.md ({record['wall_s']:.0f} s)")


if __name__ == "__main__":
  runner.run_cli(main, _PROG)
