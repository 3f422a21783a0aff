"""Named hyperparameter settings: the TrainConfig overrides behind the README's results.

A setting is a set of TrainConfig field values over the defaults, which are the paper's
(Table 3 and C.1, with AGENT.md's resolutions). The launchers take `--setting=<name>` and
apply their own flags (`--set=key=value`, `--learning_rate=...`) on top, so

    python -m launch.experiment --setting=shared_1000 --tasks=cook_potato --agents=gt,roma

builds the same TrainConfigs as the README's `# §72-73` commands with all their `--set`s.

  paper        TrainConfig's defaults: the paper's DQN (uniform replay, 1-step targets,
               epsilon annealed over 500K samples, lr 1.8e-5), m = 500 updates per
               collection, the dot-product kernel at Table 3's tau and beta.
  shared       one DQN setting shared by every agent, as the paper's protocol has it: gt's
               best toast_bread setting (results/investigation/learning.md sec. 67), beyond
               the paper in six ways (prioritized replay with the IS exponent held at 0.4,
               5-step targets, epsilon annealed over 1M samples, advantage learning at 0.5,
               the bootstrap clip, soft-capped attention logits) and at lr 1e-4 and
               eta_2 1e-3. roma adds its object-model settings (the cosine kernel, tau 0.1,
               beta 0.03: sec. 18-19 and 65); gt and rodqn have no object model.
  shared_1000  `shared` with 1000 updates per collection instead of 500 (sec. 72-76).
  shared_2000  `shared` with 2000 updates per collection (sec. 81-109): the README's current
               setting, where gt and roma meet issue 4's targets. Its runs were launched as
               `--setting=shared_1000 --set=updates_per_collect=2000`, the same TrainConfig.
"""
from __future__ import annotations

from roma_jax.train import TrainConfig

# Beyond the paper in six ways, and lr 1e-4 (in Table 3's range), eta_2 1e-3 (sec. 67).
_SHARED_DQN = dict(
    prioritized_replay=True, importance_exponent_end=0.4, learning_rate=1e-4, n_step=5,
    epsilon_decay_steps=1_000_000, advantage_learning=0.5, clip_bootstrap=True,
    target_smoothing=1e-3, attention_norm="logit_soft_cap", attention_logit_cap=15.0)
# eq. 14 with unit vectors (App. C.2's alternative) wants a larger tau (sec. 17-19).
_ROMA_OBJECT_MODEL = dict(model_kernel="cosine", model_tau=0.1, model_beta=0.03)

_DQN = {"paper": {}, "shared": _SHARED_DQN,
        "shared_1000": {**_SHARED_DQN, "updates_per_collect": 1000},
        "shared_2000": {**_SHARED_DQN, "updates_per_collect": 2000}}
SETTING_NAMES = tuple(_DQN)


def setting_overrides(setting: str, agent: str) -> dict:
  """The TrainConfig fields `setting` sets for `agent` (a new dict; {} for "paper")."""
  if setting not in _DQN:
    raise ValueError(f"Unknown setting {setting!r}; valid settings: {', '.join(SETTING_NAMES)}")
  # Every setting but the paper's gives roma the same object model; gt and rodqn have none.
  extra = _ROMA_OBJECT_MODEL if agent == "roma" and setting != "paper" else {}
  return {**_DQN[setting], **extra}


def make_config(setting: str = "paper", **fields) -> TrainConfig:
  """TrainConfig(**fields) over the setting's values: `fields` win where both set a field.

  The agent (fields["agent"], else TrainConfig's default) picks the object-model part.
  """
  agent = fields.get("agent", TrainConfig.agent)
  return TrainConfig(**{**setting_overrides(setting, agent), **fields})
