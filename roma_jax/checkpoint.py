"""Checkpoints of a TrainState pytree with flax.serialization (msgpack).

Writes are atomic (temporary file + os.replace) so a crash never leaves a half-written
checkpoint; a corrupt or mismatching file raises a clear error and is left untouched.
"""
from __future__ import annotations

import os
import shutil

import jax
from flax import serialization


def save(path: str, state) -> None:
  data = serialization.to_bytes(jax.device_get(_keys_to_data(state)))
  tmp = path + ".tmp"
  with open(tmp, "wb") as f:
    f.write(data)
    f.flush()
    os.fsync(f.fileno())
  os.replace(tmp, path)


def keep_copy(path: str, dest: str) -> None:
  """Keeps the checkpoint at `path` as `dest` (atomically; an older `dest` is replaced).
  A hard link where the file system allows one: `save` replaces `path` by a new file, so
  the link keeps this version at no cost until then, and one checkpoint's size after."""
  os.makedirs(os.path.dirname(dest) or ".", exist_ok=True)
  tmp = dest + ".tmp"
  if os.path.lexists(tmp):
    os.remove(tmp)
  try:
    os.link(path, tmp)
  except OSError:  # no hard links here (another device, some network file systems)
    shutil.copyfile(path, tmp)
  os.replace(tmp, dest)


def restore(path: str, template):
  """State saved at `path`, with the structure and shapes of `template`."""
  with open(path, "rb") as f:
    data = f.read()
  target = jax.device_get(_keys_to_data(template))
  try:
    raw = serialization.msgpack_restore(data)
    restored = serialization.from_state_dict(target, _fill_absent_fields(raw, target))
  except Exception as e:  # msgpack / structure errors: name the file and keep it
    raise ValueError(f"checkpoint {path} is corrupt or from another configuration "
                     f"({type(e).__name__}: {e}); it was left untouched") from e
  mismatch = [(a.shape, b.shape) for a, b in zip(jax.tree.leaves(restored), jax.tree.leaves(target))
              if getattr(a, "shape", None) != getattr(b, "shape", None)]
  if mismatch:
    raise ValueError(f"checkpoint {path} does not match this configuration: shapes {mismatch[:3]}")
  return _data_to_keys(restored, template)


def _fill_absent_fields(raw, target):
  # A field added later with the value None (an optional feature that is off, e.g.
  # TrainState.oracle or ReplayBuffer.priority) is absent from older checkpoints, at any
  # depth: those still restore.
  return _fill(raw, serialization.to_state_dict(target))


def _fill(raw, wanted):
  if isinstance(raw, dict) and isinstance(wanted, dict):
    for name, value in wanted.items():
      if name not in raw:
        if value is None:
          raw[name] = None
      else:
        raw[name] = _fill(raw[name], value)
  return raw


def _keys_to_data(tree):
  # Typed PRNG keys are not serialisable: store their raw key data.
  return jax.tree.map(lambda x: jax.random.key_data(x) if _is_key(x) else x, tree)


def _data_to_keys(tree, template):
  return jax.tree.map(lambda x, t: jax.random.wrap_key_data(x) if _is_key(t) else x,
                      tree, template)


def _is_key(x) -> bool:
  return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)
