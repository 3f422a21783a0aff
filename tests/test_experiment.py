"""launch.experiment: a tiny sweep, skip on rerun, config conflicts, resume, bad flags.

The sweep runs as a subprocess (python -m launch.experiment): its flags (--tasks,
--results_dir, --seed, ...) share absl's global registry with launch.aggregate and
launch.train, which other tests import, so it is not imported here.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import subprocess
import sys

import pytest

from launch.runner import CSV_COLUMNS
from roma_jax import config as config_lib
from roma_jax import train

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# tests/test_train.py's tiny launcher config, gt (the quickest agent to compile), with
# slot_buckets=1 (one compile of the update instead of four; the widths are compute only).
TINY = train.TrainConfig(task="make_coffee_nt", agent="gt", num_envs=2, collect_steps=16,
                         updates_per_collect=4, batch_size=8, replay_capacity=256,
                         eval_every=32, eval_frames=32, total_steps=64, slot_buckets=1)
_SET = [f"--set={k}={getattr(TINY, k)}" for k in (
    "num_envs", "collect_steps", "updates_per_collect", "batch_size", "replay_capacity",
    "eval_every", "eval_frames", "slot_buckets")]


def _experiment(root, *args, total_steps=64, sets=_SET, timeout=300):
  cmd = [sys.executable, "-m", "launch.experiment", "--tasks=make_coffee_nt", "--agents=gt",
         "--setting=paper", "--num_seeds=2", f"--total_steps={total_steps}",
         "--checkpoint_every=32",
         f"--results_dir={root}/results", f"--runs_dir={root}/runs", *sets, *args]
  return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=_ROOT)


def _snapshot(root):
  """{path: (mtime_ns, bytes)} of every file under root."""
  out = {}
  for folder, _, files in os.walk(root):
    for name in files:
      path = os.path.join(folder, name)
      out[path] = (os.stat(path).st_mtime_ns, open(path, "rb").read())
  return out


def _rows(path):
  with open(path, newline="") as f:
    return list(csv.DictReader(f))


def _on_the_sweep_worker(test):
  """The sweep's tests keep to one xdist worker, so it builds the sweep once, and start
  early (long_running)."""
  return pytest.mark.xdist_group("sweep")(pytest.mark.long_running(test))


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
  """One finished sweep, compiled once; tests that change it work on a copy."""
  root = tmp_path_factory.mktemp("experiment")
  out = _experiment(root)
  assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
  return root, out.stdout


def _results(root, seed):
  base = os.path.join(root, "results", "make_coffee_nt", "gt", f"seed_{seed}")
  return base + ".csv", base + ".json"


@_on_the_sweep_worker
def test_sweep_writes_per_seed_results(sweep):
  root, stdout = sweep
  assert "=== run 1/1: make_coffee_nt / gt, seeds 0-1 (run)" in stdout
  run_dir = os.path.join(root, "runs", "make_coffee_nt", "gt", "seeds_0-1")
  raw = _rows(os.path.join(run_dir, "metrics.csv"))
  for seed in (0, 1):
    csv_path, json_path = _results(root, seed)
    rows = _rows(csv_path)
    assert tuple(rows[0]) == CSV_COLUMNS
    assert [int(r["env_steps"]) for r in rows] == [0, 32, 64]
    assert {r["seed"] for r in rows} == {str(seed)}
    assert rows == [r for r in raw if r["seed"] == str(seed)]  # the run's own numbers
    info = json.load(open(json_path))
    assert info["config"] == json.loads(json.dumps(dataclasses.asdict(TINY)))
    assert info["seed"] == seed and info["seeds_trained_together"] == [0, 1]
    assert info["final"]["env_steps"] == 64 and info["wall_time_s"] > 0
    assert f"--seed={seed} --num_seeds=1" in info["command"]
    assert "--set=eval_frames=32" in info["command"] and "--agents=gt" in info["command"]
    assert "--setting=paper" in info["command"]  # the --set values are over the defaults
    assert {"processor", "platform", "cpu_count", "jax", "devices"} <= set(info["machine"])
  assert not [p for p in os.listdir(os.path.dirname(csv_path)) if p.endswith(".tmp")]


@_on_the_sweep_worker
def test_rerun_skips_everything(sweep):
  root, _ = sweep
  before = _snapshot(root)
  out = _experiment(root)
  assert out.returncode == 0, out.stderr[-3000:]
  assert "0 run(s) to do, 1 skipped" in out.stdout and "skipped" in out.stdout
  assert "training gt" not in out.stdout
  assert _snapshot(root) == before  # nothing rewritten, not even touched


@_on_the_sweep_worker
def test_other_config_stops_and_leaves_files(sweep):
  root, _ = sweep
  before = _snapshot(root)
  out = _experiment(root, "--set=gamma=0.9")
  assert out.returncode != 0
  assert "seed_0.json holds a run with a different config" in out.stderr
  assert "gamma: saved 0.99, requested 0.9" in out.stderr and "nothing was run" in out.stderr
  # A shorter run than the one on disk is refused too (it would not be a prefix).
  out = _experiment(root, total_steps=32)
  assert out.returncode != 0 and "total_steps: saved 64, requested 32" in out.stderr
  assert _snapshot(root) == before


@_on_the_sweep_worker
def test_a_seed_json_that_used_a_retired_switch_stops_naming_the_tag(sweep, tmp_path):
  root = tmp_path / "copy"
  shutil.copytree(sweep[0], root)
  json_path = _results(root, 0)[1]
  info = json.load(open(json_path))
  info["config"]["object_norm"] = "layer_norm"
  json.dump(info, open(json_path, "w"))
  before = _snapshot(root)
  out = _experiment(root)
  assert out.returncode != 0
  assert ("object_norm='layer_norm' is a retired switch (removed from TrainConfig); to run "
          "this config, `git checkout retired-switches`") in out.stderr
  assert _snapshot(root) == before


@_on_the_sweep_worker
def test_interrupted_split_resumes_only_missing_seed(sweep, tmp_path):
  """A sweep stopped after writing seed 0's files but before seed 1's json."""
  root = tmp_path / "copy"
  shutil.copytree(sweep[0], root)
  csv1, json1 = _results(root, 1)
  expected = _rows(csv1)
  os.remove(json1)
  seed0 = {p: v for p, v in _snapshot(root).items() if "seed_0" in p}
  dry = _experiment(root, "--dry_run")
  assert dry.returncode == 0 and "resume" in dry.stdout and "seed 0 finished" in dry.stdout
  assert not os.path.exists(json1)  # a dry run changes nothing
  out = _experiment(root)
  assert out.returncode == 0, out.stderr[-3000:]
  assert "resumed from" in out.stdout
  assert _rows(csv1) == expected and json.load(open(json1))["resumed"] is True
  assert {p: v for p, v in _snapshot(root).items() if "seed_0" in p} == seed0


@_on_the_sweep_worker
def test_unfinished_run_resumes_from_checkpoint(sweep, tmp_path):
  """More --total_steps: the finished 64-step run continues from its checkpoint."""
  root = tmp_path / "copy"
  shutil.copytree(sweep[0], root)
  before = _rows(_results(root, 0)[0])
  # As if the run predated TrainConfig.n_step: a field added since counts as its default,
  # both in the seed files and in the run dir's checkpoint config; and as if it predated
  # tag retired-switches: the retired switches at their old defaults drop out.
  saved = [os.path.join(root, "runs", "make_coffee_nt", "gt", "seeds_0-1", "config.json"),
           *(_results(root, seed)[1] for seed in (0, 1))]
  for path in saved:
    info = json.load(open(path))
    del info["config"]["n_step"]
    info["config"].update(config_lib.RETIRED_DEFAULTS)
    json.dump(info, open(path, "w"))
  out = _experiment(root, total_steps=96)
  assert out.returncode == 0, out.stderr[-3000:]
  assert "resumed from" in out.stdout and "at 64 env steps" in out.stdout
  for seed in (0, 1):
    csv_path, json_path = _results(root, seed)
    rows = _rows(csv_path)
    assert [int(r["env_steps"]) for r in rows] == [0, 32, 64, 96]
    assert json.load(open(json_path))["config"]["total_steps"] == 96
  drop_wall = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]
  assert drop_wall(_rows(_results(root, 0)[0])[:3]) == drop_wall(before)


@pytest.mark.parametrize("args, messages", [
    (["--tasks=make_coffee_nt,boil_water"], ["--tasks", "boil_water", "toast_bread"]),
    (["--agents=gt,dqn"], ["--agents", "dqn", "roma, rodqn, gt"]),
    (["--set=learning_rat=1e-4"], ["learning_rat", "valid", "learning_rate"]),
    (["--set=total_steps=5"], ["--total_steps"]),
    (["--set=model_negatives=two"], ["model_negatives=two", "integer"]),
    (["--set=num_envs=4"], ["num_envs", "given twice"]),
    (["--num_seeds=0"], ["--num_seeds"]),
    (["--keep_checkpoints_from=-5"], ["--keep_checkpoints_from", "got -5"]),
    (["--seed=-1"], ["--seed must be >= 0, got -1"]),
    (["--set=gamma=2"], ["gamma must be in (0, 1], got 2.0"]),
    (["--total_steps=48"], ["--total_steps=48 is not a multiple of the 32 samples"]),
    (["--setting=tuned"], ["--setting='tuned'", "shared_2000, quick"]),
    (["--bogus"], ["Unknown command line flag 'bogus'"]),
    (["--runs_dir=/proc/x"], ["--runs_dir=/proc/x: cannot create folders under /proc"]),
])
def test_bad_flags_exit_nonzero_before_running(args, messages, tmp_path):
  out = _experiment(tmp_path, *args, timeout=120)
  assert out.returncode != 0
  for message in messages:
    assert message in out.stdout + out.stderr
  assert len(out.stderr.strip().splitlines()) == 1, out.stderr  # no --help, no traceback
  assert not os.path.exists(tmp_path / "runs") and not os.path.exists(tmp_path / "results")


def test_invalid_config_exits_nonzero(tmp_path):
  # TrainConfig.validate() runs for every (task, agent) before anything starts.
  out = _experiment(tmp_path, sets=["--set=eval_every=33"], timeout=120)
  assert out.returncode != 0 and "make_coffee_nt/gt: eval_every=33" in out.stderr
  assert not os.path.exists(tmp_path / "runs") and not os.path.exists(tmp_path / "results")


_GT_1000 = "results/shared_1000"


def _plan_committed(tmp_path, *args):
  """A dry run (it reads, never writes) over the committed 1000-update gt results."""
  cmd = [sys.executable, "-m", "launch.experiment", "--agents=gt", "--num_seeds=3",
         f"--results_dir={_GT_1000}", f"--runs_dir={tmp_path}/runs", "--dry_run", *args]
  return subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=_ROOT)


def test_setting_flag_finds_the_committed_runs_and_set_overrides_it(tmp_path):
  # --setting=shared_1000 builds the configs those runs had: all 3 tasks are finished.
  out = _plan_committed(tmp_path, "--setting=shared_1000")
  assert out.returncode == 0, out.stderr[-3000:]
  assert "0 run(s) to do, 3 skipped" in out.stdout
  # --set applies over the setting, so these are other runs than the ones on disk.
  out = _plan_committed(tmp_path, "--setting=shared_1000", "--set=updates_per_collect=500",
                        "--tasks=fill_cup")
  assert out.returncode != 0 and "updates_per_collect: saved 1000, requested 500" in out.stderr
  # With the paper's setting (the defaults), many fields differ from the runs.
  out = _plan_committed(tmp_path, "--tasks=fill_cup", "--setting=paper")
  assert out.returncode != 0 and "n_step: saved 5, requested 1" in out.stderr
  # Without --setting: shared_2000, whose 2000 updates are not these runs' 1000.
  out = _plan_committed(tmp_path, "--tasks=fill_cup")
  assert out.returncode != 0 and "updates_per_collect: saved 1000, requested 2000" in out.stderr
  out = _plan_committed(tmp_path, "--setting=tuned")
  assert out.returncode != 0 and "--setting='tuned'" in out.stderr
  assert "paper, shared, shared_1000, shared_2000, quick" in out.stderr
  assert len(out.stderr.strip().splitlines()) == 1  # one line, no --help dump
  assert not os.path.exists(tmp_path / "runs")
