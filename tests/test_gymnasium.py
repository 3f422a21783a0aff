"""Gymnasium adapters: registration, check_env, spaces, terminated/truncated, vector env,
seeding, errors and rendering. Every env uses max_steps=3 so that one compiled config
(shared by all tasks) serves most tests."""
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers.vector import DictInfoToList

import roma_jax
from roma_jax.env import gym_adapter
from roma_jax.env.objects import Nav
from roma_jax.env.objects import ObjType as T
from roma_jax.env.tasks import TASK_NAMES

ID = "roma_jax/toast_bread-v0"
SMALL = dict(max_steps=3)
ROTATE = int(Nav.RotateRight)


def _assert_obs_matches(obs, space):
  assert isinstance(obs, dict) and set(obs) == set(space.spaces)
  for k, v in obs.items():
    assert isinstance(v, np.ndarray), k
    assert v.dtype == space[k].dtype and v.shape == space[k].shape, (k, v.dtype, v.shape)
  assert obs in space


def _no_gym_warnings(fn):
  with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    fn()
  msgs = [str(w.message) for w in caught if "WARN" in str(w.message)]  # gymnasium.logger
  assert not msgs, msgs


def test_every_task_registered():
  ids = roma_jax.register_envs()  # re-registration is a harmless no-op
  assert ids == [f"roma_jax/{t}-v0" for t in TASK_NAMES]
  for task in TASK_NAMES:
    spec = gymnasium.spec(f"roma_jax/{task}-v0")
    assert spec.entry_point == "roma_jax.env.gym_adapter:GridKitchenGymEnv"
    assert spec.vector_entry_point == "roma_jax.env.gym_adapter:GridKitchenVectorEnv"
    assert spec.kwargs == {"task": task}
    assert spec.max_episode_steps is None


@pytest.mark.parametrize("task,overrides", [("toast_bread", SMALL),
                                            ("make_coffee", dict(SMALL, pixels=False)),
                                            ("fill_cup", dict(SMALL, preset="varied"))])
def test_check_env(task, overrides):
  env = gymnasium.make(f"roma_jax/{task}-v0", **overrides)
  _no_gym_warnings(lambda: check_env(env.unwrapped))
  env.close()


def test_spaces_match_observations():
  env = gymnasium.make(ID, **SMALL)
  space = env.observation_space
  assert set(space.spaces) == {"ego", "patches", "patch_mask", "loc", "gt_features",
                               "object_index"}
  cfg = env.unwrapped.config
  assert space["ego"].shape == (cfg.ego_size, cfg.ego_size, 1)
  assert space["patches"].shape == (cfg.max_visible, cfg.patch_size, cfg.patch_size, 1)
  assert space["object_index"].high.max() == cfg.num_objects - 1
  assert env.action_space == gymnasium.spaces.Discrete(cfg.num_actions)
  obs, info = env.reset(seed=0)
  _assert_obs_matches(obs, space)
  assert set(info) == {"success", "action_ok"}
  env.action_space.seed(0)
  for _ in range(3):
    obs, reward, term, trunc, info = env.step(env.action_space.sample())
    _assert_obs_matches(obs, space)
    assert type(reward) is float and type(term) is bool and type(trunc) is bool
    assert type(info["success"]) is bool and type(info["action_ok"]) is bool
  # Symbolic fast path: no ego / patches keys.
  sym = gymnasium.make("roma_jax/make_coffee-v0", pixels=False, **SMALL)
  assert set(sym.observation_space.spaces) == {"patch_mask", "loc", "gt_features",
                                               "object_index"}
  _assert_obs_matches(sym.reset(seed=1)[0], sym.observation_space)


def test_truncated_and_terminated_kept_apart():
  env = gymnasium.make(ID, **SMALL)
  env.reset(seed=0)
  for t in range(1, 4):
    _, reward, term, trunc, info = env.step(ROTATE)
    assert term is False and info["success"] is False and reward < 0
    assert trunc is (t == 3), t
  # Success on the last allowed step: terminated, not truncated.
  env.reset(seed=0)
  env.step(ROTATE)
  env.step(ROTATE)
  base = env.unwrapped
  o = base._state.objects
  toasted = o.cooked | (o.obj_type == int(T.BreadSliced))  # make the predicate hold
  base._state = base._state.replace(objects=o.replace(cooked=toasted))
  _, reward, term, trunc, info = env.step(ROTATE)
  assert term is True and trunc is False and info["success"] is True and reward == 1.0


def test_seeding_deterministic():
  env = gymnasium.make(ID, **SMALL)
  a, _ = env.reset(seed=7)
  a1 = env.step(ROTATE)[0]
  b, _ = env.reset(seed=7)
  b1 = env.step(ROTATE)[0]
  for k in a:
    np.testing.assert_array_equal(a[k], b[k])
    np.testing.assert_array_equal(a1[k], b1[k])
  # Unseeded resets continue the seeded stream deterministically; seeds spread spawns.
  env.reset(seed=7)
  c = env.reset()[0]
  env.reset(seed=7)
  np.testing.assert_array_equal(env.reset()[0]["loc"], c["loc"])
  locs = {tuple(env.reset(seed=s)[0]["loc"]) for s in range(6)}
  assert len(locs) > 1


def test_vector_env_autoreset_and_final_obs():
  envs = gymnasium.make_vec(ID, num_envs=3, vectorization_mode="vector_entry_point", **SMALL)
  assert isinstance(envs, gym_adapter.GridKitchenVectorEnv)
  assert envs.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
  n_act = envs.unwrapped.config.num_actions
  assert envs.single_action_space == gymnasium.spaces.Discrete(n_act)
  assert envs.action_space == gymnasium.spaces.MultiDiscrete([n_act] * 3)
  assert envs.observation_space == gymnasium.vector.utils.batch_space(
      envs.single_observation_space, 3)
  obs, _ = envs.reset(seed=3)
  _assert_obs_matches(obs, envs.observation_space)
  assert len({tuple(r) for r in obs["loc"]}) > 1  # per-env keys differ
  actions = np.full(3, ROTATE)
  for t in range(1, 4):
    obs, rew, term, trunc, info = envs.step(actions)
    _assert_obs_matches(obs, envs.observation_space)
    assert rew.shape == term.shape == trunc.shape == (3,)
    assert not term.any() and info["success"].shape == (3,)
    if t < 3:
      assert not trunc.any() and "final_obs" not in info
  assert trunc.all()
  assert info["_final_obs"].all() and info["_final_info"].all()
  for i in range(3):
    final = info["final_obs"][i]
    _assert_obs_matches(final, envs.single_observation_space)
    assert final["loc"][4] == 270.0          # true s_{t+1}: rotated right three times
    assert obs["loc"][i][4] == 0.0           # next episode's first obs: facing North
    for k in final:
      np.testing.assert_array_equal(info["final_obs_batch"][k][i], final[k])
  # The new episodes run on; gymnasium's info helpers understand the info layout.
  obs, _, term, trunc, info = envs.step(actions)
  assert not (term | trunc).any() and "final_obs" not in info
  listed = DictInfoToList(envs)._convert_info_to_list(info)
  assert len(listed) == 3 and set(listed[0]) == {"success", "action_ok"}


def test_sync_vectorization_of_the_single_env():
  envs = gymnasium.make_vec(ID, num_envs=2, vectorization_mode="sync", **SMALL)
  obs, _ = envs.reset(seed=0)
  assert obs in envs.observation_space
  obs, *_ = envs.step(envs.action_space.sample())
  assert obs in envs.observation_space
  envs.close()


def test_vector_env_seeding():
  make = lambda: gymnasium.make_vec(ID, num_envs=3, vectorization_mode="vector_entry_point",
                                    **SMALL)
  e1, e2 = make(), make()
  o1, _ = e1.reset(seed=11)
  o2, _ = e2.reset(seed=11)
  acts = np.array([0, ROTATE, 9])
  s1, s2 = e1.step(acts)[0], e2.step(acts)[0]
  for k in o1:
    np.testing.assert_array_equal(o1[k], o2[k])
    np.testing.assert_array_equal(s1[k], s2[k])
  with pytest.raises(ValueError):  # out of the action space
    e1.step(np.array([0, 0, e1.unwrapped.config.num_actions]))


def test_unknown_task_errors_list_valid_names():
  with pytest.raises(gymnasium.error.Error):
    gymnasium.make("roma_jax/no_such_task-v0")
  for build in (lambda: gymnasium.make(ID, task="no_such_task"),
                lambda: gymnasium.make_vec(ID, num_envs=2, task="no_such_task",
                                           vectorization_mode="vector_entry_point"),
                lambda: gym_adapter.GridKitchenGymEnv(task="no_such_task")):
    with pytest.raises(ValueError, match="no_such_task") as err:
      build()
    assert all(t in str(err.value) for t in TASK_NAMES)
  with pytest.raises(ValueError, match="valid fields"):
    gymnasium.make(ID, not_a_field=1)


def test_render_rgb():
  env = gymnasium.make(ID, render_mode="rgb_array", **SMALL)
  env.reset(seed=0)
  frame = env.render()
  assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
  assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 0 and frame.shape[1] > 0
  envs = gymnasium.make_vec(ID, num_envs=3, vectorization_mode="vector_entry_point",
                            render_mode="rgb_array", **SMALL)
  envs.reset(seed=0)
  frames = envs.render()
  assert len(frames) == 3 and all(f.shape == frame.shape and f.dtype == np.uint8
                                  for f in frames)
