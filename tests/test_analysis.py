"""Learning-curve statistics (roma_jax.analysis.curves) and the aggregator (launch.aggregate)."""
from __future__ import annotations

import csv
import os
import shutil

import numpy as np
import pytest
from conftest import run_absl_main

from roma_jax.analysis import curves as C


# ----------------------------------------------------------------------- statistics
def test_mean_and_standard_error():
  x = np.array([[0.0, 1.0], [0.5, 1.0], [1.0, 1.0]])
  mean, se = C.mean_and_standard_error(x)
  np.testing.assert_allclose(mean, [0.5, 1.0])
  np.testing.assert_allclose(se, [0.5 / np.sqrt(3), 0.0])  # std(ddof=1) of 0, .5, 1 is .5
  mean, se = C.mean_and_standard_error(np.array([[0.3, 0.7]]))
  np.testing.assert_allclose(mean, [0.3, 0.7])
  np.testing.assert_array_equal(se, [0.0, 0.0])  # one seed: no spread, not NaN


def test_iqm_known_values():
  # Symmetric data: the middle 50% has the same mean as all of it.
  assert C.interquartile_mean(np.arange(1.0, 9.0)) == pytest.approx(4.5)
  # An outlier at either end is trimmed away (n=8: 2 values dropped per end).
  assert C.interquartile_mean([1, 2, 3, 4, 5, 6, 7, 1000.0]) == pytest.approx(4.5)
  assert C.interquartile_mean([-1000.0, 2, 3, 4, 5, 6, 7, 8]) == pytest.approx(4.5)
  # By hand: n=6 drops floor(1.5)=1 per end of sorted [0, 0, 1, 1, 1, 5] -> mean(0, 1, 1, 1).
  assert C.interquartile_mean([1, 5, 0, 1, 0, 1.0]) == pytest.approx(0.75)
  # n=5 drops 1 per end: [.1 .3 .5 .7 .9] -> mean(.3, .5, .7).
  assert C.interquartile_mean([0.9, 0.1, 0.5, 0.3, 0.7]) == pytest.approx(0.5)
  # Fewer than 4 seeds: nothing is trimmed (rliable / scipy.stats.trim_mean behaviour).
  assert C.interquartile_mean([0.0, 0.1, 0.9]) == pytest.approx(1.0 / 3)
  # Per evaluation point over seeds (axis 0).
  x = np.array([[0, 10], [1, 11], [2, 12], [100, -100.0]])
  np.testing.assert_allclose(C.interquartile_mean(x, axis=0), [1.5, 10.5])


def test_iqm_matches_scipy_trim_mean():
  stats = pytest.importorskip("scipy.stats")
  rng = np.random.default_rng(0)
  for n in (1, 2, 3, 4, 5, 7, 10, 13):
    x = rng.normal(size=(n, 6))
    np.testing.assert_allclose(C.interquartile_mean(x, axis=0),
                               stats.trim_mean(x, 0.25, axis=0), rtol=1e-12)


def test_iqm_bootstrap_ci():
  rng = np.random.default_rng(1)
  x = rng.uniform(size=(5, 7))
  lo, hi = C.iqm_bootstrap_ci(x, num_resamples=500, seed=3)
  iqm = C.interquartile_mean(x, axis=0)
  assert lo.shape == hi.shape == (7,)
  assert np.all(lo <= iqm) and np.all(iqm <= hi) and np.all(lo < hi)
  # Deterministic given the seed; another seed resamples differently.
  lo2, hi2 = C.iqm_bootstrap_ci(x, num_resamples=500, seed=3)
  np.testing.assert_array_equal(lo, lo2)
  np.testing.assert_array_equal(hi, hi2)
  lo3, _ = C.iqm_bootstrap_ci(x, num_resamples=500, seed=4)
  assert not np.array_equal(lo, lo3)
  # A wider confidence gives a wider interval.
  lo99, hi99 = C.iqm_bootstrap_ci(x, num_resamples=500, confidence=0.99, seed=3)
  assert np.all(lo99 <= lo) and np.all(hi <= hi99)
  # Identical seeds: no uncertainty at all.
  same = np.tile([[0.0, 0.25, 0.9]], (4, 1))
  lo, hi = C.iqm_bootstrap_ci(same)
  np.testing.assert_array_equal(lo, same[0])
  np.testing.assert_array_equal(hi, same[0])
  with pytest.raises(ValueError, match="confidence"):
    C.iqm_bootstrap_ci(x, confidence=95)


def test_trapezoid_auc_and_percent_of_reference():
  steps = np.array([0, 100, 300])
  assert C.auc(steps, [0.0, 1.0, 1.0]) == pytest.approx(50 + 200)
  # Uneven spacing, [S, E] input: one area per seed.
  np.testing.assert_allclose(C.auc(steps, [[0.0, 1.0, 1.0], [1.0, 1.0, 0.0]]), [250, 200])
  # A linear ramp 0 -> 1 over [0, 1000] has half the area of the constant 1 curve.
  x = np.linspace(0, 1000, 11)
  assert C.auc(x, x / 1000) == pytest.approx(0.5 * C.auc(x, np.ones(11)))
  with pytest.raises(ValueError, match="points"):
    C.auc(steps, [0.0, 1.0])
  assert C.percent_of_reference_auc(150.0, 300.0) == pytest.approx(50.0)
  assert C.percent_of_reference_auc(360.0, 300.0) == pytest.approx(120.0)
  assert np.isnan(C.percent_of_reference_auc(10.0, 0.0))  # reference never succeeded
  np.testing.assert_allclose(C.percent_of_reference_auc([1.0, 2.0], [2.0, 0.0]), [50.0, np.nan])


def test_percent_of_reference_auc_interval():
  # Identical seeds: no spread, the interval is the point.
  lo, hi = C.percent_of_reference_auc_ci([0.5, 0.5, 0.5], [1.0, 1.0], 500)
  assert lo == pytest.approx(50.0) and hi == pytest.approx(50.0)
  # Spread in the agent's seeds: the interval holds the ratio of the means, within the
  # extremes that resampling can give (every seed the lowest, every seed the highest).
  agent, ref = [0.4, 0.5, 0.6, 0.7], [0.8, 1.0]
  lo, hi = C.percent_of_reference_auc_ci(agent, ref, 2000, 0.95, seed=1)
  point = 100 * np.mean(agent) / np.mean(ref)
  assert 100 * 0.4 / 1.0 <= lo < point < hi <= 100 * 0.7 / 0.8
  assert (lo, hi) == C.percent_of_reference_auc_ci(agent, ref, 2000, 0.95, seed=1)
  narrow = C.percent_of_reference_auc_ci(agent, ref, 2000, 0.5, seed=1)
  assert lo <= narrow[0] <= narrow[1] <= hi
  # A reference that never succeeds leaves the ratio undefined.
  assert np.isnan(C.percent_of_reference_auc_ci([0.5], [0.0, 0.0])[0])
  with pytest.raises(ValueError, match="confidence"):
    C.percent_of_reference_auc_ci(agent, ref, confidence=1.0)
  with pytest.raises(ValueError, match="per-seed"):
    C.percent_of_reference_auc_ci([], ref)


def test_steps_to_threshold():
  steps = [0, 25_000, 50_000, 75_000]
  assert C.steps_to_threshold(steps, [0.0, 0.5, 0.95, 0.85]) == 50_000  # first, not last
  assert C.steps_to_threshold(steps, [0.0, 0.9, 1.0, 1.0]) == 25_000    # reaching counts
  assert C.steps_to_threshold(steps, [0.0, 0.5, 0.89, 0.899]) is None
  assert C.steps_to_threshold(steps, [0.0, 0.5, 0.6, 0.7], threshold=0.5) == 25_000
  # 9 of 10 episodes, as the float32 CSV stores it (0.89999998), reaches 90%; 0.8999 does not.
  stored = float(np.float32(9) / np.float32(10))
  assert stored < 0.9 and C.steps_to_threshold(steps, [0.0, stored, 0.0, 0.0]) == 25_000
  assert C.steps_to_threshold(steps, [0.0, 0.8999, 0.0, 0.0]) is None
  np.testing.assert_array_equal(C.reaches([stored, 0.8999, 1.0]), [True, False, True])


def test_common_points_and_restrict():
  a, b = np.array([0, 100, 200, 300]), np.array([0, 100, 200])
  np.testing.assert_array_equal(C.common_points(a, b), [0, 100, 200])
  np.testing.assert_array_equal(C.restrict(a, [[1, 2, 3, 4]], [100, 300]), [[2, 4]])
  with pytest.raises(ValueError, match="not evaluation points"):
    C.restrict(a, [1, 2, 3, 4], [150])


def _write_seed(path, steps, success, returns=None):
  from launch.runner import CSV_COLUMNS
  os.makedirs(os.path.dirname(path), exist_ok=True)
  seed = int(os.path.basename(path)[5:-4])
  returns = [0.0] * len(steps) if returns is None else returns
  with open(path, "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
    w.writeheader()
    for s, sr, r in zip(steps, success, returns):
      w.writerow(dict.fromkeys(CSV_COLUMNS, "nan") | {"env_steps": s, "seed": seed,
                                                      "success_rate": sr, "return": r})


def test_load_runs(tmp_path):
  folder = tmp_path / "fill_cup" / "roma"
  _write_seed(str(folder / "seed_10.csv"), [0, 50, 100], [0.0, 0.5, 1.0], [1.0, 2.0, 3.0])
  _write_seed(str(folder / "seed_2.csv"), [0, 50, 100], [0.0, 0.25, 0.5])
  (folder / "seed_3.csv.tmp").write_text("an unfinished write")  # ignored
  steps, success, returns = C.load_runs(str(tmp_path), "fill_cup", "roma")
  np.testing.assert_array_equal(steps, [0, 50, 100])
  np.testing.assert_allclose(success, [[0.0, 0.25, 0.5], [0.0, 0.5, 1.0]])  # seed 2, seed 10
  np.testing.assert_allclose(returns[1], [1.0, 2.0, 3.0])
  with pytest.raises(FileNotFoundError, match="seed_"):
    C.load_runs(str(tmp_path), "fill_cup", "gt")
  # A seed evaluated elsewhere (a shorter run) cannot be averaged point by point.
  _write_seed(str(folder / "seed_4.csv"), [0, 50], [0.0, 0.5])
  with pytest.raises(ValueError, match="different env_steps"):
    C.load_runs(str(tmp_path), "fill_cup", "roma")


# ----------------------------------------------------------------------- aggregator
_STEPS = [0, 100, 200, 300, 400]
_SYNTHETIC = {
    # toast_bread: gt mean [0, .5, 1, 1, 1] -> AUC 300, 90% at 200.
    ("toast_bread", "gt"): (_STEPS, [[0, .4, 1, 1, 1], [0, .5, 1, 1, 1], [0, .6, 1, 1, 1]]),
    # roma mean [0, .25, .5, .75, 1] -> AUC 200 = 66.7% of gt, 90% at 400.
    ("toast_bread", "roma"): (_STEPS, [[0, .2, .5, .7, 1], [0, .3, .5, .8, 1],
                                       [0, .25, .5, .75, 1]]),
    # rodqn stopped at 200 steps, mean [0, .25, .5]: AUC 50 vs gt's 100 over the shared
    # [0, 200] = 50% (not 50 / 300 over gt's whole range); never reaches 90%.
    ("toast_bread", "rodqn"): ([0, 100, 200], [[0, .2, .4], [0, .3, .6], [0, .25, .5]]),
    # fill_cup: gt never succeeds, so % of gt AUC is undefined.
    ("fill_cup", "gt"): (_STEPS, [[0] * 5] * 3),
    ("fill_cup", "roma"): (_STEPS, [[0, 0, 0, .5, .9], [0, 0, 0, .5, .95], [0, 0, 0, 0, .2]]),
}


@pytest.fixture
def synthetic_results(tmp_path):
  for (task, agent), (steps, curves) in _SYNTHETIC.items():
    for seed, curve in enumerate(curves):
      _write_seed(str(tmp_path / task / agent / f"seed_{seed}.csv"), steps, curve)
  return tmp_path


def _run_aggregate(**flag_values):
  from launch import aggregate
  run_absl_main(aggregate, **flag_values)


def _table_rows(path):
  """{first cell(s): cells} of the markdown table rows in `path`."""
  rows = {}
  for line in open(path).read().split("paired by seed")[0].splitlines():
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    if line.startswith("| ") and cells[0] not in ("agent", "task"):
      rows[tuple(cells[:2]) if cells[0] in ("toast_bread", "fill_cup") else cells[0]] = cells
  return rows


def test_aggregate_writes_summaries(synthetic_results, capsys):
  _run_aggregate(results_dir=str(synthetic_results))
  rows = _table_rows(synthetic_results / "toast_bread" / "summary.md")
  assert list(rows) == ["gt", "roma", "rodqn"]  # the reference first
  # agent, seeds, final mean +- SE, final IQM [CI], AUC, % of gt AUC, steps to 90%, reaching
  assert rows["gt"][1:] == ["3", "100.0% ± 0.0", "100.0% [100.0, 100.0]", "0.750", "100.0%",
                            "200", "3/3"]
  assert rows["roma"][1] == "3" and rows["roma"][2] == "100.0% ± 0.0"
  assert rows["roma"][4:] == ["0.500", "66.7%", "400", "3/3"]
  assert rows["rodqn"][2] == f"50.0% ± {100 * np.std([.4, .6, .5], ddof=1) / np.sqrt(3):.1f}"
  assert rows["rodqn"][4:] == ["0.250", "50.0%", "never", "0/3"]
  text = (synthetic_results / "toast_bread" / "summary.md").read_text()
  assert "same x range" in text and "rodqn: 3 evaluation points, 0 to 200" in text
  assert f"--results_dir={synthetic_results} --tasks=toast_bread" in text

  fill = _table_rows(synthetic_results / "fill_cup" / "summary.md")
  assert fill["gt"][5].startswith("n/a") and "AUC is 0" in fill["gt"][5]
  assert fill["roma"][5].startswith("n/a") and fill["roma"][6:] == ["never", "2/3"]

  overall = _table_rows(synthetic_results / "summary.md")
  assert set(overall) == {(t, a) for t, a in _SYNTHETIC}
  assert overall[("toast_bread", "roma")][6] == "66.7%"
  # --tasks rewrites only those task folders, but the overall table keeps every task;
  # a task without runs is an error naming the ones found.
  os.remove(synthetic_results / "summary.md")
  os.remove(synthetic_results / "toast_bread" / "summary.md")
  _run_aggregate(results_dir=str(synthetic_results), tasks=["fill_cup"])
  assert set(_table_rows(synthetic_results / "summary.md")) == {(t, a) for t, a in _SYNTHETIC}
  assert (synthetic_results / "fill_cup" / "summary.md").exists()
  assert not (synthetic_results / "toast_bread" / "summary.md").exists()
  from absl import app
  with pytest.raises(app.UsageError, match="fill_cup, toast_bread"):
    _run_aggregate(results_dir=str(synthetic_results), tasks=["make_salad"])


def _headline(path):
  """{(task, agent): cells} of the first table (the headline) in a top-level summary.md."""
  text = open(path).read()
  table = text[text.index("| task |"):].split("\n\n")[0].splitlines()
  assert table[1].startswith("|---")
  return {tuple(c.strip() for c in line.strip("|").split("|")[:2]):
          [c.strip() for c in line.strip("|").split("|")] for line in table[2:]}


def test_aggregate_headline_table(synthetic_results):
  _run_aggregate(results_dir=str(synthetic_results))
  text = (synthetic_results / "summary.md").read_text()
  assert ("| task | agent | seeds | final success (mean ± SE) | % of gt AUC [95% CI] "
          "| steps to 90% (mean curve) |") in text
  assert "percentile bootstrap over seeds" in text and "## All statistics" in text
  rows = _headline(synthetic_results / "summary.md")
  assert list(rows) == [("fill_cup", "gt"), ("fill_cup", "roma"), ("toast_bread", "gt"),
                        ("toast_bread", "roma"), ("toast_bread", "rodqn")]
  assert rows[("toast_bread", "gt")][2:] == ["3", "100.0% ± 0.0", "100.0%", "200"]
  # The other agents: the full table's cells, and an interval around the share.
  full = _table_rows(synthetic_results / "summary.md")
  for agent, share, steps in (("roma", 66.7, "400"), ("rodqn", 50.0, "never")):
    row = rows[("toast_bread", agent)]
    assert row[2:4] == full[("toast_bread", agent)][2:4] and row[5] == steps
    pct, interval = row[4].split(" ", 1)
    lo, hi = (float(x) for x in interval.strip("[]").split(", "))
    assert pct == f"{share}%" and lo < share < hi, row
  # gt never succeeds on fill_cup: no share to give.
  assert rows[("fill_cup", "roma")][4] == "n/a" and rows[("fill_cup", "gt")][4] == "n/a"


def test_aggregate_takes_the_reference_from_another_dir(synthetic_results, tmp_path):
  # A tuning sweep with roma only: % of gt AUC needs --reference_dir.
  tuning = tmp_path / "tuning"
  steps, curves = _SYNTHETIC[("toast_bread", "roma")]
  for seed, curve in enumerate(curves):
    _write_seed(str(tuning / "toast_bread" / "roma" / f"seed_{seed}.csv"), steps, curve)
  _run_aggregate(results_dir=str(tuning))
  assert _table_rows(tuning / "toast_bread" / "summary.md")["roma"][5] == "n/a (no gt runs)"
  _run_aggregate(results_dir=str(tuning), reference_dir=str(synthetic_results))
  rows = _table_rows(tuning / "toast_bread" / "summary.md")
  assert list(rows) == ["roma"] and rows["roma"][5] == "66.7%"  # as in the same dir
  text = (tuning / "toast_bread" / "summary.md").read_text()
  assert f"{synthetic_results}/toast_bread/gt/` (3 seeds)" in text
  assert f"--reference_dir={synthetic_results}" in text
  assert _table_rows(tuning / "summary.md")[("toast_bread", "roma")][6] == "66.7%"
  from absl import app
  with pytest.raises(app.UsageError, match="is not a directory"):
    _run_aggregate(results_dir=str(tuning), reference_dir=str(tmp_path / "nowhere"))


def test_aggregate_reads_agents_from_other_folders(synthetic_results, tmp_path):
  # gt, roma and rodqn from three sweeps, written to a fourth folder without runs.
  sweeps = {a: tmp_path / f"sweep_{a}" for a in ("gt", "roma", "rodqn")}
  for agent, folder in sweeps.items():
    shutil.copytree(synthetic_results / "toast_bread" / agent, folder / "toast_bread" / agent)
  # roma's sweep has a gt of its own that never succeeds: --agent_dirs=gt=... wins.
  for seed in range(3):
    _write_seed(str(sweeps["roma"] / "toast_bread" / "gt" / f"seed_{seed}.csv"), _STEPS,
                [0] * 5)
  out = tmp_path / "compare"
  pairs = [f"{a}={f}" for a, f in sweeps.items()]
  _run_aggregate(results_dir=str(out), agent_dirs=pairs)
  rows = _table_rows(out / "toast_bread" / "summary.md")
  assert list(rows) == ["gt", "roma", "rodqn"]
  assert rows["gt"][4:] == ["0.750", "100.0%", "200", "3/3"]
  assert rows["roma"][4:] == ["0.500", "66.7%", "400", "3/3"]  # as from one folder
  assert rows["rodqn"][4:] == ["0.250", "50.0%", "never", "0/3"]
  text = (out / "toast_bread" / "summary.md").read_text()
  assert f"roma `{sweeps['roma']}/toast_bread/roma/`" in text
  assert f"--agent_dirs={','.join(pairs)}" in text
  assert set(_table_rows(out / "summary.md")) == {("toast_bread", a) for a in sweeps}
  assert not (out / "fill_cup").exists()  # no agent has fill_cup runs in its folder
  # A roma from elsewhere, always successful (AUC 400 against gt's 300), replaces the
  # folder's own roma beside the folder's own gt.
  for seed in range(3):
    _write_seed(str(tmp_path / "always" / "toast_bread" / "roma" / f"seed_{seed}.csv"),
                _STEPS, [1] * 5)
  _run_aggregate(results_dir=str(synthetic_results),
                 agent_dirs=[f"roma={tmp_path / 'always'}"])
  rows = _table_rows(synthetic_results / "toast_bread" / "summary.md")
  assert rows["gt"][5] == "100.0%" and rows["roma"][4:6] == ["1.000", "133.3%"]
  assert "fill_cup" in {t for t, _ in _table_rows(synthetic_results / "summary.md")}
  from absl import app
  for bad, message in [(["roma"], "is not agent=folder"),
                       ([f"roma={sweeps['roma']}", f"roma={sweeps['gt']}"], "roma twice"),
                       ([f"roma={tmp_path / 'nowhere'}"], "is not a directory")]:
    with pytest.raises(app.UsageError, match=message):
      _run_aggregate(results_dir=str(out), agent_dirs=bad)
  with pytest.raises(app.UsageError, match="give one"):
    _run_aggregate(results_dir=str(out), agent_dirs=[f"gt={sweeps['gt']}"],
                   reference_dir=str(synthetic_results))


def test_aggregate_plots_curves(synthetic_results):
  pytest.importorskip("matplotlib")
  _run_aggregate(results_dir=str(synthetic_results), tasks=["toast_bread"])
  png = synthetic_results / "toast_bread" / "curves.png"
  assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
  assert "curves.png" in (synthetic_results / "toast_bread" / "summary.md").read_text()


def test_aggregate_without_matplotlib(synthetic_results, monkeypatch, capsys):
  import builtins
  real_import = builtins.__import__

  def no_matplotlib(name, *args, **kwargs):
    if name.startswith("matplotlib"):
      raise ImportError("no matplotlib here")
    return real_import(name, *args, **kwargs)

  monkeypatch.setattr(builtins, "__import__", no_matplotlib)
  _run_aggregate(results_dir=str(synthetic_results), tasks=["toast_bread"])
  assert "matplotlib is not installed" in capsys.readouterr().out
  assert (synthetic_results / "toast_bread" / "summary.md").exists()
  assert not (synthetic_results / "toast_bread" / "curves.png").exists()


def test_aggregate_draws_the_other_folders_reference(synthetic_results, tmp_path,
                                                     monkeypatch):
  # With --reference_dir, a tuning folder's plot shows gt's curve beside its own agents.
  pytest.importorskip("matplotlib")
  import matplotlib.axes
  tuning = tmp_path / "tuning"
  steps, curves = _SYNTHETIC[("toast_bread", "roma")]
  for seed, curve in enumerate(curves):
    _write_seed(str(tuning / "toast_bread" / "roma" / f"seed_{seed}.csv"), steps, curve)
  labels = []
  real_plot = matplotlib.axes.Axes.plot

  def spy(self, *args, **kwargs):
    labels.append(kwargs.get("label"))
    return real_plot(self, *args, **kwargs)

  monkeypatch.setattr(matplotlib.axes.Axes, "plot", spy)
  _run_aggregate(results_dir=str(tuning))
  assert not any(l and l.startswith("gt") for l in labels)
  labels.clear()
  _run_aggregate(results_dir=str(tuning), reference_dir=str(synthetic_results))
  # The folder is named in summary.md; a path in the legend would crowd out the panels.
  assert "gt from --reference_dir (3 seeds)" in labels
  assert "roma (3 seeds)" in labels
  from launch import aggregate
  ref = aggregate.reference_curve(str(synthetic_results), "toast_bread", "gt", 0.9)
  gt_steps, gt_curves = _SYNTHETIC[("toast_bread", "gt")]
  np.testing.assert_allclose(ref.mean, np.mean(gt_curves, axis=0))
  assert ref.pct_ref == pytest.approx(100.0)
  assert aggregate.reference_curve(str(tuning), "toast_bread", "gt", 0.9) is None


def test_aggregate_pairs_roma_with_rodqn_by_seed(synthetic_results):
  """The summary's paired section: per seed, roma's and rodqn's areas up to 200 steps (the
  last point all three share) as % of gt's on that seed. By hand, seed 0: gt 0.45, roma
  0.225 (50.0%), rodqn 0.2 (44.4%); seed 1: 0.5, 0.275 (55.0%), 0.3 (60.0%); seed 2: 0.55,
  45.5%, 45.5%.
  fill_cup has no rodqn and is left out."""
  _run_aggregate(results_dir=str(synthetic_results))
  text = (synthetic_results / "summary.md").read_text()
  section = text[text.index("## roma against rodqn, paired by seed"):]
  rows = [[c.strip() for c in line.strip("|").split("|")] for line in section.splitlines()
          if line.startswith("| ") and not line.startswith("| task")]
  diffs = [100 * (0.225 - 0.2) / 0.45, 100 * (0.275 - 0.3) / 0.5, 0.0]
  sd = np.std(diffs, ddof=1)
  assert rows == [["toast_bread", "0,1,2", "200", f"{np.mean([50, 55, 50 / 1.1]):.1f}%",
                   f"{np.mean([40 / 0.9, 60, 50 / 1.1]):.1f}%", f"{np.mean(diffs):+.1f}",
                   f"{sd:.1f}", f"{sd / np.sqrt(3):.1f}", "1/3"]]
  from absl import app
  with pytest.raises(app.UsageError, match="not A:B"):
    _run_aggregate(results_dir=str(synthetic_results), paired=["roma"])


def _write_seed_curve(folder, seed, success):
  os.makedirs(folder, exist_ok=True)
  with open(os.path.join(folder, f"seed_{seed}.csv"), "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(["env_steps", "success_rate", "return"])
    for step, rate in zip((0, 100, 200), success):
      writer.writerow([step, rate, 0.0])


def _paired_fixture(tmp_path):
  gt, a, b = (str(tmp_path / name) for name in ("gt", "roma", "rodqn"))
  for seed in (0, 1):
    _write_seed_curve(gt, seed, (0.0, 1.0, 1.0))                        # area 0.75
  _write_seed_curve(a, 0, (0.0, 0.5, 1.0))                            # 0.5: 66.7% of gt
  _write_seed_curve(b, 0, (0.0, 0.0, 1.0))                            # 0.25: 33.3%
  _write_seed_curve(a, 1, (0.0, 0.0, 1.0))
  _write_seed_curve(b, 1, (0.0, 0.5, 1.0))
  return gt, a, b


def test_paired_shares_per_seed(tmp_path):
  """roma_jax.analysis.paired (notebook.md sec. 105): per-seed shares of the reference's
  area and their paired differences, on curves with known areas."""
  from roma_jax.analysis import paired
  gt, a, b = _paired_fixture(tmp_path)
  rows = paired.paired_shares([(gt, a, b)], [0, 1], 200)
  assert [(r.seed, round(r.share_a, 1), round(r.share_b, 1), round(r.difference, 1))
          for r in rows] == [(0, 66.7, 33.3, 33.3), (1, 33.3, 66.7, -33.3)]
  s = paired.summarize_differences([r.difference for r in rows])
  assert s["pairs"] == 2 and s["a_ahead"] == 1 and abs(s["mean"]) < 1e-9
  np.testing.assert_allclose((s["sd"], s["se"]), (47.14, 33.33), atol=0.01)
  with pytest.raises(ValueError, match="seed 2 is not in"):
    paired.paired_shares([(gt, a, b)], [0, 2], 200)
  with pytest.raises(ValueError, match="evaluations only to 200"):
    paired.paired_shares([(gt, a, b)], [0], 300)


def test_paired_seeds_script_differences_per_seed(tmp_path):
  """docs/notebook/scripts/paired_seeds.py prints the same as a table."""
  import subprocess
  import sys
  root = os.path.join(os.path.dirname(__file__), os.pardir)
  script = [sys.executable, "-m", "docs.notebook.scripts.paired_seeds"]
  gt, a, b = _paired_fixture(tmp_path)
  out = subprocess.run(script + ["200", "0,1", gt, a, b], capture_output=True, cwd=root,
                       text=True, check=True).stdout
  assert "| 0 | 66.7% | 33.3% | +33.3 |" in out
  assert "| 1 | 33.3% | 66.7% | -33.3 |" in out
  assert "A: roma, B: rodqn" in out
  assert "over 2 seed pairs: mean +0.0 points, sd 47.1, se 33.3, A ahead on 1 of 2" in out
  missing = subprocess.run(script + ["200", "0,2", gt, a, b], capture_output=True, cwd=root,
                           text=True)
  assert missing.returncode != 0 and "seed 2 is not in" in missing.stderr
