"""The baselines' auxiliary losses (App. C.2): scene model (eqs. 15-17), beta-VAEs
(eqs. 18-19) and OCN (eq. 20), against hand-computed small cases."""
from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from roma_jax.agent import beta_vae_loss, gaussian_kl, ocn_loss, scene_contrastive_loss

L1P = lambda s: np.log1p(np.exp(s))      # log(1 + e^s)


def test_scene_loss_matches_a_hand_computed_case():
  F = jnp.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
  z_next = jnp.array([[2.0, 0.0], [0.0, 1.0], [1.0, -1.0]])
  neg = jnp.array([[1], [2], [0]])
  # b0: F.z+ = 2, F.z- = 0 -> s = -2; b1: 1 vs -1 -> -2; b2: 0 vs 2 -> 2.
  loss, aux = scene_contrastive_loss(F, z_next, None, 1.0, clip=None, negative_index=neg)
  np.testing.assert_allclose(loss, (2 * L1P(-2.0) + L1P(2.0)) / 3, rtol=1e-6)
  np.testing.assert_allclose(aux["scores"], [[-2.0], [-2.0], [2.0]])
  assert float(aux["accuracy"]) == pytest.approx(2 / 3)
  clipped, _ = scene_contrastive_loss(F, z_next, None, 1.0, clip=1.0, negative_index=neg)
  np.testing.assert_allclose(clipped, (2 * L1P(-2.0) + L1P(1.0)) / 3, rtol=1e-6)
  # Weights and a masked-out transition: b0 and b1, weighted 1 and 3; b1's only negative
  # is the masked b2, so b1 scores log(1) = 0.
  weighted, _ = scene_contrastive_loss(F, z_next, None, 1.0, clip=None, negative_index=neg,
                                       weights=jnp.array([1.0, 3.0, 5.0]),
                                       valid=jnp.array([True, True, False]))
  np.testing.assert_allclose(weighted, L1P(-2.0) / 4, rtol=1e-6)


def test_scene_negatives_are_other_transitions_and_garbage_is_inert():
  key = jax.random.key(0)
  F = jax.random.normal(key, (5, 4))
  z = jax.random.normal(jax.random.key(1), (5, 4)).at[4].set(jnp.nan)
  valid = jnp.array([True, True, True, True, False])

  def f(F, z):
    return scene_contrastive_loss(F, z, jax.random.key(2), 0.5, num_negatives=50,
                                  valid=valid)

  (loss, aux), grads = jax.value_and_grad(f, argnums=(0, 1), has_aux=True)(F, z)
  chex.assert_shape(aux["negative_index"], (5, 50))
  drawn = np.asarray(aux["negative_index"])[:4]
  assert not np.any(drawn == np.arange(4)[:, None]) and not np.any(drawn == 4)
  assert set(np.unique(drawn)) == {0, 1, 2, 3}
  assert np.isfinite(float(loss))
  chex.assert_tree_all_finite(grads)


def test_scene_loss_falls_on_a_fixed_batch():
  F = jax.random.normal(jax.random.key(0), (8, 4))
  z = jax.random.normal(jax.random.key(1), (8, 4))
  neg = jax.random.randint(jax.random.key(2), (8, 5), 0, 7)
  neg = jnp.where(neg >= jnp.arange(8)[:, None], neg + 1, neg)
  f = lambda F: scene_contrastive_loss(F, z, None, 1.0, negative_index=neg)[0]
  first = float(f(F))
  for _ in range(50):
    F = F - 0.1 * jax.grad(f)(F)
  assert float(f(F)) < 0.5 * first


def test_gaussian_kl_by_hand():
  assert float(gaussian_kl(jnp.zeros(3), jnp.zeros(3))) == 0.0
  # N(1, 2^2) against N(0, 1): 0.5 (4 + 1 - 1 - 2 log 2).
  np.testing.assert_allclose(gaussian_kl(jnp.array([1.0]), jnp.log(jnp.array([2.0]))),
                             0.5 * (4.0 - 2 * np.log(2.0)), rtol=1e-6)


def test_object_vae_loss_sums_visible_patches_and_adds_the_kl():
  target = jnp.zeros((2, 3, 2, 2, 1))
  recon = target.at[0, 0].set(1.0).at[0, 2].set(9.0).at[1, 1].set(0.5)
  mean = jnp.zeros((2, 3, 2)).at[0, 0, 0].set(1.0)
  log_std = jnp.zeros((2, 3, 2))
  mask = jnp.array([[True, True, False], [True, True, True]])   # (0, 2) is padding
  loss, aux = beta_vae_loss(recon, target, mean, log_std, 2.0, mask=mask)
  # b0: patch 0 error 4 x 1 = 4, KL 0.5 x 1 = 0.5 -> 4 + 2 x 0.5 = 5; b1: 4 x 0.25 = 1.
  np.testing.assert_allclose(loss, (5.0 + 1.0) / 2, rtol=1e-6)
  np.testing.assert_allclose(aux["reconstruction"], 5.0 / 5, rtol=1e-6)
  np.testing.assert_allclose(aux["kl"], 0.5 / 5, rtol=1e-6)
  # Scene VAE: one image a transition.
  scene, _ = beta_vae_loss(jnp.ones((2, 2, 2, 1)), jnp.zeros((2, 2, 2, 1)),
                           jnp.zeros((2, 4)), jnp.zeros((2, 4)), 29.0)
  np.testing.assert_allclose(scene, 4.0, rtol=1e-6)


def test_vae_reconstruction_improves_with_training():
  """A linear encoder / decoder trained by eq. 18 on fixed patches reconstructs better."""
  x = jax.random.uniform(jax.random.key(0), (16, 4, 6, 6, 1))
  mask = jax.random.uniform(jax.random.key(1), (16, 4)) < 0.7
  k1, k2, k3 = jax.random.split(jax.random.key(2), 3)
  params = dict(enc=0.1 * jax.random.normal(k1, (36, 8)),
                log_std=0.1 * jax.random.normal(k2, (36, 8)),
                dec=0.1 * jax.random.normal(k3, (8, 36)), bias=jnp.zeros(36))

  def loss_fn(p, key):
    flat = x.reshape(16, 4, 36)
    mean, log_std = flat @ p["enc"], flat @ p["log_std"] - 1.0
    z = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    recon = (z @ p["dec"] + p["bias"]).reshape(x.shape)
    return beta_vae_loss(recon, x, mean, log_std, 0.01, mask=mask)

  opt = optax.adam(1e-2)
  state = opt.init(params)

  @jax.jit
  def step(params, state, key):
    (_, aux), g = jax.value_and_grad(loss_fn, has_aux=True)(params, key)
    updates, state = opt.update(g, state)
    return optax.apply_updates(params, updates), state, aux["reconstruction"]

  errors = []
  for i in range(300):
    params, state, err = step(params, state, jax.random.key(100 + i))
    errors.append(float(err))
  assert np.mean(errors[-20:]) < 0.5 * np.mean(errors[:5])


def test_ocn_positive_is_the_same_object_when_patches_are_identical():
  z_t = jax.random.normal(jax.random.key(0), (3, 5, 4))
  perm = jnp.array([[2, 0, 1, 4, 3], [4, 3, 2, 1, 0], [0, 1, 2, 3, 4]])
  z_next = jnp.take_along_axis(z_t, perm[..., None], axis=1)     # next slot j = object perm[j]
  mask = jnp.ones((3, 5), bool)
  _, aux = ocn_loss(z_t, z_next, mask, mask, 0.1)
  inverse = jnp.argsort(perm, axis=-1)                           # where object i went
  np.testing.assert_array_equal(aux["positive_index"], inverse)


def test_ocn_loss_matches_a_hand_computed_case_and_masks():
  z_t = jnp.array([[[1.0, 0.0], [0.0, 1.0], [5.0, 5.0]]])
  z_next = jnp.array([[[0.9, 0.0], [0.0, 2.0], [jnp.nan, jnp.nan]]])
  mask_t = jnp.array([[True, True, False]])
  mask_next = jnp.array([[True, True, False]])
  tau = 0.5

  def f(z_t, z_next):
    return ocn_loss(z_t, z_next, mask_t, mask_next, tau)

  (loss, aux), grads = jax.value_and_grad(f, argnums=(0, 1), has_aux=True)(z_t, z_next)
  # Anchor 0: positive slot 0 (nearest), logits 0.9 / tau and 0; anchor 1: slot 1,
  # logits 0 and 2 / tau.
  l0 = -np.log(np.exp(1.8) / (np.exp(1.8) + 1.0))
  l1 = -np.log(np.exp(4.0) / (1.0 + np.exp(4.0)))
  np.testing.assert_allclose(loss, (l0 + l1) / 2, rtol=1e-5)
  np.testing.assert_array_equal(aux["positive_index"], [[0, 1, -1]])
  assert float(aux["num_anchors"]) == 2.0
  chex.assert_tree_all_finite(grads)
  # No valid next slot: no anchors, loss 0.
  empty, aux = ocn_loss(z_t, jnp.nan_to_num(z_next), mask_t, jnp.zeros((1, 3), bool), tau)
  assert float(empty) == 0.0 and float(aux["num_anchors"]) == 0.0
