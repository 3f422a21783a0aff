"""The probe's learnable ceiling under variants of its training (issue 66, notebook 114).

Usage: python -m docs.notebook.scripts.ceiling_variants EPISODES VARIANT[,VARIANT...]
Collects the varied preset's patch dataset (9 tasks x EPISODES x 24 poses, seed 0, cached
as /tmp/varied_<EPISODES>.npz), splits it 80/20 by episode as launch.probe_appearance
does, trains the supervised CNN of each variant (VARIANTS) and prints its own category
head's held-out accuracy and mAP, its training, its wall time and its six weakest types.
"""
import os
import sys
import tempfile
import time

from roma_jax.analysis import patch_data, probes
from roma_jax.env import objects as O
from roma_jax.env.types import get_preset

VARIANTS = {
    "base": (dict(), dict()),                                      # the committed ceiling
    "bal": (dict(), dict(balanced=True)),
    "bal_wide": (dict(channels=(32, 64, 64)), dict(balanced=True)),
    "bal_wide2": (dict(channels=(32, 64)), dict(balanced=True, max_steps=20_000, patience=10)),
    "bal_long": (dict(), dict(balanced=True, max_steps=30_000, patience=10)),
}


def main(episodes: int, variants: list[str]) -> None:
  bad = [v for v in variants if v not in VARIANTS]
  if bad:
    sys.exit(f"unknown variants {bad}; valid: {', '.join(VARIANTS)}")
  path = os.path.join(tempfile.gettempdir(), f"varied_{episodes}.npz")
  if os.path.exists(path):
    data = patch_data.PatchDataset.load(path)
  else:
    data = patch_data.collect(get_preset("varied"), patch_data.DEFAULT_TASKS, episodes, 24,
                              seed=0)
    data.save(path)
  train, test = data.split_by_episode(0.8, 0)
  print(f"{len(train):,} train / {len(test):,} held-out patches", flush=True)
  for name in variants:
    cnn, sup = VARIANTS[name]
    start = time.time()
    _, info = probes.train_supervised(probes.SmallCNN(**cnn), train,
                                      probes.SupervisedConfig(**sup), seed=0)
    head = probes.score_head(info["category_logits"], test)
    worst = sorted(head["per_class"].items(), key=lambda kv: kv[1])[:6]
    print(f"{name}: head mAP {head['map']:.3f}, "
          f"accuracy {head['accuracy']:.3f}; {info['steps']} steps, "
          f"best at {info['best_step']}, stopped by {info['stopped']}; "
          f"{time.time() - start:.0f} s; weakest "
          + ", ".join(f"{O.type_names()[c]} {a:.2f}" for c, a in worst), flush=True)


if __name__ == "__main__":
  if len(sys.argv) != 3:
    sys.exit(__doc__)
  main(int(sys.argv[1]), sys.argv[2].split(","))
