"""launch/bench/torch_peer.py: the PyTorch update is the JAX update's maths.

On one real prioritized n-step batch of a tiny config (the default setting's losses,
object model and attention cap; roma_per_n3_al's n_step 3, prioritized replay, advantage
learning 0.5 and bootstrap clip), with the same params, AdamW state and negatives:
torch's loss, TD errors and gradients match jax.grad of the library's loss, and one full
torch update gives the library gradient_step's new params and target params. Skipped
where torch is not installed (it is the optional extra `torch`).
"""
from __future__ import annotations

import jax
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from launch.bench import torch_peer as tp  # noqa: E402  (needs torch)

# One worker builds the module fixtures (two train-step compiles) for every test here.
pytestmark = [pytest.mark.xdist_group("torch_peer"), pytest.mark.long_running]

# tests/test_regression.py's TINY, with n_step 3 (its roma_per_n3_al case) over the
# default setting, which also sets prioritized replay, advantage learning and the clip.
TINY = dict(task="make_coffee_nt", num_envs=2, collect_steps=16, batch_size=8,
            replay_capacity=256, eval_every=32, eval_frames=32, total_steps=64, n_step=3)
RTOL = 1e-4


@pytest.fixture(scope="module", params=["roma", "gt"])
def fixed(request):
  return tp.make_fixed_batch(request.param, **TINY)


def _assert_tree_close(actual, desired, rtol, what):
  """Each leaf within rtol of the leaf's largest magnitude."""
  for (path, a), d in zip(jax.tree_util.tree_leaves_with_path(actual),
                          jax.tree.leaves(desired)):
    d = np.asarray(d)
    atol = rtol * max(float(np.max(np.abs(d))), 1e-12)
    np.testing.assert_allclose(a, d, rtol=rtol, atol=atol,
                               err_msg=f"{what} {jax.tree_util.keystr(path)}")


def test_config_is_the_default_setting_at_a_tiny_size(fixed):
  config = fixed.config
  assert (config.prioritized_replay, config.n_step, config.advantage_learning,
          config.clip_bootstrap, config.attention_norm) == (True, 3, 0.5, True,
                                                            "logit_soft_cap")
  if config.agent == "roma":
    assert (config.model_kernel, config.model_tau) == ("cosine", 0.1)
    assert fixed.negative_index.shape == (8, 20, config.model_negatives)
  else:
    assert fixed.negative_index is None


def test_torch_network_mirrors_the_flax_one(fixed):
  """Same Q-values (padded slots -inf in both) and object encodings on the batch."""
  net = tp.load_flax_params(tp.TorchNetwork(fixed.params, fixed.config.agent,
                                            fixed.trainer.network.config), fixed.params)
  b = tp.batch_to_torch(fixed.batch)
  with torch.no_grad():
    out_t = net(b["obs"])
  out_j = fixed.trainer.network.apply(fixed.params, fixed.batch.obs)
  q_t, q_j = out_t.q.numpy(), np.asarray(out_j.q)
  np.testing.assert_array_equal(np.isinf(q_t), np.isinf(q_j))
  finite = np.isfinite(q_j)
  np.testing.assert_allclose(q_t[finite], q_j[finite], rtol=RTOL,
                             atol=RTOL * np.max(np.abs(q_j[finite])))
  np.testing.assert_allclose(out_t.relation.numpy(), out_j.relation, rtol=RTOL,
                             atol=RTOL * float(np.max(np.abs(out_j.relation))))
  # Round trip of the parameter copy.
  _assert_tree_close(tp.to_flax_tree(net, fixed.params), jax.device_get(fixed.params), 0.0,
                     "params")


@pytest.fixture(scope="module")
def comparison(fixed):
  return tp.compare_with_jax(fixed)


def test_loss_td_errors_and_gradients_match_jax(fixed, comparison):
  j, t = comparison["jax"], comparison["torch"]
  names = ["loss", "dqn_loss"] + (["model_loss"] if fixed.config.agent == "roma" else [])
  for name in names:
    np.testing.assert_allclose(t[name], j[name], rtol=RTOL, err_msg=name)
  if fixed.config.agent == "roma":  # the object model is in the loss, on real anchors
    assert int(t["model_anchors"]) == int(j["model_anchors"]) > 0
  np.testing.assert_allclose(t["td_error"], j["td_error"], rtol=RTOL,
                             atol=RTOL * float(np.max(np.abs(j["td_error"]))))
  _assert_tree_close(t["grads"], j["grads"], RTOL, "grad")
  assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(t["grads"]))
  np.testing.assert_allclose(t["grad_norm"], j["grad_norm"], rtol=RTOL)


def test_one_update_matches_the_jax_gradient_step(fixed, comparison):
  """New params and target params after one update, from the same AdamW state (one
  update from init). A few float32 roundings of the gradients, amplified by Adam's
  normalisation where a gradient entry is ~1e-8 and its moments are still 0, leave them
  up to ~1e-7 apart; the torch optimizer fed JAX's own gradients is within a few ulps."""
  report = tp.summarize(comparison, fixed.config)
  assert report["max_abs_param_change"] > 1e-5, report  # the step did move the params
  assert report["params_max_abs_diff"] < 2e-6, report
  assert report["target_max_abs_diff"] < 2e-7, report
  assert report["params_from_jax_grads_max_abs_diff"] < 2e-7, report
  assert report["target_from_jax_grads_max_abs_diff"] < 2e-7, report
  if fixed.config.agent == "gt":  # its unused object model: weight decay only, as in JAX
    before = comparison["params_before"]["params"]["f_model"]["Dense_0"]["kernel"]
    after = comparison["torch"]["params"]["params"]["f_model"]["Dense_0"]["kernel"]
    assert np.all(np.abs(after) <= np.abs(before)) and np.any(after != before)


def test_time_update_reports_best_and_median(fixed):
  result = tp.time_update(threads=1, calls=2, fixed=fixed, warmup=1)
  assert 0 < result["best_ms"] <= result["median_ms"]
  assert (result["threads"], result["calls"], result["agent"]) == (1, 2, fixed.config.agent)
