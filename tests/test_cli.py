"""launch.train as a user meets it: one-line usage errors, the default logdir, progress
lines, the end summary, time-interval checkpoints and no start-up noise.

Every bad input runs the real CLI (python -m launch.train, in a subprocess started in an
empty folder) and must exit non-zero with exactly one line on stderr, no --help dump, no
traceback, and leave no run folder behind.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from launch import runner
from roma_jax import config as config_lib

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(
    [_ROOT] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
# A tiny gt run on an easy task: 2 envs x 16 steps = 32 samples per collection, the
# update at every slot (slot_buckets=1: one compile of it instead of four).
_TINY = ["--task=make_coffee_nt", "--agent=gt", "--setting=paper", "--set=num_envs=2",
         "--set=collect_steps=16", "--set=updates_per_collect=4", "--set=batch_size=8",
         "--set=replay_capacity=256", "--set=eval_every=32", "--set=eval_frames=32",
         "--set=slot_buckets=1"]


def _train(cwd, *args, timeout=120):
  return subprocess.run([sys.executable, "-m", "launch.train", *args], capture_output=True,
                        text=True, timeout=timeout, cwd=cwd, env=_ENV)


def _tree(root):
  return sorted(os.path.relpath(os.path.join(d, f), root)
                for d, _, files in os.walk(root) for f in files + ["."]) if root else []


@pytest.fixture
def fake_run(tmp_path):
  """A run folder (config.json + a checkpoint file) of a tiny gt run."""
  run = tmp_path / "old_run"
  run.mkdir()
  config = config_lib.make_config("paper", task="make_coffee_nt", agent="gt")
  import dataclasses
  (run / "config.json").write_text(json.dumps(dict(config=dataclasses.asdict(config),
                                                   seeds=[0])))
  (run / "checkpoint.msgpack").write_bytes(b"")
  return str(run)


_BAD = [
    (["--logdir=/proc/x"], "--logdir=/proc/x: cannot create folders under /proc"),
    (["--logdir={file}/sub"], "is a file, not a folder"),
    (["--logdir={file}"], "exists and is not a folder"),
    (["--seed=-1"], "--seed must be >= 0, got -1"),
    (["--seed=4294967296"], "must be <= 4294967295"),
    (["--seed=abc"], "flag --seed=abc"),
    (["--set=gamma=2"], "gamma must be in (0, 1], got 2.0"),
    (["--set=gamma=0"], "gamma must be in (0, 1], got 0.0"),
    (["--task=boil_water"], "--task='boil_water' is not one of: make_coffee"),
    (["--agent=dqn"], "--agent='dqn' is not one of: roma, rodqn, gt"),
    (["--preset=huge"], "--preset='huge' is not one of: cpu, paper"),
    (["--setting=tuned"], "--setting='tuned' is not one of: paper, shared, shared_1000, "
                          "shared_2000, quick"),
    (["--set=gama=0.9"], "TrainConfig has no field 'gama'; valid: task, agent"),
    (["--set=n_step=two"], "--set n_step=two: expected an integer"),
    (["--set=learning_rate=fast"], "--set learning_rate=fast: expected a number"),
    (["--set=learning_rate=nan"], "expected a finite number"),
    (["--set=clip_bootstrap=maybe"], "expected true or false"),
    (["--set=gamma"], "--set 'gamma': expected key=value"),
    (["--set=gamma=0.9", "--set=gamma=0.8"], "--set gamma=... is given twice"),
    (["--set=task=fill_cup"], "--set task=...: use --task instead"),
    (["--set=total_steps=5"], "use --total_steps instead"),
    (["--set=eval_every=33"], "eval_every=33 must be a multiple of num_envs x collect_steps"),
    (["--set=batch_size=0"], "batch_size must be positive, got 0"),
    (["--set=epsilon_end=2"], "epsilon_end must be in [0, 1], got 2.0"),
    (["--set=replay_capacity=10"], "replay_capacity=10 < samples per collection"),
    (["--agent=gt", "--set=curiosity_scale=0.1"], "git checkout retired-switches"),
    (["--num_seeds=0"], "--num_seeds must be >= 1, got 0"),
    (["--total_steps=0"], "--total_steps must be >= 1, got 0"),
    (["--checkpoint_every=0"], "--checkpoint_every must be >= 1 samples, got 0"),
    (["--checkpoint_every_min=-1"], "--checkpoint_every_min must be >= 0"),
    (["--keep_checkpoints_from=-5"], "--keep_checkpoints_from must be >= 0"),
    (["--bogus"], "Unknown command line flag 'bogus'"),
    (["train"], "unexpected arguments ['train']"),
    (["--resume"], "--resume needs --logdir=DIR"),
    (["--resume", "--logdir=nowhere"], "--resume: nowhere holds no run (no config.json)"),
    (["--resume", "--logdir={run}", "--task=fill_cup", "--set=gamma=0.9"],
     "flags differ from the run in {run} (gamma: the run has 0.99, the flags say 0.9; "
     "task: the run has 'make_coffee_nt', the flags say 'fill_cup')"),
    (["--resume", "--logdir={run}", "--seed=3"], "--seed=3 differs from the run"),
    (["--resume", "--logdir={run}", "--total_steps=1000"], "is shorter than the run's"),
    (["--logdir={run}", "--task=make_coffee_nt", "--agent=gt", "--setting=paper"],
     "already holds a run; pass --resume"),
]


@pytest.mark.parametrize("args, message", _BAD, ids=[" ".join(a) for a, _ in _BAD])
def test_bad_input_is_one_line_and_leaves_no_run_folder(args, message, tmp_path, fake_run):
  file = tmp_path / "a_file"
  file.write_text("x")
  work = tmp_path / "work"
  work.mkdir()
  fill = lambda text: text.format(file=file, run=fake_run)
  before = _tree(str(tmp_path))
  out = _train(str(work), *map(fill, args))
  assert out.returncode == 2, (out.returncode, out.stdout[-500:], out.stderr[-2000:])
  lines = out.stderr.strip().splitlines()
  assert len(lines) == 1, out.stderr
  assert lines[0].startswith("launch.train: error: ")
  assert fill(message) in lines[0], lines[0]
  assert "Traceback" not in out.stdout + out.stderr and "--helpfull" not in out.stderr
  assert _tree(str(tmp_path)) == before  # nothing created, nothing half-written


def test_resume_before_the_first_checkpoint_says_so(tmp_path, fake_run):
  os.remove(os.path.join(fake_run, "checkpoint.msgpack"))
  before = _tree(str(tmp_path))
  out = _train(str(tmp_path), "--resume", f"--logdir={fake_run}")
  assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
  assert "stopped before its first one; start it again without --resume" in out.stderr
  assert _tree(str(tmp_path)) == before


def test_set_help_lists_every_field(tmp_path):
  out = _train(str(tmp_path), "--set=help")
  assert out.returncode == 0 and not os.listdir(tmp_path)
  for name in config_lib.FIELD_NAMES:
    assert re.search(rf"^  {name} +\(", out.stdout, re.M), name


def test_total_steps_is_rounded_to_whole_collections_with_a_note(capsys):
  from absl import flags
  from absl.testing import flagsaver
  from launch import train as launcher
  flags.FLAGS.unparse_flags()
  flags.FLAGS(["launch.train"])
  with flagsaver.flagsaver(total_steps=12345):
    config = launcher.config_from_flags()
  assert config.total_steps == 15_000
  assert "total_steps 12,345 rounded up to 15,000" in capsys.readouterr().out


def test_progress_line_has_rates_success_and_a_non_negative_eta():
  config = config_lib.make_config("quick", agent="gt")
  metrics = {"loss": [0.02], "epsilon": [0.99]}
  line = runner.progress_line(10_000, config, 1, now=130.0, t0=0.0, start_steps=0,
                              rate_from=(40.0, 5_000), wall_s=130.0,
                              last_success=(10_000, 0.364), metrics=metrics)
  assert line == ("[   10,000/15,000  67%] 56 samples/s 22.2 updates/s | eval success "
                  "36.4% at 10,000 | loss 0.0200 eps 0.99 | elapsed 2:10 ETA 1:30")
  done = runner.progress_line(15_000, config, 1, now=300.0, t0=0.0, start_steps=0,
                              rate_from=(40.0, 5_000), wall_s=300.0,
                              last_success=None, metrics=metrics)
  assert done.endswith("ETA 0:00") and "eval success n/a" in done


@pytest.mark.long_running
def test_plain_run_reports_where_it_is_and_where_its_files_are(tmp_path):
  """A tiny run with the default logdir: no start-up warnings, a progress line per
  evaluation, the files named at the end, a checkpoint at every train step from the
  time interval (snapshots kept from 0), and a unique logdir per run."""
  env_var = {k: v for k, v in _ENV.items() if k != "JAX_PLATFORMS"}
  out = subprocess.run([sys.executable, "-m", "launch.train", *_TINY, "--total_steps=64",
                        "--checkpoint_every=1000000", "--checkpoint_every_min=1e-9",
                        "--keep_checkpoints_from=0"], capture_output=True, text=True,
                       timeout=600, cwd=str(tmp_path), env=env_var)
  assert out.returncode == 0, out.stderr[-3000:]
  assert out.stderr.strip() == "", out.stderr  # no libtpu / TPU message
  (run,) = os.listdir(tmp_path / "runs")
  assert re.fullmatch(r"make_coffee_nt_gt_paper_s0_\d{8}-\d{6}", run), run
  logdir = os.path.join("runs", run)
  lines = out.stdout.splitlines()
  assert f"logdir {logdir}" in lines[0]
  progress = [ln for ln in lines if ln.startswith("[")]
  assert len(progress) == 2, out.stdout  # evaluations at 32 and 64 samples
  assert re.match(r"\[ +64/64 100%\] [\d,]+ samples/s [\d.,]+ updates/s \| eval success "
                  r" *[\d.]+% at 64 \| loss [\d.]+ eps [\d.]+ \| elapsed \d+:\d\d ETA 0:00$",
                  progress[-1]), progress[-1]
  assert f"curve:      {logdir}/metrics.csv" in out.stdout
  assert f"config:     {logdir}/config.json" in out.stdout
  assert f"checkpoint: {logdir}/checkpoint.msgpack" in out.stdout
  snapshots = sorted(os.listdir(tmp_path / logdir / "snapshots"))
  assert snapshots == ["checkpoint_32.msgpack", "checkpoint_64.msgpack"]
  # The wall clock is in the checkpoint, for a resume to continue it.
  from roma_jax import checkpoint
  meta = checkpoint.read_meta(str(tmp_path / logdir / "checkpoint.msgpack"))
  assert meta["env_steps"] == 64 and meta["wall_s"] > 0
