"""Finding the reward against learning from it: per seed, the first evaluation point (K
samples) with a training success, with any evaluation success, and with evaluation
success at 50% and at 90%, from an agent's committed results (seed_<k>.csv).

A training success means that an episode ending in the collection (5,000 samples, 10
agents) just before that evaluation point finished the task at the training epsilon. Only
one collection in five is logged, so it is an upper bound on when the reward was first
found. The evaluation columns are the policy at epsilon 0.1. "-" = never within the run.

Usage: python results/investigation/reward_phases.py <results/<...>/<task>/<agent>> [...]
"""
import csv, glob, os, sys


def first(rows, column, threshold):
  for row in rows:
    if row[column] not in ("", "nan") and float(row[column]) >= threshold:
      return f"{int(row['env_steps']) // 1000}K"
  return "-"


def main(dirs):
  print("| run | seed | training success | evaluation > 0 | evaluation >= 50% | "
        "evaluation >= 90% |")
  print("|---|---|---|---|---|---|")
  for d in dirs:
    paths = sorted(glob.glob(os.path.join(d, "seed_*.csv")),
                   key=lambda p: int(p.rsplit("_", 1)[1].split(".")[0]))
    if not paths:
      sys.exit(f"{d}: no seed_<k>.csv")
    name = "/".join(os.path.normpath(d).split(os.sep)[-2:])
    for path in paths:
      with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
      print(f"| {name} | {rows[0]['seed']} | {first(rows, 'train_success_rate', 1e-9)} | "
            f"{first(rows, 'success_rate', 1e-9)} | {first(rows, 'success_rate', 0.5)} | "
            f"{first(rows, 'success_rate', 0.9)} |")


if __name__ == "__main__":
  if len(sys.argv) < 2:
    sys.exit(__doc__)
  main(sys.argv[1:])
