"""Small array helpers shared by the environment modules."""
import jax
import jax.numpy as jnp


def first_true(mask, axis=-1):
  """Index of the first True along `axis` (0 if none).

  Same result as jnp.argmax on a bool mask, but a plain min-reduce: XLA:CPU lowers
  argmax's (value, index) reduce to a scalar loop, which dominated the step time
  (results/benchmarks/env_cpu_profile.md).
  """
  n = mask.shape[axis]
  iota = jax.lax.broadcasted_iota(jnp.int32, mask.shape, axis % mask.ndim)
  first = jnp.min(jnp.where(mask, iota, n), axis=axis)
  return jnp.where(first == n, 0, first)
