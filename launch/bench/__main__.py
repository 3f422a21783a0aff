"""`python -m launch.bench --suite=NAME [flags]`: runs one benchmark suite.

  env      Grid Kitchen steps/s: jitted scan (pixels on/off) and gymnasium vector env
  train    the fused train step of the default config against a Python-loop reference
  targets  n-step targets and prioritized replay against the default train step
  updates  one setting's train step at several --updates_per_collect
  speed    a default seed's cost against an older commit (--baseline), the PyTorch peer

Results go to --out (default runs/benchmarks/); the committed figures in
results/benchmarks/ are replaced only with --update_committed.
"""
from __future__ import annotations

from typing import Callable

from absl import app
from absl import flags

from launch.bench import common
from launch.bench.common import FLAGS, SUITE_NAMES
from launch.bench.env import suite_env
from launch.bench.targets import suite_targets
from launch.bench.train import suite_train
from launch.bench.speed import suite_speed
from launch.bench.updates import suite_updates

SUITES: dict[str, Callable[[], dict]] = {
    "env": suite_env,
    "train": suite_train,
    "targets": suite_targets,
    "updates": suite_updates,
    "speed": suite_speed,
}
assert sorted(SUITES) == sorted(SUITE_NAMES)
flags.adopt_module_key_flags(common)  # --help lists the suites' flags


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  common.check_output_flags()  # before any work
  SUITES[FLAGS.suite]()


if __name__ == "__main__":
  app.run(main)
