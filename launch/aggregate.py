"""Tables and learning curves from the per-seed results of launch/experiment.py.

    python -m launch.aggregate --results_dir=results/shared_2000    # the README's table
    python -m launch.aggregate --results_dir=results/lr_sweep --tasks=fill_cup
    python -m launch.aggregate --results_dir=results/archive/x --reference_dir=results/paper
    python -m launch.aggregate --results_dir=results/compare \
        --agent_dirs=gt=results/archive/a,roma=results/archive/b   # agents from several sweeps

Reads <results_dir>/<task>/<agent>/seed_<k>.csv (an agent named in --agent_dirs from
<its dir>/<task>/<agent>/ instead) and writes
  <results_dir>/<task>/summary.md   agent, seeds, final success mean +- SE, final IQM [95%
                                    bootstrap CI], AUC, % of the reference agent's AUC,
                                    steps to --threshold (mean curve), seeds reaching it;
  <results_dir>/<task>/curves.png   mean +- SE and IQM [95% CI] curves (needs matplotlib:
                                    pip install -e ".[plots]"; without it only the tables);
                                    with --reference_dir, the reference agent's curve
                                    from there is drawn too, black and dashed;
  <results_dir>/summary.md          the headline: one row per task x agent (seeds, final
                                    success, % of the reference's AUC with its 95% bootstrap
                                    interval, steps to --threshold), then every statistic,
                                    over every task with runs (--tasks only limits which
                                    task folders are rewritten), then --paired: agent A's
                                    lead over agent B in % of the reference's AUC, paired
                                    by seed, per task and over all tasks (mean, sd, se);
  <results_dir>/curves.png          one panel per task, every agent's mean +- SE curve.
The statistics are roma_jax.analysis.curves.
"""
from __future__ import annotations

import dataclasses
import glob
import os
import sys

import numpy as np
from absl import app, flags

FLAGS = flags.FLAGS
flags.DEFINE_string("results_dir", "results/shared_2000", "Where launch.experiment wrote its "
                    "results (default: the default setting's, the README's headline).")
flags.DEFINE_list("tasks", [], "Comma-separated tasks whose summary.md and curves.png to "
                  "rewrite (default: every task folder with runs). The top-level summary.md "
                  "always lists every task with runs.")
flags.DEFINE_string("reference_agent", "gt", "The agent whose AUC is 100% (ground truth).")
flags.DEFINE_string("reference_dir", "", "Where the reference agent's runs are read from "
                    "(default: --results_dir). A tuning sweep without gt runs of its own, e.g. "
                    "--results_dir=results/archive/x --reference_dir=results/paper, is then "
                    "compared with that folder's gt.")
flags.DEFINE_list("agent_dirs", [], "Comma-separated agent=folder pairs: that agent's runs are "
                  "read from <folder>/<task>/<agent>/ instead of --results_dir, so one table "
                  "and one plot per task can show agents from different sweeps, e.g. "
                  "--results_dir=results/compare --agent_dirs=gt=results/archive/a,"
                  "roma=results/archive/b. --results_dir is still where the tables and plots "
                  "are written, and needs no runs of its own.")
flags.DEFINE_float("threshold", 0.9, "Success rate for 'steps to threshold'.")
flags.DEFINE_list("paired", ["roma:rodqn"], "Comma-separated A:B agent pairs whose paired "
                  "per-seed difference of % of the reference's AUC the summary reports.")

_ORDER = ("gt", "roma", "rodqn")  # table order after the reference; others alphabetically
_RESAMPLES, _CONFIDENCE, _BOOT_SEED = 2000, 0.95, 0


@dataclasses.dataclass
class AgentStats:
  agent: str
  env_steps: np.ndarray
  success: np.ndarray          # [S, E]
  mean: np.ndarray
  se: np.ndarray
  iqm: np.ndarray
  ci: tuple                    # (lower [E], upper [E])
  auc: float                   # trapezoid over its own points
  pct_ref: float | None        # None: no reference runs
  pct_note: str                # why pct_ref is missing / NaN
  pct_ci: tuple | None         # 95% bootstrap interval of pct_ref; None: none or reference
  common: np.ndarray | None    # points shared with the reference
  steps_to: int | None
  seeds_reaching: int


def _agents_in(task_dir: str) -> list[str]:
  found = sorted(os.path.basename(os.path.dirname(p))
                 for p in glob.glob(os.path.join(task_dir, "*", "seed_*.csv")))
  return list(dict.fromkeys(found))


def discover_tasks(results_dir: str, agent_dirs: dict[str, str] | None = None) -> list[str]:
  """Task folders that hold at least one <agent>/seed_<k>.csv: in results_dir (agents
  named in agent_dirs aside), or, for each agent in agent_dirs, in its folder."""
  agent_dirs = agent_dirs or {}
  found = {(os.path.basename(os.path.dirname(os.path.dirname(p))),
            os.path.basename(os.path.dirname(p)))
           for p in glob.glob(os.path.join(results_dir, "*", "*", "seed_*.csv"))}
  tasks = {task for task, agent in found if agent not in agent_dirs}
  for agent, folder in agent_dirs.items():
    tasks |= {os.path.basename(os.path.dirname(os.path.dirname(p)))
              for p in glob.glob(os.path.join(folder, "*", agent, "seed_*.csv"))}
  return sorted(tasks)


def parse_agent_dirs(pairs: list[str]) -> dict[str, str]:
  """{agent: folder} from ["agent=folder", ...]; ValueError naming the bad pair."""
  out = {}
  for pair in pairs:
    agent, sep, folder = pair.partition("=")
    agent, folder = agent.strip(), folder.strip()
    if not sep or not agent or not folder:
      raise ValueError(f"--agent_dirs: {pair!r} is not agent=folder "
                       "(e.g. roma=results/archive/x)")
    if agent in out:
      raise ValueError(f"--agent_dirs names {agent} twice ({out[agent]} and {folder})")
    if not os.path.isdir(folder):
      raise ValueError(f"--agent_dirs: {agent}'s folder {folder} is not a directory")
    out[agent] = folder
  return out


def agent_sources(results_dir: str, task: str,
                  agent_dirs: dict[str, str] | None = None) -> dict[str, str]:
  """{agent: the results folder its runs of `task` are read from}."""
  agent_dirs = agent_dirs or {}
  sources = {a: results_dir for a in _agents_in(os.path.join(results_dir, task))
             if a not in agent_dirs}
  for agent, folder in agent_dirs.items():
    if agent in _agents_in(os.path.join(folder, task)):
      sources[agent] = folder
  return sources


def _ordered(agents: list[str], reference: str) -> list[str]:
  rank = {a: i for i, a in enumerate((reference,) + tuple(a for a in _ORDER if a != reference))}
  return sorted(agents, key=lambda a: (rank.get(a, len(rank)), a))


def task_stats(results_dir: str, task: str, reference: str, threshold: float,
               reference_dir: str | None = None, agent_dirs: dict[str, str] | None = None):
  """(AgentStats of every agent in results_dir/task, the reference's AgentStats when read
  from reference_dir or None). The reference agent's runs are read from reference_dir
  when given (None: results_dir), and none there means no reference. An agent named in
  agent_dirs is read from its folder there instead of results_dir."""
  from roma_jax.analysis import curves as C
  sources = agent_sources(results_dir, task, agent_dirs)
  agents = _ordered(list(sources), reference)
  loaded = {a: C.load_runs(sources[a], task, a) for a in agents}
  outside = None
  if reference_dir is None:
    ref = loaded.get(reference)
  else:
    outside = reference_curve(reference_dir, task, reference, threshold)
    ref = None if outside is None else (outside.env_steps, outside.success)
  stats = [_agent_stats(agent, loaded[agent][0], loaded[agent][1], ref, reference, threshold,
                        is_reference=agent == reference and reference_dir is None)
           for agent in agents]
  return stats, outside


def reference_curve(reference_dir: str, task: str, reference: str, threshold: float):
  """AgentStats of the reference agent's runs in reference_dir/task (its own 100%), drawn
  beside a tuning folder's agents; None without runs there."""
  from roma_jax.analysis import curves as C
  if reference not in _agents_in(os.path.join(reference_dir, task)):
    return None
  steps, success, _ = C.load_runs(reference_dir, task, reference)
  return _agent_stats(reference, steps, success, (steps, success), reference, threshold,
                      is_reference=True)


def _agent_stats(agent, steps, success, ref, reference, threshold,
                 is_reference: bool = False) -> AgentStats:
  """One agent's statistics; ref = (env_steps, success) of the reference agent or None;
  is_reference: these are the reference runs themselves (100%, no interval)."""
  from roma_jax.analysis import curves as C
  mean, se = C.mean_and_standard_error(success)
  pct, note, common, pct_ci = None, f"no {reference} runs", None, None
  if ref is not None:
    # Same x range for both: only the evaluation points they share.
    common = C.common_points(steps, ref[0])
    if len(common) < 2:
      pct, note = float("nan"), f"fewer than 2 evaluation points shared with {reference}"
    else:
      ref_auc = C.auc(common, C.restrict(ref[0], ref[1].mean(0), common))
      pct = C.percent_of_reference_auc(C.auc(common, C.restrict(steps, mean, common)),
                                       ref_auc)
      note = f"{reference} AUC is 0: it never succeeded" if ref_auc == 0 else ""
      if ref_auc != 0 and not is_reference:
        pct_ci = C.percent_of_reference_auc_ci(
            C.auc(common, C.restrict(steps, success, common)),
            C.auc(common, C.restrict(ref[0], ref[1], common)), _RESAMPLES, _CONFIDENCE,
            _BOOT_SEED)
  return AgentStats(
      agent=agent, env_steps=steps, success=success, mean=mean, se=se,
      iqm=C.interquartile_mean(success, axis=0),
      ci=C.iqm_bootstrap_ci(success, _RESAMPLES, _CONFIDENCE, _BOOT_SEED),
      auc=float(C.auc(steps, mean)), pct_ref=pct, pct_note=note, pct_ci=pct_ci,
      common=common,
      steps_to=C.steps_to_threshold(steps, mean, threshold),
      seeds_reaching=int(np.sum(np.any(C.reaches(success, threshold), axis=1))))


# ------------------------------------------------------------------ markdown
def _pct(x: float) -> str:
  return f"{100 * x:.1f}%"


def _row(s: AgentStats) -> list[str]:
  span = s.env_steps[-1] - s.env_steps[0]
  pct = (f"n/a ({s.pct_note})" if s.pct_ref is None or np.isnan(s.pct_ref)
         else f"{s.pct_ref:.1f}%")
  return [s.agent, str(s.success.shape[0]),
          f"{_pct(s.mean[-1])} ± {100 * s.se[-1]:.1f}",
          f"{_pct(s.iqm[-1])} [{100 * s.ci[0][-1]:.1f}, {100 * s.ci[1][-1]:.1f}]",
          f"{s.auc / span:.3f}" if span > 0 else "n/a", pct,
          f"{s.steps_to:,}" if s.steps_to is not None else "never",
          f"{s.seeds_reaching}/{s.success.shape[0]}"]


def _header(reference: str, threshold: float) -> list[str]:
  t = f"{100 * threshold:g}%"
  return ["agent", "seeds", "final success (mean ± SE)", "final IQM [95% CI]", "AUC",
          f"% of {reference} AUC", f"steps to {t} (mean curve)", f"seeds reaching {t}"]


def _headline_header(reference: str, threshold: float) -> list[str]:
  return ["task", "agent", "seeds", "final success (mean ± SE)",
          f"% of {reference} AUC [95% CI]", f"steps to {100 * threshold:g}% (mean curve)"]


def _headline_row(task: str, s: AgentStats) -> list[str]:
  """The headline's cells: the full table's, with the % of the reference's AUC interval."""
  if s.pct_ref is None or np.isnan(s.pct_ref):
    pct = "n/a"
  elif s.pct_ci is None or np.isnan(s.pct_ci[0]):
    pct = f"{s.pct_ref:.1f}%"
  else:
    pct = f"{s.pct_ref:.1f}% [{s.pct_ci[0]:.1f}, {s.pct_ci[1]:.1f}]"
  return [task, s.agent, str(s.success.shape[0]), f"{_pct(s.mean[-1])} ± {100 * s.se[-1]:.1f}",
          pct, f"{s.steps_to:,}" if s.steps_to is not None else "never"]


def _headline_notes(reference: str, threshold: float) -> str:
  t = f"{100 * threshold:g}%"
  return "\n".join([
      "- final success: at each agent's last evaluation point, mean ± standard error "
      "(std(ddof=1) / sqrt(seeds)) over seeds.",
      f"- % of {reference} AUC: area under the agent's mean success curve as a share of "
      f"{reference}'s, both over the evaluation points they share. [95% CI]: percentile "
      f"bootstrap over seeds ({_RESAMPLES} resamples, seed {_BOOT_SEED}), the agent's seeds "
      f"and {reference}'s resampled independently (the seed counts may differ); with 3 seeds "
      f"it is coarse. {reference}'s own row is 100% by definition; n/a where {reference} has "
      "no runs or its AUC is 0.",
      f"- steps to {t}: the first evaluation point where the mean curve over seeds reaches "
      f"{t}; never if it does not.",
  ])


def _table(header: list[str], rows: list[list[str]]) -> str:
  lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
  return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def _notes(stats: list[AgentStats], reference: str, threshold: float,
           reference_from: str = "", read_from: str = "") -> str:
  t = f"{100 * threshold:g}%"
  points = {(len(s.env_steps), int(s.env_steps[0]), int(s.env_steps[-1])) for s in stats}
  lines = [
      "- final: at each agent's last evaluation point; SE = std(ddof=1) / sqrt(seeds).",
      "- IQM: rliable's interquartile mean (scipy.stats.trim_mean(x, 0.25)): with fewer "
      "than 4 seeds nothing is trimmed and it equals the mean. 95% CI: percentile "
      f"bootstrap over seeds ({_RESAMPLES} resamples, seed {_BOOT_SEED}).",
      "- AUC: trapezoid area under the mean success curve over the agent's own evaluation "
      "points, divided by their env-step range (1.0 = 100% success at every evaluation).",
      f"- % of {reference} AUC: both areas over the evaluation points the agent shares with "
      f"{reference} only (same x range); n/a where {reference} has no runs or its AUC is 0.",
      f"- steps to {t}: the first evaluation point where the mean curve over seeds reaches "
      f"{t}. seeds reaching {t}: seeds whose own curve reaches it at some evaluation.",
  ]
  if reference_from:
    lines.append(f"- the {reference} runs that % of {reference} AUC compares with: "
                 f"{reference_from}.")
  if read_from:
    lines.append(f"- runs read from (--agent_dirs): {read_from}.")
  if len(points) == 1:
    n, lo, hi = next(iter(points))
    lines.append(f"- every agent was evaluated at the same {n} points, {lo:,} to {hi:,} "
                 "env steps.")
  else:
    for s in stats:
      shared = ("" if s.common is None or len(s.common) == 0 else
                f"; shared with {reference}: {len(s.common)} points, {int(s.common[0]):,} "
                f"to {int(s.common[-1]):,}")
      lines.append(f"- {s.agent}: {len(s.env_steps)} evaluation points, "
                   f"{int(s.env_steps[0]):,} to {int(s.env_steps[-1]):,} env steps{shared}.")
  return "\n".join(lines)


def parse_pairs(pairs: list[str]) -> list[tuple[str, str]]:
  """[(A, B)] from "A:B" strings; ValueError naming a malformed one."""
  out = []
  for pair in pairs:
    a, sep, b = pair.partition(":")
    if not sep or not a or not b or a == b:
      raise ValueError(f"--paired: {pair!r} is not A:B with two different agent names")
    out.append((a, b))
  return out


def paired_section(results_dir: str, tasks: list[str], reference: str,
                   pairs: list[tuple[str, str]], agent_dirs: dict[str, str]) -> list[str]:
  """Markdown lines: per pair, one row per task (and all tasks pooled) of A's % of the
  reference's AUC minus B's, paired by seed (analysis.paired), over the seeds all three
  agents have, up to the last evaluation point they share. Tasks lacking one of the three
  agents are left out."""
  from roma_jax.analysis import paired as P
  lines = []
  for a, b in pairs:
    rows, pooled = [], []
    for task in tasks:
      folders = [os.path.join(agent_dirs.get(x, results_dir), task, x) for x in (reference, a, b)]
      if not all(os.path.isdir(f) for f in folders):
        continue
      runs = [P.read_seed_curves(f) for f in folders]
      seeds = sorted(set.intersection(*(set(r) for r in runs)))
      if not seeds:
        continue
      last = min(int(r[s][0][-1]) for r in runs for s in seeds)
      share = P.paired_shares([tuple(folders)], seeds, last)
      d = [r.difference for r in share]
      pooled += d
      m = P.summarize_differences(d)
      rows.append([task, ",".join(map(str, seeds)), f"{last:,}",
                   f"{np.mean([r.share_a for r in share]):.1f}%",
                   f"{np.mean([r.share_b for r in share]):.1f}%", f"{m['mean']:+.1f}",
                   _num(m["sd"]), _num(m["se"]), f"{m['a_ahead']}/{m['pairs']}"])
    if not rows:
      continue
    if len(rows) > 1:
      m = P.summarize_differences(pooled)
      rows.append(["all tasks", f"{len(pooled)} pairs", "", "", "", f"{m['mean']:+.1f}",
                   _num(m["sd"]), _num(m["se"]), f"{m['a_ahead']}/{m['pairs']}"])
    lines += ["", f"## {a} against {b}, paired by seed", "",
              f"Each seed's area under its success curve as % of {reference}'s area on the "
              f"same seed, up to the last evaluation all three share; the difference "
              f"{a} - {b} per seed, its mean, sd (ddof=1) and standard error sd / sqrt(pairs)."
              " \"all tasks\" pools every (task, seed) pair.", "",
              _table(["task", "seeds", "up to env steps", f"{a} % of {reference}",
                      f"{b} % of {reference}", f"{a} - {b} (points)", "sd", "se",
                      f"seeds {a} ahead"], rows)]
  return lines


def _num(x: float) -> str:
  return "n/a" if not np.isfinite(x) else f"{x:.1f}"


def _write(path: str, text: str) -> None:
  tmp = path + ".tmp"
  with open(tmp, "w") as f:
    f.write(text)
  os.replace(tmp, path)


# ------------------------------------------------------------------ plots
def plot_task(path: str, task: str, stats: list[AgentStats], threshold: float,
              reference: AgentStats | None = None, reference_label: str = "") -> bool:
  """curves.png with two panels; False (nothing written) without matplotlib. `reference`
  (another folder's reference agent) is drawn in black, dashed, under `reference_label`."""
  try:
    import matplotlib
    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter
  except ImportError:
    return False
  fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
  if reference is not None:
    r, x = reference, reference.env_steps
    axes[0].plot(x, r.mean, color="black", ls="--", lw=1.2,
                 label=f"{reference_label} ({r.success.shape[0]} seeds)")
    axes[0].fill_between(x, r.mean - r.se, r.mean + r.se, color="black", alpha=0.08)
    axes[1].plot(x, r.iqm, color="black", ls="--", lw=1.2, label=reference_label)
    axes[1].fill_between(x, r.ci[0], r.ci[1], color="black", alpha=0.08)
  for s in stats:
    x = s.env_steps
    line, = axes[0].plot(x, s.mean, label=f"{s.agent} ({s.success.shape[0]} seeds)")
    axes[0].fill_between(x, s.mean - s.se, s.mean + s.se, color=line.get_color(), alpha=0.2)
    axes[1].plot(x, s.iqm, color=line.get_color(), label=s.agent)
    axes[1].fill_between(x, s.ci[0], s.ci[1], color=line.get_color(), alpha=0.2)
  for ax, title in zip(axes, ("mean ± standard error", "IQM, 95% bootstrap CI")):
    _style_axis(ax, f"{task}: {title}", threshold, EngFormatter)
  axes[0].set_ylabel("success rate")
  axes[0].set_ylim(-0.02, 1.02)
  axes[0].legend(loc="lower right", fontsize="small")
  _save_figure(plt, fig, path, dpi=120)
  return True


def _style_axis(ax, title: str, threshold: float, eng_formatter) -> None:
  """The threshold line, title, x label and grid every curves panel has."""
  ax.axhline(threshold, color="grey", lw=0.8, ls="--")
  ax.set_title(title)
  ax.set_xlabel("environment steps")
  # 100k, not 100000: six-digit tick labels run into each other at this width
  ax.xaxis.set_major_formatter(eng_formatter(sep=""))
  ax.grid(alpha=0.3)


def _save_figure(plt, fig, path: str, dpi: int) -> None:
  """tight_layout, then written to a temporary file and renamed (a reader never sees half a
  PNG)."""
  fig.tight_layout()
  tmp = path + ".tmp.png"
  fig.savefig(tmp, dpi=dpi)
  plt.close(fig)
  os.replace(tmp, path)


def plot_overview(path: str, tasks: list[tuple[str, list[AgentStats]]],
                  threshold: float) -> bool:
  """curves.png of a whole folder: one panel per task, every agent's mean ± SE curve, the
  same colour for an agent in every panel; False (nothing written) without matplotlib."""
  try:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import EngFormatter
  except ImportError:
    return False
  agents = list(dict.fromkeys(s.agent for _, stats in tasks for s in stats))
  colours = {a: f"C{i}" for i, a in enumerate(agents)}
  fig, axes = plt.subplots(1, len(tasks), figsize=(3.6 * len(tasks) + 0.6, 3.4), sharey=True,
                           squeeze=False)
  for ax, (task, stats) in zip(axes[0], tasks):
    for s in stats:
      x, c = s.env_steps, colours[s.agent]
      ax.plot(x, s.mean, color=c, label=f"{s.agent} ({s.success.shape[0]} seeds)")
      ax.fill_between(x, s.mean - s.se, s.mean + s.se, color=c, alpha=0.2)
    _style_axis(ax, task, threshold, EngFormatter)
    ax.legend(loc="lower right", fontsize="small")
  axes[0][0].set_ylabel("success rate (mean ± SE)")
  axes[0][0].set_ylim(-0.02, 1.02)
  _save_figure(plt, fig, path, dpi=110)
  return True


# ------------------------------------------------------------------ main
def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  results_dir, reference, threshold = FLAGS.results_dir, FLAGS.reference_agent, FLAGS.threshold
  reference_dir = FLAGS.reference_dir or None
  if reference_dir is not None and not os.path.isdir(reference_dir):
    raise app.UsageError(f"--reference_dir={reference_dir} is not a directory")
  if reference_dir is not None and os.path.abspath(reference_dir) == os.path.abspath(results_dir):
    reference_dir = None  # the same folder: nothing to read from elsewhere
  try:
    agent_dirs = parse_agent_dirs(FLAGS.agent_dirs)
  except ValueError as e:
    raise app.UsageError(str(e))
  if reference in agent_dirs and reference_dir is not None:
    raise app.UsageError(f"--reference_dir and --agent_dirs both say where {reference} is "
                         f"read from ({reference_dir}, {agent_dirs[reference]}): give one")
  try:
    pairs = parse_pairs(FLAGS.paired)
  except ValueError as e:
    raise app.UsageError(str(e))
  if agent_dirs:
    os.makedirs(results_dir, exist_ok=True)  # the output folder may hold no runs
  where = results_dir + "".join(f", {a} from {d}" for a, d in agent_dirs.items())
  found = discover_tasks(results_dir, agent_dirs)
  tasks = list(dict.fromkeys(FLAGS.tasks)) or found
  if not tasks:
    raise app.UsageError(f"no runs in {where} (expected <task>/<agent>/seed_<k>.csv)")
  missing = [t for t in tasks if t not in found]
  if missing:
    raise app.UsageError(f"--tasks: no runs for {', '.join(missing)} in {where}; "
                         f"tasks with runs: {', '.join(found) or 'none'}")
  command = f"python -m launch.aggregate --results_dir={results_dir}"
  other_folders = ((f" --reference_dir={reference_dir}" if reference_dir else "")
                   + (" --agent_dirs=" + ",".join(f"{a}={d}" for a, d in agent_dirs.items())
                      if agent_dirs else ""))
  header = _header(reference, threshold)
  all_rows, headline_rows, overview, warned = [], [], [], False
  for task in found:  # the overall table covers every task, so --tasks=X drops none
    try:
      stats, outside_reference = task_stats(results_dir, task, reference, threshold,
                                            reference_dir, agent_dirs)
    except (ValueError, FileNotFoundError) as e:
      sys.exit(f"launch.aggregate: {e}")
    rows = [_row(s) for s in stats]
    all_rows += [[task] + r for r in rows]
    headline_rows += [_headline_row(task, s) for s in stats]
    overview.append((task, stats))
    reference_from = ""
    if reference_dir is not None:
      ref_folder = os.path.join(reference_dir, task, reference)
      reference_from = (f"`{ref_folder}/` ({len(glob.glob(os.path.join(ref_folder, 'seed_*.csv')))}"
                        " seeds)" if os.path.isdir(ref_folder) else f"none in `{ref_folder}/`")
    read_from = ""
    if agent_dirs:  # task_stats read each agent named there from its folder, the rest here
      read_from = "; ".join(
          f"{s.agent} `{os.path.join(agent_dirs.get(s.agent, results_dir), task, s.agent)}/`"
          for s in stats)
    if task not in tasks:
      continue
    task_dir = os.path.join(results_dir, task)
    os.makedirs(task_dir, exist_ok=True)
    if reference in [s.agent for s in stats]:
      outside_reference = None  # the folder's own reference curve is drawn already
    plotted = plot_task(os.path.join(task_dir, "curves.png"), task, stats, threshold,
                        outside_reference, f"{reference} from --reference_dir")
    if not plotted and not warned:
      print('note: matplotlib is not installed (pip install -e ".[plots]"): writing tables '
            "only, no curves.png")
      warned = True
    md = [f"# {task}", "",
          f"Success rate over seeds from `{task}/<agent>/seed_<k>.csv` (launch.experiment; "
          "each run's config, command and machine are in seed_<k>.json); regenerate with "
          f"`{command} --tasks={task}{other_folders}`.", "",
          _table(header, rows), "",
          _notes(stats, reference, threshold, reference_from, read_from)]
    if plotted:
      md += ["", "![learning curves](curves.png)"]
    _write(os.path.join(task_dir, "summary.md"), "\n".join(md) + "\n")
    print(f"{task}: {len(stats)} agent(s) -> {os.path.join(task_dir, 'summary.md')}"
          + (" and curves.png" if plotted else ""))
  plotted = plot_overview(os.path.join(results_dir, "curves.png"), overview, threshold)
  md = ["# Summary", "",
        f"One row per task and agent, from `<task>/<agent>/seed_<k>.csv`; regenerate with "
        f"`{command}{other_folders}`.", "",
        _table(_headline_header(reference, threshold), headline_rows), "",
        _headline_notes(reference, threshold)]
  if plotted:
    md += ["", "![learning curves](curves.png)"]
  md += ["", "## All statistics", "",
         f"Details, notes and curves in `<task>/summary.md`. "
         f"% of {reference} AUC compares both agents over the evaluation points they share "
         "(same x range).", "", _table(["task"] + header, all_rows)]
  try:
    md += paired_section(results_dir, found, reference, pairs, agent_dirs)
  except ValueError as e:
    sys.exit(f"launch.aggregate: {e}")
  _write(os.path.join(results_dir, "summary.md"), "\n".join(md) + "\n")
  print(f"summary of {len(found)} task(s) -> {os.path.join(results_dir, 'summary.md')}")


if __name__ == "__main__":
  app.run(main)
