"""launch.bench's flag handling and output folder (the suites themselves are timed runs,
not tests).

Each check runs in a subprocess: launch.bench and launch.train define flags of the same
names (--task, --preset, ...), so they cannot be imported into one test process.
"""
import hashlib
import json
import os
import subprocess
import sys

import pytest

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _python(*args, timeout=120, cwd=_ROOT):
  env = dict(os.environ, PYTHONPATH=os.pathsep.join(
      [_ROOT] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])))
  return subprocess.run([sys.executable, *args], capture_output=True, text=True,
                        timeout=timeout, cwd=cwd, env=env)


def _tree_digest(folder):
  """{relative path: sha256} of every file under `folder`."""
  out = {}
  for root, _, files in os.walk(folder):
    for name in files:
      path = os.path.join(root, name)
      with open(path, "rb") as f:
        out[os.path.relpath(path, folder)] = hashlib.sha256(f.read()).hexdigest()
  return out


def test_registry_and_setting_flag():
  """Every suite is registered once, --setting offers exactly the named settings, and the
  old entry point launch.benchmark dispatches to the same suites."""
  check = ("from launch.bench import __main__ as bench, common, updates; "
           "from launch import benchmark; from roma_jax import settings; "
           "assert sorted(bench.SUITES) == sorted(common.SUITE_NAMES); "
           "assert 'updates' in bench.SUITES and benchmark.SUITES is bench.SUITES; "
           "assert benchmark.main is bench.main; "
           "assert tuple(common.FLAGS['setting'].parser.enum_values) == "
           "settings.SETTING_NAMES, common.FLAGS['setting'].parser.enum_values; "
           "assert updates.parse_updates_per_collect(['2000', '1000', '500']) == "
           "[2000, 1000, 500]; print('ok')")
  result = _python("-c", check)
  assert result.returncode == 0, result.stderr
  assert result.stdout.strip() == "ok"


@pytest.mark.parametrize("flag, message", [
    ("--updates_per_collect=1000", "needs at least two distinct values >= 1, got"),
    ("--updates_per_collect=1000,1000", "needs at least two distinct values >= 1, got"),
    ("--updates_per_collect=0,1000", "needs at least two distinct values >= 1, got"),
    ("--updates_per_collect=1000,two", "must be integers"),
    ("--setting=tuned", "<paper|shared|shared_1000|shared_2000|quick>"),
])
def test_bad_updates_suite_flags_named_before_any_work(flag, message):
  result = _python("-m", "launch.bench", "--suite=updates", "--task=cook_potato", flag)
  assert result.returncode != 0
  assert message in result.stderr, result.stderr[-2000:]
  assert "compile" not in result.stdout  # nothing was built or timed


def test_old_entry_point_still_runs_the_suites():
  """`python -m launch.benchmark ...` (the command the committed result files embed)."""
  result = _python("-m", "launch.benchmark", "--suite=updates", "--task=cook_potato",
                   "--updates_per_collect=1000")
  assert result.returncode != 0
  assert "needs at least two distinct values >= 1, got" in result.stderr, result.stderr[-2000:]


@pytest.mark.parametrize("flags, message", [
    (["--out=results/benchmarks"], "holds the committed figures: add --update_committed"),
    (["--out=results/benchmarks/"], "holds the committed figures: add --update_committed"),
    (["--update_committed", "--out=elsewhere"], "--update_committed writes to results"),
])
def test_committed_figures_need_update_committed(flags, message):
  """Writing into results/benchmarks/ is refused, before any work, unless asked for."""
  result = _python("-m", "launch.bench", "--suite=env", *flags)
  assert result.returncode != 0
  assert message in result.stderr, result.stderr[-2000:]
  assert "env suite" not in result.stdout  # refused before the suite started


_FAKE_SUITE = """
import sys
from absl import app
from launch.bench import __main__ as bench, common
def fake_env_suite():
  record = dict(suite="env", command=common.command(), flags=common.flag_values(["out"]))
  common.write("env_cpu", record, "# fake")
bench.SUITES["env"] = fake_env_suite
sys.argv[0] = "bench"
app.run(bench.main, argv=["bench", *sys.argv[1:]])
"""


@pytest.mark.parametrize("cwd", ["tmp", "repo"])
def test_a_default_run_leaves_the_committed_figures_alone(tmp_path, cwd):
  """A run without --out writes <cwd>/runs/benchmarks/ and never results/benchmarks/ (the
  dispatch, the output folder and the writer are the real ones; the timed suite is
  replaced by a stub that writes what suite_env would)."""
  committed = os.path.join(_ROOT, "results", "benchmarks")
  before = _tree_digest(committed)
  if cwd == "tmp":
    result = _python("-c", _FAKE_SUITE, "--suite=env", cwd=str(tmp_path))
    assert result.returncode == 0, result.stderr[-2000:]
    with open(tmp_path / "runs" / "benchmarks" / "env_cpu.json") as f:
      record = json.load(f)
    assert record["flags"]["out"] == os.path.join("runs", "benchmarks")
    assert record["command"] == "python -m launch.bench --suite=env"
  else:  # from the repository root: only where it would write (no file is written)
    check = ("from launch.bench import common; common.FLAGS(['bench']); "
             "print(common.output_dir())")
    result = _python("-c", check)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == os.path.join("runs", "benchmarks")
  assert _tree_digest(committed) == before


def test_update_committed_writes_the_committed_folder():
  check = ("import os; from launch.bench import common; "
           "common.FLAGS(['bench', '--update_committed']); "
           "print(os.path.relpath(common.output_dir(), common._REPO)); "
           "print(common.flag_values(['out'])['out'])")
  result = _python("-c", check, cwd="/")
  assert result.returncode == 0, result.stderr[-2000:]
  assert result.stdout.split() == [os.path.join("results", "benchmarks")] * 2


def test_machine_description_names_the_cpu_generation_and_simd():
  """Results files tell apart VMs that print the same model name ("AMD EPYC") but differ
  in generation and vector extensions (and so in speed and float rounding)."""
  from launch import _machine
  cpuinfo = ("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\n"
             "model name\t: AMD EPYC\nstepping\t: 1\nflags\t\t: fpu sse4_2 avx avx2 fma avx512f\n"
             "\nprocessor\t: 1\nvendor_id\t: Other\ncpu family\t: 6\nflags\t\t: amx_tile\n")
  cpu = _machine._cpu_id(cpuinfo)
  assert cpu == dict(cpu="AMD EPYC", cpu_vendor="AuthenticAMD", cpu_family_model_stepping="26/2/1",
                     cpu_simd=["sse4_2", "avx", "avx2", "fma", "avx512f"]), cpu
  assert _machine._cpu_id("")["cpu_simd"] == []
  info = _machine.describe()
  assert {"cpu", "cpu_family_model_stepping", "cpu_simd", "cpu_usable"} <= set(info), info


@pytest.mark.parametrize("flag, message", [
    ("--baseline=notacommit", "--baseline=notacommit: not a commit of this repository"),
    ("--agents=roma,dqn", "--agents=roma,dqn: valid agents are roma, rodqn, gt"),
    ("--rounds=0", "--rounds must be >= 1"),
])
def test_bad_speed_suite_flags_named_before_any_work(flag, message):
  result = _python("-m", "launch.bench", "--suite=speed", flag)
  assert result.returncode != 0
  assert message in result.stderr, result.stderr[-2000:]
  assert "matmul peak" not in result.stdout  # nothing was timed
  assert "Traceback" not in result.stderr


def test_speed_flops_at_the_mean_slot_width():
  check = ("from launch.bench.speed import mean_flops as f; "
           "assert f({'all': 7.0}, 12.0) == 7.0; "
           "w = {'5': 1.0, '10': 2.0, '15': 4.0, '20': 5.0}; "
           "assert f(w, 12.5) == 3.0 and f(w, 3.0) == 1.0 and f(w, 20.0) == 5.0; "
           "assert f(w, None) == 5.0; print('ok')")
  result = _python("-c", check)
  assert result.stdout.strip() == "ok", result.stderr[-2000:]


def test_speed_worker_runs_the_tree_it_is_given(tmp_path):
  """The speed suite's worker, on this commit unpacked elsewhere, imports that tree's
  roma_jax (not this checkout's) and answers setup and timing requests."""
  tree = tmp_path / "tree"
  tree.mkdir()
  archive = subprocess.run(["git", "-C", _ROOT, "archive", "HEAD", "roma_jax"],
                           capture_output=True, check=True).stdout
  subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
  fields = dict(task="make_coffee_nt", agent="rodqn", num_envs=2, collect_steps=8,
                updates_per_collect=3, batch_size=4, replay_capacity=64, eval_every=16,
                eval_frames=16, total_steps=32, prioritized_replay=True, n_step=3,
                slot_buckets=2)
  requests = [dict(op="setup", fields=fields, seed=0, warm_steps=0),
              dict(op="time", what="collect"), dict(op="time", what="step"),
              dict(op="time", what="eval"), dict(op="setup", fields={"task": "nope"}, seed=0,
                                                 warm_steps=0), dict(op="quit")]
  worker = os.path.join(_ROOT, "launch", "bench", "speed_worker.py")
  out = subprocess.run([sys.executable, worker], input="\n".join(map(json.dumps, requests)),
                       capture_output=True, text=True, timeout=300, cwd=str(tree),
                       env=dict(os.environ, PYTHONPATH=str(tree)))
  answers = [json.loads(line) for line in out.stdout.splitlines()]
  assert len(answers) == 5, out.stderr[-2000:]
  setup, collect, step, evaluation, bad = answers
  assert setup["roma_jax"].startswith(str(tree)), setup["roma_jax"]
  assert setup["compile_step_s"] > 0 and setup["flops"]
  assert set(setup["flops"]) == {"10", "20"}  # the slot widths' FLOPs
  assert setup["flops"]["10"] < setup["flops"]["20"]
  assert collect["seconds"] > 0 and step["seconds"] > 0 and evaluation["seconds"] > 0
  assert 1 <= step["update_slots"] <= 20
  assert "nope" in bad["error"]
