"""The patch dataset (roma_jax.analysis.patch_data) and the linear probes and metrics
(roma_jax.analysis.probes) on a tiny collection and on toy data."""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from roma_jax.analysis import patch_data, probes
from roma_jax.env import objects as O
from roma_jax.env.types import get_preset

_LBFGS = probes.ProbeConfig(steps=50, weight_decays=(0.0, 1e-3))
_ADAM = probes.ProbeConfig(optimizer="adam", steps=200, weight_decays=(0.0, 1e-3))


@pytest.fixture(scope="module")
def data():
  return patch_data.collect(get_preset("cpu"), ("toast_bread", "make_salad"),
                            episodes_per_task=4, poses_per_episode=6, seed=3)


def test_the_dataset_has_labelled_visible_patches(data):
  m = len(data)
  assert m > 50
  assert data.patches.shape == (m, 8, 8, 1) and data.patches.dtype == np.uint8
  for name, dtype in (("category", np.int32), ("episode", np.int32), ("task", np.int32),
                      ("liquid", np.int32), ("object_index", np.int32),
                      ("distance", np.float32)):
    assert getattr(data, name).shape == (m,) and getattr(data, name).dtype == dtype, name
  assert data.states.shape == (m, len(patch_data.STATE_NAMES)) and data.states.dtype == bool
  assert set(np.unique(data.episode)) <= set(range(8)) and set(np.unique(data.task)) == {0, 1}
  assert np.all(data.episode // 4 == data.task)
  assert np.all(data.patches.reshape(m, -1).max(1) > 0)      # padding slots are dropped
  assert np.all((data.category >= 0) & (data.category < O.NUM_TYPES))
  # Labels agree with the types' affordances.
  for name, mask in patch_data.STATE_TYPE_MASKS.items():
    assert np.all(mask[data.category[data.state(name)]]), name
  assert np.array_equal(data.state("filled"), data.liquid > 0)
  # The randomised states occur.
  assert data.state("cooked").any() and data.state("sliced").any() and data.state("on").any()


def test_collect_is_deterministic_and_names_bad_input(data):
  again = patch_data.collect(get_preset("cpu"), ("toast_bread", "make_salad"),
                             episodes_per_task=4, poses_per_episode=6, seed=3)
  assert np.array_equal(again.patches, data.patches)
  assert np.array_equal(again.states, data.states)
  with pytest.raises(ValueError, match="Unknown task 'nope'"):
    patch_data.collect(get_preset("cpu"), ("nope",), 1, 1)
  with pytest.raises(ValueError, match="Unknown state 'shiny'; valid states: cooked"):
    data.state("shiny")


def test_the_split_shares_no_episode(data):
  train, test = data.split_by_episode(0.75, seed=1)
  assert len(train) + len(test) == len(data)
  assert not set(train.episode) & set(test.episode)
  assert len(train.episodes()) == 6 and len(test.episodes()) == 2
  assert np.array_equal(train.patches, data.split_by_episode(0.75, seed=1)[0].patches)
  with pytest.raises(ValueError, match=r"fraction must be in \(0, 1\)"):
    data.split_by_episode(1.0)


def test_save_load_round_trip_and_bad_files(data, tmp_path):
  path = str(tmp_path / "patches.npz")
  data.save(path)
  back = patch_data.PatchDataset.load(path)
  for f in dataclasses.fields(data):
    a, b = getattr(data, f.name), getattr(back, f.name)
    if isinstance(a, np.ndarray):
      assert a.dtype == b.dtype and np.array_equal(a, b), f.name
    else:
      assert a == b, f.name
  corrupt = tmp_path / "corrupt.npz"
  corrupt.write_bytes(open(path, "rb").read()[:500])
  with pytest.raises(ValueError, match="is not a readable PatchDataset"):
    patch_data.PatchDataset.load(str(corrupt))
  other = tmp_path / "other.npz"
  np.savez(other, meta=np.array('{"format": "something", "version": 7}'),
           **{n: np.zeros(1) for n in patch_data._ARRAYS})
  with pytest.raises(ValueError, match="expected roma_jax.PatchDataset version 1"):
    patch_data.PatchDataset.load(str(other))


def test_average_precision_by_hand():
  assert probes.average_precision([0.9, 0.8, 0.7, 0.6], [1, 0, 1, 0]) == pytest.approx(
      (1 + 2 / 3) / 2)
  # Ties form one threshold (as sklearn): {0.9, 0.9} gives P=1/2 at R=1/2, then P=2/3 at R=1.
  assert probes.average_precision([0.9, 0.9, 0.7, 0.6], [1, 0, 1, 0]) == pytest.approx(
      0.5 * 0.5 + 0.5 * 2 / 3)
  assert probes.average_precision([0.1, 0.2, 0.3], [0, 0, 1]) == 1.0
  assert np.isnan(probes.average_precision([0.1, 0.2], [0, 0]))
  scores = np.array([[0.9, 0.1], [0.2, 0.8], [0.6, 0.05]])
  # Class 0 ranks its positive first (AP 1); class 1 ranks pos, neg, pos (AP 5/6).
  assert probes.mean_average_precision(scores, [0, 1, 1]) == pytest.approx(
      (1.0 + (1 + 2 / 3) / 2) / 2)
  assert probes.mean_average_precision(scores, [0, 1, 1], weighted=True) == pytest.approx(
      (1.0 + 2 * 5 / 6) / 3)
  assert probes.accuracy(scores, [0, 1, 1]) == pytest.approx(2 / 3)


def test_exact_duplicate_rate_finds_planted_duplicates():
  rng = np.random.default_rng(0)
  train = rng.integers(0, 256, (100, 4, 4, 1), dtype=np.uint8)
  test = rng.integers(0, 256, (50, 4, 4, 1), dtype=np.uint8)
  test[:10] = train[rng.choice(100, 10, replace=False)]
  assert probes.exact_duplicate_rate(train, test) == pytest.approx(0.2)
  test[10, 0, 0, 0] = train[0, 0, 0, 0]     # one equal pixel is not a duplicate
  assert probes.exact_duplicate_rate(train, test) == pytest.approx(0.2)
  assert probes.distinct_count(np.concatenate([train, train[:5]])) == 100


def test_a_linear_probe_fits_separable_data_and_not_shuffled_labels():
  rng = np.random.default_rng(0)
  x = rng.normal(size=(600, 5)).astype(np.float32)
  y = (x @ np.array([1.0, -2.0, 0.5, 0.0, 1.0]) > 0).astype(np.float32)
  fit, held = slice(0, 400), slice(400, None)
  for labels, low, high in ((y, 0.98, 1.0), (rng.permutation(y), 0.3, 0.7)):
    w, b = probes.fit_linear(x[fit], labels[fit, None], "logistic", 1, _LBFGS)
    ap = probes.average_precision(x[held] @ np.asarray(w[0]) + np.asarray(b[0]),
                                  labels[held])
    assert low <= ap <= high, (ap, low, high)
  # A softmax probe reads 3 linearly separable classes.
  c = np.argmax(x[:, :3], 1)
  for config in (_LBFGS, _ADAM):
    w, b = probes.fit_linear(x[fit], c[fit], "softmax", 3, config)
    assert probes.accuracy(x[held] @ np.asarray(w[0]) + np.asarray(b[0]), c[held]) > 0.95
  with pytest.raises(ValueError, match="Unknown probe optimizer 'sgd'; valid optimizers"):
    probes.ProbeConfig(optimizer="sgd")


def test_probe_features_reports_category_and_states_given_type(data):
  train, test = data.split_by_episode(0.75, seed=0)
  r = probes.probe_features(train, test, probes.raw_pixels(train.patches),
                            probes.raw_pixels(test.patches), _ADAM)
  assert r["feature_dim"] == 64
  assert 0.0 <= r["category_accuracy"] <= 1.0 and 0.0 <= r["category_map"] <= 1.0
  assert set(r["state_ap"]) == set(data.state_names)
  # A slice type is always sliced: "sliced" never varies within a type, so it is left out.
  assert np.isnan(r["state_ap"]["sliced"]) and r["state_eligible_types"]["sliced"] == []
  finite = [v for v in r["state_ap"].values() if np.isfinite(v)]
  assert finite and r["state_given_type_map"] == pytest.approx(np.mean(finite))


def test_the_command_writes_json_and_markdown(tmp_path):
  root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
  out = tmp_path / "probe"
  run = subprocess.run(
      [sys.executable, "-m", "launch.probe_appearance", "--tasks=make_salad",
       "--episodes_per_task=3", "--poses_per_episode=4", "--controls=raw pixels",
       f"--out={out}"], cwd=root, capture_output=True, text=True, timeout=300)
  assert run.returncode == 0, run.stderr[-2000:]
  record = json.load(open(f"{out}.json"))
  assert list(record["controls"]) == ["raw pixels"]
  assert 0.0 <= record["dataset"]["exact_duplicate_rate"] <= 1.0
  assert {t["met"] for t in record["targets"]} <= {True, False, None}
  md = open(f"{out}.md").read()
  assert "| raw pixels | 64 |" in md and "## Targets" in md
  bad = subprocess.run([sys.executable, "-m", "launch.probe_appearance", "--preset=huge"],
                       cwd=root, capture_output=True, text=True, timeout=300)
  assert bad.returncode == 2 and "--preset='huge' is not one of: cpu, paper" in bad.stderr


def test_balanced_rows_draw_every_type_equally():
  """SupervisedConfig.balanced: with 990 rows of type 3 and 10 of type 7, balanced draws
  give each type about half the batch; plain draws follow the rows (about 1% type 7)."""
  import jax
  category = np.array([3] * 990 + [7] * 10)[np.random.default_rng(0).permutation(1000)]
  sampler = probes.make_sampler(category)
  key = jax.random.PRNGKey(0)
  rows = np.asarray(probes.draw_rows(key, 1000, sampler, 20_000, True))
  drawn = category[rows]
  assert set(drawn) == {3, 7} and abs(np.mean(drawn == 7) - 0.5) < 0.02
  assert len(np.unique(rows[drawn == 7])) == 10   # every row of the rare type is drawn
  plain = category[np.asarray(probes.draw_rows(key, 1000, sampler, 20_000, False))]
  assert abs(np.mean(plain == 7) - 0.01) < 0.005
