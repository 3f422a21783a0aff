"""The one-jit training system: compile once, seeds, resume, checkpoints, launcher."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import run_absl_main
from flax import serialization

from roma_jax import checkpoint, train
from roma_jax import replay as rb
from roma_jax.agent import learner

# slot_buckets=1: every update at all slots, one compile of the update instead of four (the
# widths are tested in tests/test_equality.py and, with the recorded metrics, test_regression).
TINY = train.TrainConfig(task="make_coffee_nt", agent="roma", num_envs=2, collect_steps=16,
                         updates_per_collect=4, batch_size=8, replay_capacity=256,
                         eval_every=32, eval_frames=32, total_steps=64, slot_buckets=1)


@pytest.fixture(scope="module")
def trainer():
  return train.make_train(TINY)


@pytest.fixture(scope="module")
def vmapped(trainer):
  return (jax.jit(jax.vmap(trainer.init)), jax.jit(train.map_seeds(trainer.train_step)))


def _seeds(*seeds):
  return jax.vmap(jax.random.key)(jnp.asarray(seeds, jnp.uint32))


def test_train_step_compiles_once_and_counts(trainer):
  step = jax.jit(chex.assert_max_traces(trainer.train_step, n=1))
  state = jax.jit(trainer.init)(jax.random.key(0))
  for k in range(3):
    state, metrics = step(state)
  chex.assert_shape(metrics["dqn_loss"], ())
  assert int(state.env_steps) == 3 * TINY.samples_per_step
  assert int(state.updates) == 3 * TINY.updates_per_collect
  assert np.isfinite(float(metrics["dqn_loss"])) and np.isfinite(float(metrics["model_loss"]))
  # epsilon is annealed linearly from 1 towards 0.1 over epsilon_decay_steps
  expected = 1.0 - 0.9 * 3 * TINY.samples_per_step / TINY.epsilon_decay_steps
  np.testing.assert_allclose(float(metrics["epsilon"]), expected, rtol=1e-6)


def test_n_step_targets_change_the_updates_only(trainer):
  # Same key, n_step 3 against 1: collection in the first step is the same (same initial
  # params), the updates differ, and the roma train step (object model on s_{t+1}, DQN on
  # s_{t+L}) compiles once with finite losses.
  # The first step's state is kept from the traced-once step (no second trace of it).
  three = train.make_train(TINY.replace(n_step=3))
  step = jax.jit(chex.assert_max_traces(three.train_step, n=1))
  first, _ = step(jax.jit(three.init)(jax.random.key(0)))
  state, metrics = step(first)
  assert np.isfinite(float(metrics["dqn_loss"])) and np.isfinite(float(metrics["model_loss"]))
  one, _ = jax.jit(trainer.train_step)(jax.jit(trainer.init)(jax.random.key(0)))
  np.testing.assert_array_equal(np.asarray(first.buffer.action), np.asarray(one.buffer.action))
  differ = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), first.params, one.params)
  assert any(jax.tree.leaves(differ))


def test_importance_exponent_anneals_from_start_to_end():
  config = TINY.replace(importance_exponent_start=0.4, total_steps=1000)
  at = lambda c, n: float(train.importance_exponent_at(c, jnp.int32(n)))
  np.testing.assert_allclose([at(config, n) for n in (0, 500, 1000, 2000)],
                             [0.4, 0.7, 1.0, 1.0], rtol=1e-6)  # Schaul et al.'s default
  fixed = config.replace(importance_exponent_end=0.4)           # Ape-X: constant
  np.testing.assert_allclose([at(fixed, n) for n in (0, 500, 1000)], [0.4] * 3, rtol=1e-6)


def test_learning_rate_is_constant_over_the_run():
  # On a constant gradient each Adam step moves a weight by the learning rate itself
  # (m_hat / sqrt(v_hat) = 1; zero weights, so no weight decay), so the updates read the
  # rate off: learning_rate at every update (learning_rate_end's decay is retired).
  config = TINY.replace(learning_rate=2e-4)
  assert config.num_updates == 2 * 4  # TINY: 2 train steps x 4 updates
  optimizer = learner.make_optimizer(config)
  params = jnp.zeros(4)
  opt_state = optimizer.init(params)
  moved = []
  for _ in range(config.num_updates + 2):
    updates, opt_state = optimizer.update(jnp.ones(4), opt_state, params)
    moved.append(-float(updates[0]))
  k = np.minimum(np.arange(config.num_updates + 2), config.num_updates)
  expected = np.full(k.shape, 2e-4)
  np.testing.assert_allclose(moved, expected, rtol=1e-4)  # float32 bias corrections


def test_prioritized_replay_updates_priorities_and_resumes_exactly(tmp_path):
  # gt (quick to compile), 3-step targets: the train step compiles once, the sampled
  # transitions' priorities move off the initial 1, the largest never falls, and a
  # checkpoint round trip (priorities included) continues bit for bit.
  tr = train.make_train(TINY.replace(agent="gt", prioritized_replay=True, n_step=3))
  step = jax.jit(chex.assert_max_traces(tr.train_step, n=1))
  state = jax.jit(tr.init)(jax.random.key(0))
  np.testing.assert_array_equal(state.buffer.priority, 0.0)
  state, metrics = step(state)
  assert np.isfinite(float(metrics["dqn_loss"]))
  priority = np.asarray(state.buffer.priority)
  held = np.asarray(rb.sampleable_mask(state.buffer))
  assert (priority[held] > 0).all()
  assert (priority[held] != 1.0).sum() >= 1  # updated from the TD errors
  assert float(state.buffer.max_priority) >= 1.0
  path = str(tmp_path / "per.msgpack")
  checkpoint.save(path, state)
  restored = checkpoint.restore(path, jax.jit(tr.init)(jax.random.key(5)))
  a, _ = step(state)
  b, _ = step(restored)
  chex.assert_trees_all_equal(jax.tree.map(np.asarray, a.params),
                              jax.tree.map(np.asarray, b.params))
  np.testing.assert_array_equal(np.asarray(a.buffer.priority), np.asarray(b.buffer.priority))


def test_object_model_loss_takes_the_importance_weights(trainer):
  # roma under prioritized replay: the batch's IS weights weight the object-model loss as
  # they weight L_DQN (self-normalised, so a constant weight changes nothing).
  state, _ = jax.jit(trainer.train_step)(jax.jit(trainer.init)(jax.random.key(4)))
  batch = rb.replay_sample(state.buffer, jax.random.key(1), 32)
  assert int(jnp.sum(batch.action >= train.O.NUM_NAV)) >= 2  # interactions to weigh
  step = jax.jit(trainer.gradient_step)
  model_loss = lambda weight: float(step(state.params, state.target_params, state.opt_state,
                                         batch.replace(weight=weight),
                                         jax.random.key(2))[3]["model_loss"])
  ones = model_loss(jnp.ones(32))
  np.testing.assert_allclose(model_loss(jnp.full(32, 0.5)), ones, rtol=1e-5)
  uneven = jnp.linspace(0.05, 1.0, 32)
  assert not np.isclose(model_loss(uneven), ones, rtol=1e-4)


def test_advantage_learning_reaches_the_dqn_target(trainer):
  # On the same params and batch, the TD errors with alpha differ from alpha 0's by
  # alpha (max_b Q_old(s, b) - Q_old(s, a)), for 1-step and 3-step targets.
  state, _ = jax.jit(trainer.train_step)(jax.jit(trainer.init)(jax.random.key(4)))
  q_old = trainer.network.apply(state.target_params,
                                rb.replay_sample(state.buffer, jax.random.key(1), 32).obs).q
  for n in (1, 3):
    batch = (rb.replay_sample(state.buffer, jax.random.key(1), 32) if n == 1 else
             rb.replay_sample(state.buffer, jax.random.key(1), 32, n_step=n, gamma=0.99))
    td = lambda alpha: train.make_train(TINY.replace(n_step=n, advantage_learning=alpha)).loss(
        state.params, state.target_params, batch, jax.random.key(2))[1][1]
    gap = jnp.max(q_old, -1) - jnp.take_along_axis(q_old, batch.action[:, None], 1)[:, 0]
    assert float(jnp.max(gap)) > 0  # some sampled action is not Q_old's greedy one
    np.testing.assert_allclose(td(0.5) - td(0.0), 0.5 * gap, rtol=1e-5, atol=1e-6)


def _with_q_bias(params, value):
  """`params` with the output biases of the Q heads (f_int, f_nav) set to `value`: every
  initial Q-value then starts at about `value`."""
  params = jax.tree.map(lambda x: x, params)  # copy the nesting
  for head in ("f_int", "f_nav"):
    layers = params["params"][head]
    last = sorted(layers)[-1]
    layers[last]["bias"] = jnp.full_like(layers[last]["bias"], value)
  return params


def test_clip_bootstrap_reaches_the_dqn_target():
  # With every Q-value started at -10 (the Q heads' output biases set to -10 at init),
  # below the lowest return (-4), the plain 1-step targets bootstrap from about -10 and
  # the clipped ones from exactly -4.
  low_q = TINY
  trainer = train.make_train(low_q)
  state = jax.jit(trainer.init)(jax.random.key(4))
  state = state.replace(params=_with_q_bias(state.params, -10.0),
                        target_params=_with_q_bias(state.target_params, -10.0))
  state, _ = jax.jit(trainer.train_step)(state)
  batch = rb.replay_sample(state.buffer, jax.random.key(1), 32)
  real = np.asarray(batch.weight) > 0
  bootstraps = ~np.asarray(batch.terminated) & real
  assert bootstraps.sum() >= 8
  q_taken = np.asarray(jnp.take_along_axis(
      trainer.network.apply(state.params, batch.obs).q, batch.action[:, None], 1)[:, 0])

  def targets(**kw):
    tr = train.make_train(low_q.replace(**kw))
    td = tr.loss(state.params, state.target_params, batch, jax.random.key(2))[1][1]
    return q_taken - np.asarray(td)

  reward, gamma = np.asarray(batch.reward), low_q.gamma
  plain, clipped = targets(), targets(clip_bootstrap=True)
  assert (plain[bootstraps] - reward[bootstraps] < gamma * -9.0).all()
  expected = reward + np.where(bootstraps, gamma * -4.0, 0.0)
  np.testing.assert_allclose(clipped[real], expected[real], rtol=1e-5, atol=1e-5)


def test_network_options_reach_the_network():
  # TrainConfig's network options build the network they name (make_train passes them on).
  trainer = train.make_train(TINY.replace(attention_norm="qk_layer_norm"))
  assert trainer.network.config.attention_norm == "qk_layer_norm"
  assert train.make_train(TINY).network.config.attention_norm == "none"
  capped = train.make_train(TINY.replace(attention_norm="logit_soft_cap", attention_logit_cap=4.0))
  assert capped.network.config.attention_norm == "logit_soft_cap"
  assert capped.network.config.attention_logit_cap == 4.0


def test_model_kernel_reaches_the_object_model_loss(trainer):
  # The config's kernel is the one the loss uses: on the same params, batch and key,
  # cosine gives the loss objectives computes on unit vectors, and differs from dot.
  state, _ = jax.jit(trainer.train_step)(jax.jit(trainer.init)(jax.random.key(4)))
  batch = rb.replay_sample(state.buffer, jax.random.key(1), 32)
  cosine = train.make_train(TINY.replace(model_kernel="cosine", model_tau=0.1))
  dot = train.make_train(TINY.replace(model_tau=0.1))
  loss = lambda tr: tr.loss(state.params, state.target_params, batch, jax.random.key(2))[1][0]
  m_cos, m_dot = loss(cosine), loss(dot)
  out, out_next = (trainer.network.apply(state.params, o) for o in (batch.obs, batch.next_obs))
  F, is_interaction = learner.object_model_forecast(trainer.network, state.params, out, batch)
  expected, _ = train.objectives.contrastive_object_loss(
      F, out.z_obj, out_next.z_obj, out.mask, out_next.mask, is_interaction,
      jax.random.key(2), tau=0.1, kernel="cosine", weights=batch.weight)
  np.testing.assert_allclose(m_cos["model_loss"], expected, rtol=1e-5)
  assert not np.isclose(float(m_cos["model_loss"]), float(m_dot["model_loss"]), rtol=1e-3)
  np.testing.assert_allclose(m_cos["dqn_loss"], m_dot["dqn_loss"], rtol=1e-6)


def test_seeds_diverge_and_match_single_runs(trainer, vmapped):
  init_v, step_v = vmapped
  state = init_v(_seeds(0, 1))
  for _ in range(2):
    state, _ = step_v(state)
  leaves = jax.tree.leaves(state.params)
  assert any(not np.allclose(l[0], l[1]) for l in leaves), "seeds must differ"
  assert not np.array_equal(np.asarray(state.buffer.action[0]),
                            np.asarray(state.buffer.action[1])), "seeds must act differently"
  # Seed 1 of the vmapped run equals seed 1 run alone (to float tolerance).
  single = jax.jit(trainer.init)(jax.random.key(1))
  step = jax.jit(trainer.train_step)
  for _ in range(2):
    single, _ = step(single)
  chex.assert_trees_all_close(jax.tree.map(lambda x: x[1], state.params), single.params,
                              rtol=1e-2, atol=5e-4)  # vmap may reorder float sums
  np.testing.assert_array_equal(np.asarray(state.buffer.action[1]),
                                np.asarray(single.buffer.action))


def test_checkpoint_resume_is_exact(trainer, tmp_path):
  step = jax.jit(trainer.train_step)
  state = jax.jit(trainer.init)(jax.random.key(3))
  state, _ = step(state)
  path = str(tmp_path / "ckpt.msgpack")
  checkpoint.save(path, state)
  uninterrupted, _ = step(state)
  restored = checkpoint.restore(path, jax.jit(trainer.init)(jax.random.key(99)))
  resumed, _ = step(restored)
  chex.assert_trees_all_equal(jax.tree.map(np.asarray, resumed.params),
                              jax.tree.map(np.asarray, uninterrupted.params))
  np.testing.assert_array_equal(np.asarray(resumed.buffer.action),
                                np.asarray(uninterrupted.buffer.action))
  # The replay is saved cut to its filled slots and padded back: the same state exactly.
  as_data = lambda tree: jax.tree.map(np.asarray, checkpoint._keys_to_data(tree))
  chex.assert_trees_all_equal(as_data(restored), as_data(state))


def test_checkpoint_size_grows_with_the_samples_seen(trainer, tmp_path):
  """Only the filled part of the replay is written: a checkpoint after one collection is
  smaller than after three, and both are far below a full buffer's."""
  step = jax.jit(trainer.train_step)
  state = jax.jit(trainer.init)(jax.random.key(4))
  sizes, states = [], []
  for i in range(3):
    state, _ = step(state)
    path = str(tmp_path / f"ckpt_{i}.msgpack")
    checkpoint.save(path, state, meta={"env_steps": int(state.env_steps)})
    sizes.append(os.path.getsize(path))
    states.append(path)
  nbytes = lambda tree: sum(np.asarray(x).nbytes for x in jax.tree.leaves(
      checkpoint._keys_to_data(tree)))
  buffer, rest = nbytes(state.buffer), nbytes(state) - nbytes(state.buffer)
  # 3 collections of 2 x 16 frames fill 3 x 16 + 1 of each ring's 129 slots.
  assert sizes[0] < sizes[1] < sizes[2] < rest + buffer * 0.5, (sizes, rest, buffer)
  assert 0.8 < (sizes[2] - sizes[0]) / (buffer * 32 / 129) < 1.2, (sizes, buffer)
  template = jax.jit(trainer.init)(jax.random.key(0))
  restored, meta = checkpoint.restore(states[2], template, with_meta=True)
  assert meta == {"env_steps": int(state.env_steps)} == checkpoint.read_meta(states[2])
  as_data = lambda tree: jax.tree.map(np.asarray, checkpoint._keys_to_data(tree))
  chex.assert_trees_all_equal(as_data(restored), as_data(state))


def test_crash_while_writing_keeps_the_last_checkpoint(tmp_path, monkeypatch):
  path = str(tmp_path / "checkpoint.msgpack")
  template = {"w": np.zeros(3)}
  checkpoint.save(path, {"w": np.arange(3.0)})

  def crash(fd):
    raise OSError("disk full")
  monkeypatch.setattr(os, "fsync", crash)
  with pytest.raises(OSError, match="disk full"):
    checkpoint.save(path, {"w": np.arange(3.0) + 10})
  monkeypatch.undo()
  np.testing.assert_array_equal(checkpoint.restore(path, template)["w"], np.arange(3.0))
  assert os.listdir(tmp_path) == ["checkpoint.msgpack"]  # no temporary file left


def test_corrupt_checkpoint_fails_clearly(trainer, tmp_path):
  path = tmp_path / "bad.msgpack"
  path.write_bytes(b"not a checkpoint")
  with pytest.raises(ValueError, match="corrupt"):
    checkpoint.restore(str(path), jax.jit(trainer.init)(jax.random.key(0)))
  assert path.read_bytes() == b"not a checkpoint"  # left untouched


def test_kept_checkpoint_survives_the_next_save(tmp_path, monkeypatch):
  # keep_copy's version stays when save replaces the checkpoint, with a hard link and,
  # where the file system has none, with a copy; keeping again replaces the old copy.
  path, kept = str(tmp_path / "checkpoint.msgpack"), str(tmp_path / "snapshots" / "k.msgpack")
  for linker in (os.link, None):
    if linker is None:
      def no_links(src, dst):
        raise OSError("no hard links on this file system")
      monkeypatch.setattr(os, "link", no_links)
    checkpoint.save(path, {"w": np.arange(3.0)})
    checkpoint.keep_copy(path, kept)
    checkpoint.save(path, {"w": np.arange(3.0) + 10})
    template = {"w": np.zeros(3)}
    np.testing.assert_array_equal(checkpoint.restore(kept, template)["w"], np.arange(3.0))
    np.testing.assert_array_equal(checkpoint.restore(path, template)["w"], np.arange(3.0) + 10)
    checkpoint.keep_copy(path, kept)
    np.testing.assert_array_equal(checkpoint.restore(kept, template)["w"], np.arange(3.0) + 10)
    assert sorted(os.listdir(tmp_path / "snapshots")) == ["k.msgpack"]  # no temporary left


def test_bad_config_values():
  with pytest.raises(ValueError, match="valid agents"):
    TINY.replace(agent="dqn").validate()
  with pytest.raises(ValueError, match="valid tasks"):
    TINY.replace(task="boil_water").validate()
  with pytest.raises(ValueError, match="eval_every"):
    TINY.replace(eval_every=33).validate()
  with pytest.raises(ValueError, match="Unknown TrainConfig field"):
    TINY.replace(learning_rat=1e-3)
  with pytest.raises(ValueError, match="learning_rate must be a positive number, got 0.0"):
    TINY.replace(learning_rate=0.0).validate()
  with pytest.raises(ValueError, match="cell_size must be positive"):
    TINY.replace(cell_size=0.0).validate()
  with pytest.raises(ValueError, match="n_step must be positive"):
    TINY.replace(n_step=0).validate()
  for alpha in (1.0, -0.1, float("nan")):
    with pytest.raises(ValueError, match=r"advantage_learning \(alpha\) must be in \[0, 1\)"):
      TINY.replace(advantage_learning=alpha).validate()
  with pytest.raises(ValueError, match="clip_bootstrap must be True or False"):
    TINY.replace(clip_bootstrap=1).validate()
  with pytest.raises(ValueError, match="priority_exponent must be >= 0"):
    TINY.replace(priority_exponent=-1.0).validate()
  with pytest.raises(ValueError, match=r"importance_exponent_start must be in \[0, 1\]"):
    TINY.replace(importance_exponent_start=2.0).validate()
  with pytest.raises(ValueError, match=r"importance_exponent_end must be in \[0, 1\]"):
    TINY.replace(importance_exponent_end=-0.1).validate()
  with pytest.raises(ValueError, match="Unknown attention_norm 'l2'; valid: none, qk_layer_norm, "
                     "logit_soft_cap"):
    TINY.replace(attention_norm="l2").validate()
  with pytest.raises(ValueError, match="attention_logit_cap must be a positive number, got 0"):
    TINY.replace(attention_logit_cap=0.0).validate()
  with pytest.raises(ValueError, match="Unknown model_kernel 'l1'; valid: dot, cosine"):
    TINY.replace(model_kernel="l1").validate()


@pytest.mark.parametrize("retired_oracle", [False, True])
def test_checkpoint_without_the_priority_or_with_the_oracle_field_restores(
    trainer, tmp_path, retired_oracle):
  # Checkpoints written before ReplayBuffer.priority existed lack its keys (one level
  # down); those written before tag retired-switches hold TrainState.oracle = None (the
  # retired oracle_episodes off): both still load.
  from flax import serialization
  state = jax.jit(trainer.init)(jax.random.key(3))
  assert state.buffer.priority is None and not hasattr(state, "oracle")
  old = serialization.to_state_dict(jax.device_get(checkpoint._keys_to_data(state)))
  del old["buffer"]["priority"], old["buffer"]["max_priority"]
  if retired_oracle:
    old["oracle"] = None
  path = tmp_path / "old.msgpack"
  path.write_bytes(serialization.msgpack_serialize(old))
  restored = checkpoint.restore(str(path), jax.jit(trainer.init)(jax.random.key(99)))
  chex.assert_trees_all_equal(jax.tree.map(np.asarray, restored.params),
                              jax.tree.map(np.asarray, state.params))


# ----------------------------------------------------------------------- launcher
# TINY's values (slot_buckets=1: one compile of the update instead of four).
_LAUNCH_FLAGS = dict(task="make_coffee_nt", agent="roma", setting="paper", checkpoint_every=32,
                     set=["num_envs=2", "collect_steps=16", "updates_per_collect=4",
                          "batch_size=8", "replay_capacity=256", "eval_every=32",
                          "eval_frames=32", "slot_buckets=1"])


def _run_launcher(**flag_values):
  from launch import train as launcher
  run_absl_main(launcher, **flag_values)


def _checkpoint_state(path):
  """The serialized state of a checkpoint file, without its meta (wall clock)."""
  raw = serialization.msgpack_restore(open(path, "rb").read())
  return serialization.msgpack_serialize(raw["state"])


def _rows(logdir):
  with open(os.path.join(logdir, "metrics.csv")) as f:
    return list(csv.DictReader(f))


@pytest.mark.long_running
def test_launcher_writes_metrics_and_resume_matches(tmp_path):
  full = str(tmp_path / "full")
  _run_launcher(logdir=full, total_steps=64, num_seeds=2, keep_checkpoints_from=32,
                **_LAUNCH_FLAGS)
  rows = _rows(full)
  assert {"env_steps", "success_rate", "return", "loss"} <= set(rows[0])
  # One row per evaluation per seed: at 0, 32 and 64 steps for seeds 0 and 1.
  assert [(int(r["env_steps"]), int(r["seed"])) for r in rows] == [
      (0, 0), (0, 1), (32, 0), (32, 1), (64, 0), (64, 1)]
  assert json.load(open(os.path.join(full, "config.json")))["seeds"] == [0, 1]
  # The pre-clip gradient norm is logged once there were updates (none before: NaN).
  assert all(np.isnan(float(r["grad_norm"])) for r in rows[:2])
  assert all(np.isfinite(float(r["grad_norm"])) and float(r["grad_norm"]) > 0 for r in rows[2:])
  assert "intrinsic_reward" not in rows[0]  # curiosity_scale's column, retired
  # A run stopped half way and resumed ends exactly like the uninterrupted one.
  part = str(tmp_path / "part")
  _run_launcher(logdir=part, total_steps=32, num_seeds=2, **_LAUNCH_FLAGS)
  at_32 = _checkpoint_state(os.path.join(part, "checkpoint.msgpack"))
  wall_at_32 = float(_rows(part)[-1]["wall_s"])
  # --resume --logdir alone: the config and seeds come from the run folder.
  _run_launcher(logdir=part, total_steps=64, resume=True)
  drop_wall = lambda rs: [{k: v for k, v in r.items() if k != "wall_s"} for r in rs]
  assert drop_wall(_rows(part)) == drop_wall(rows)
  assert float(_rows(part)[-1]["wall_s"]) > wall_at_32  # the clock continues
  # The same state as the uninterrupted run's, bit for bit (the meta holds wall clocks).
  assert (_checkpoint_state(os.path.join(part, "checkpoint.msgpack"))
          == _checkpoint_state(os.path.join(full, "checkpoint.msgpack")))
  # --keep_checkpoints_from=32 kept the checkpoints at 32 and 64 steps, as they were then.
  snapshots = os.path.join(full, "snapshots")
  assert sorted(os.listdir(snapshots)) == ["checkpoint_32.msgpack", "checkpoint_64.msgpack"]
  assert _checkpoint_state(os.path.join(snapshots, "checkpoint_32.msgpack")) == at_32
  assert (open(os.path.join(snapshots, "checkpoint_64.msgpack"), "rb").read()
          == open(os.path.join(full, "checkpoint.msgpack"), "rb").read())
  assert not os.path.exists(os.path.join(part, "snapshots"))  # off by default


def test_resumed_metrics_log_keeps_rows_written_before_a_column_existed(tmp_path):
  # A metrics.csv from before grad_norm existed, with the retired intrinsic_reward column:
  # resuming keeps its rows up to the checkpoint (blank in the new column, without the
  # retired one) under the current header.
  from launch.runner import CSV_COLUMNS, MetricsLog
  old_columns = [c for c in CSV_COLUMNS if c != "grad_norm"] + ["intrinsic_reward"]
  path = tmp_path / "metrics.csv"
  with open(path, "w", newline="") as f:
    w = csv.DictWriter(f, fieldnames=old_columns)
    w.writeheader()
    for steps in (0, 32, 64):
      w.writerow(dict.fromkeys(old_columns, "0.5") | {"env_steps": steps})
  log = MetricsLog(str(path), resume_from_steps=32)
  log.append([dict.fromkeys(CSV_COLUMNS, "0.25") | {"env_steps": 64}])
  with open(path) as f:
    reader = csv.DictReader(f)
    rows = list(reader)
  assert tuple(reader.fieldnames) == CSV_COLUMNS
  assert [int(r["env_steps"]) for r in rows] == [0, 32, 64]
  assert [r["grad_norm"] for r in rows] == ["", "", "0.25"]
  assert rows[1]["success_rate"] == "0.5" and rows[2]["success_rate"] == "0.25"


def test_launcher_setting_flag_and_flags_over_it():
  from absl import flags
  from absl.testing import flagsaver
  from launch import train as launcher
  from roma_jax import settings
  flags.FLAGS.unparse_flags()
  flags.FLAGS(["launch.train"])
  with flagsaver.flagsaver(setting="shared_1000", task="fill_cup", agent="roma",
                           set=["learning_rate=2e-4"]):
    config = launcher.config_from_flags()
  assert config == settings.make_config("shared_1000", task="fill_cup", agent="roma",
                                        learning_rate=2e-4)
  assert config.updates_per_collect == 1000 and config.learning_rate == 2e-4
  with flagsaver.flagsaver(task="fill_cup", setting="paper"):  # the defaults
    assert launcher.config_from_flags() == train.TrainConfig(task="fill_cup")
  # No --setting: shared_2000, the setting that learns.
  with flagsaver.flagsaver(task="toast_bread"):
    assert launcher.config_from_flags() == settings.make_config("shared_2000",
                                                                task="toast_bread")


@pytest.mark.parametrize("args, message", [
    (["--agent=dqn"], "roma"),
    (["--task=boil_water"], "toast_bread"),
    (["--preset=huge"], "paper"),
    (["--setting=tuned"], "paper, shared, shared_1000, shared_2000, quick"),
    (["--num_seeds=0"], "num_seeds"),
    (["--set=object_norm=l2"], "git checkout retired-switches"),
    (["--set=attention_norm=l2"], "logit_soft_cap"),
    (["--set=attention_logit_cap=-1"], "attention_logit_cap must be a positive number"),
    (["--set=model_kernel=l1"], "cosine"),
    (["--set=learning_rate_end=0"], "learning_rate_end=0 is a retired switch"),
    (["--agent=gt", "--set=curiosity_scale=0.1"], "git checkout retired-switches"),
])
def test_launcher_rejects_bad_flags(args, message, tmp_path):
  out = subprocess.run([sys.executable, "-m", "launch.train", f"--logdir={tmp_path}"] + args,
                       capture_output=True, text=True, timeout=120,
                       cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
  assert out.returncode != 0
  assert message in out.stderr + out.stdout


_SHARDED_SCRIPT = r"""
import jax, jax.numpy as jnp, numpy as np, chex
from roma_jax import train
assert len(jax.devices()) == 2, jax.devices()
# 2 slot widths: the update's lax.switch inside shard_map, at half the default 4's branches.
config = train.TrainConfig(task="make_coffee_nt", agent="rodqn", num_envs=2, collect_steps=8,
                           updates_per_collect=2, batch_size=4, replay_capacity=64,
                           eval_every=16, eval_frames=16, total_steps=32, slot_buckets=2)
trainer = train.make_train(config)
keys = jax.vmap(jax.random.key)(jnp.arange(2, dtype=jnp.uint32))
state = jax.jit(jax.vmap(trainer.init))(keys)
sharded = train.shard_over_seeds(state, 2)
step = jax.jit(train.map_seeds(trainer.train_step))
sharded, _ = step(sharded)
plain, _ = step(state)
leaf = jax.tree.leaves(sharded.params)[0]
assert len(leaf.sharding.device_set) == 2, leaf.sharding
chex.assert_trees_all_close(jax.device_get(sharded.params), jax.device_get(plain.params),
                            rtol=1e-2, atol=5e-4)
print("SHARDED_OK")
"""


@pytest.mark.long_running
def test_seed_axis_shards_over_devices():
  """With 2 (forced host) devices the seed axis is split across them, same results."""
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
  out = subprocess.run([sys.executable, "-c", _SHARDED_SCRIPT], capture_output=True, text=True,
                       timeout=600, env=env)
  assert "SHARDED_OK" in out.stdout, out.stderr[-3000:]


def test_positive_match_rates_use_object_indices():
  # Batch of 1, 3 slots. Anchor 0 (object 7) -> positive slot 1 holding object 7: a match.
  # Anchor 1 (object 4) -> slot 0 (object 9) while object 4 is gone at t+1: no match and not
  # counted among the still-visible. Slot 2 is not an anchor (-1).
  positive_index = jnp.array([[1, 0, -1]])
  object_index = jnp.array([[7, 4, 2]])
  next_object_index = jnp.array([[9, 7, -1]])
  rates = learner.positive_match_rates(positive_index, object_index, next_object_index)
  np.testing.assert_allclose(rates["positive_match"], 0.5)
  np.testing.assert_allclose(rates["positive_match_visible"], 1.0)
  # The same anchors with object 4 still in view (slot 2) but not chosen: 1 of 2 visible.
  rates = learner.positive_match_rates(positive_index, object_index, jnp.array([[9, 7, 4]]))
  np.testing.assert_allclose(rates["positive_match_visible"], 0.5)



@pytest.mark.long_running
def test_training_lifts_success_above_random_on_an_nt_task():
  """Behaviour: the gt agent learns toast_bread_nt (no transport) within 40K samples,
  well above the random policy's success rate; both are measured here.

  The paper's protocol except the budget and target smoothing 0.005: with Table 3's
  0.00067 the run learns more slowly and later collapses
  (docs/notebook/notebook.md). Two seeds are trained together (vmapped) and
  their mean is checked, because when a single seed first sees the reward is luck.
  The update runs at every slot (slot_buckets=1, compute only): one compile of it, not
  four. On the 2-core AMD EPYC: random 0.165, trained 0.475 at 40K (0.632 at 50K; 0.396 at
  40K with the 4 default widths' float rounding); with learning_rate 1e-9, 0.016."""
  # 20K evaluation frames (40 episodes per seed) so that the rates are not too coarse.
  config = train.TrainConfig(task="toast_bread_nt", agent="gt", total_steps=40_000,
                             learning_rate=1e-4, target_smoothing=0.005, eval_frames=20_000,
                             slot_buckets=1)
  trainer = train.make_train(config)
  keys = jax.vmap(jax.random.key)(jnp.arange(2, dtype=jnp.uint32))
  eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
  state = jax.jit(jax.vmap(trainer.init))(keys)
  # One compilation for both: epsilon 1 (the random policy) and the protocol's 0.1.
  evaluate = jax.jit(jax.vmap(trainer.evaluate, in_axes=(0, 0, None)))
  random_rate = float(jnp.mean(evaluate(state, eval_keys, jnp.float32(1.0))["success_rate"]))
  step = jax.jit(train.map_seeds(trainer.train_step), donate_argnums=0)
  for _ in range(config.num_train_steps):
    state, _ = step(state)
  trained = evaluate(state, eval_keys, jnp.float32(config.eval_epsilon))["success_rate"]
  trained_rate = float(jnp.mean(trained))
  print(f"success rate: random {random_rate:.3f}, trained {trained_rate:.3f} (per seed "
        f"{np.asarray(trained).round(3).tolist()})")
  assert trained_rate >= max(0.15, random_rate + 0.1), (random_rate, trained_rate)
