"""TrainConfig, the named settings and the names they are checked against. No jax import.

One copy of every hyperparameter: a TrainConfig field whose `help` (field metadata) says
what it is, its unit and its source (paper table, equation or appendix; "beyond the paper"
marks a departure, each explained in docs/departures.md). TrainConfig's defaults are the
paper's (Table 3 and C.1). A setting is a small set of differences from them:

  paper        Table 3's values exactly (the defaults).
  shared       one DQN setting for every agent (the paper's protocol), gt's best on toast_bread.
  shared_1000  shared with 1000 updates per collection.
  shared_2000  shared with 2000 updates per collection: the launchers' default, the README's.
  quick        shared_2000 for 15K samples, evaluated every 5K: a first look in minutes.

Every setting but paper gives roma its object model (cosine kernel, tau 0.1, beta 0.03).
`parse_set(["gamma=0.9", ...])` turns the launchers' `--set key=value` into typed fields.
`config_from_record(fields)` reads a saved config back (a seed json, a run's config.json);
the switches retired to git tag `retired-switches` (RETIRED_DEFAULTS) load at their old
default only.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
import typing
from typing import Optional

# The names validate() accepts. The modules that implement them hold the same tuples
# (tests/test_config.py checks that they agree); these are importable without jax.
AGENTS = ("roma", "rodqn", "gt")                                # agent.networks.AGENTS
PRESETS = ("cpu", "paper", "varied")                          # env.PRESETS, NETWORK_PRESETS
ATTENTION_NORMS = ("none", "qk_layer_norm", "logit_soft_cap")   # agent.networks
MODEL_KERNELS = ("dot", "cosine")                               # agent.objectives
TASK_NAMES = (                                                  # env.tasks.TASK_NAMES
    "make_coffee", "clean_bowl", "tomato_in_garbage", "lettuce_in_fridge", "slice_bread",
    "slice_lettuce_tomato", "slice_lettuce_apple_potato", "cook_potato", "fill_cup",
    "toast_bread", "apple_on_plate_table", "make_salad", "make_coffee_nt", "slice_bread_nt",
    "cook_potato_nt", "fill_cup_nt", "toast_bread_nt", "fill_cup_far")


def _f(default, help_text: str):
  """A dataclass field with its one-line help (read by `--set` and `field_help`)."""
  return dataclasses.field(default=default, metadata={"help": help_text})


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """Everything a run depends on; the defaults are the paper's (Table 3, App. C.1)."""
  task: str = _f("toast_bread", "Grid Kitchen task (TASK_NAMES)")
  agent: str = _f("roma", "roma | rodqn | gt (sec. 5.1)")
  preset: str = _f("cpu", "env and network sizes: cpu | paper | varied (16x16 varied patches)")
  randomize_layout: bool = _f(False, "random object placements every episode")
  num_envs: int = _f(10, "parallel environments per seed (C.1)")
  collect_steps: int = _f(500, "steps per env per collection: T = num_envs x this (C.1)")
  total_steps: int = _f(500_000, "environment samples per seed")
  updates_per_collect: int = _f(500, "m, gradient steps per collection (not in the paper)")
  batch_size: int = _f(50, "replay batch size (Table 3)")
  replay_capacity: int = _f(200_000, "replay capacity, transitions (Table 3)")
  learning_rate: float = _f(1.8e-5, "AdamW learning rate (Table 3; C.1 says 1e-3)")
  weight_decay: float = _f(1e-2, "AdamW weight decay (Table 3)")
  adam_b1: float = _f(0.9, "AdamW beta_1 (Table 3)")
  adam_b2: float = _f(0.999, "AdamW beta_2 (Table 3)")
  adam_eps: float = _f(1e-8, "AdamW epsilon (optax's default; not in the paper)")
  max_grad_norm: float = _f(0.076, "global-norm gradient clip (Table 3)")
  gamma: float = _f(0.99, "discount, in (0, 1] (Table 3)")
  target_smoothing: float = _f(0.00067, "eta_2, soft target update per step (Table 3)")
  epsilon_start: float = _f(1.0, "exploration epsilon at 0 samples (Table 3)")
  epsilon_end: float = _f(0.1, "exploration epsilon after the decay (Table 3)")
  epsilon_decay_steps: int = _f(500_000, "samples of the linear epsilon decay (Table 3)")
  eval_epsilon: float = _f(0.1, "evaluation epsilon (sec. 5.2)")
  eval_every: int = _f(25_000, "samples between evaluations (a multiple of T)")
  eval_frames: int = _f(5_000, "frames per evaluation (sec. 5.2)")
  model_tau: float = _f(8.75e-5, "object-model temperature tau, eq. 14 (Table 3)")
  model_clip: Optional[float] = _f(85.0, "object-model clip m, eq. 12; none = off (Table 3)")
  model_negatives: int = _f(20, "negatives per anchor, eq. 12 (Table 3)")
  model_beta: float = _f(1e-3, "beta, object-model loss weight in eq. 9 (Table 3)")
  model_kernel: str = _f("dot", "eq. 14's kernel: dot (paper) | cosine (App. C.2)")
  max_episode_steps: int = _f(500, "episode time limit, steps (C.1)")
  cell_size: float = _f(0.25, "metres per grid cell (AI2-THOR's step)")
  n_step: int = _f(1, "DQN target length; 1 = eq. 1 (beyond paper)")
  slot_buckets: int = _f(4, "patch-slot widths an update may run at; 1 = all (compute only)")
  advantage_learning: float = _f(0.0, "advantage learning alpha in [0, 1); 0 = eq. 1 "
                                 "(beyond paper)")
  clip_bootstrap: bool = _f(False, "clip the bootstrap to the return range [-4, 1] "
                            "(beyond paper)")
  prioritized_replay: bool = _f(False, "proportional prioritized replay (beyond paper)")
  priority_exponent: float = _f(0.6, "prioritized replay's alpha, >= 0 (Schaul et al.)")
  importance_exponent_start: float = _f(0.4, "IS exponent at 0 samples, in [0, 1]")
  importance_exponent_end: float = _f(1.0, "IS exponent at total_steps, in [0, 1]")
  attention_norm: str = _f("none", "none (paper) | qk_layer_norm | logit_soft_cap")
  attention_logit_cap: float = _f(15.0, "cap of attention_norm=logit_soft_cap, > 0")

  @property
  def samples_per_step(self) -> int:
    return self.num_envs * self.collect_steps

  @property
  def num_train_steps(self) -> int:
    return -(-self.total_steps // self.samples_per_step)

  @property
  def num_updates(self) -> int:
    return self.num_train_steps * self.updates_per_collect

  def replace(self, **kw) -> "TrainConfig":
    """dataclasses.replace that names unknown fields and lists the valid ones."""
    unknown = sorted(set(kw) - set(FIELD_NAMES))
    if unknown:
      raise ValueError(f"Unknown TrainConfig field(s) {unknown}; valid fields: "
                       f"{sorted(FIELD_NAMES)}")
    return dataclasses.replace(self, **kw)

  def validate(self) -> "TrainConfig":
    """Returns self, or raises ValueError (one line naming the field and valid values)."""
    _check_types(self)
    _choice("task", self.task, TASK_NAMES, "tasks")
    _choice("agent", self.agent, AGENTS, "agents")
    _choice("preset", self.preset, PRESETS, "presets")
    for name in ("num_envs", "collect_steps", "total_steps", "updates_per_collect",
                 "batch_size", "n_step", "replay_capacity", "eval_every", "eval_frames",
                 "max_episode_steps", "model_negatives", "slot_buckets"):
      if getattr(self, name) <= 0:
        raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
    if self.eval_every % self.samples_per_step:
      raise ValueError(f"eval_every={self.eval_every} must be a multiple of num_envs x "
                       f"collect_steps = {self.samples_per_step}")
    if self.replay_capacity < self.samples_per_step:
      raise ValueError(f"replay_capacity={self.replay_capacity} < samples per collection "
                       f"({self.samples_per_step})")
    if not (math.isfinite(self.learning_rate) and self.learning_rate > 0.0):
      raise ValueError(f"learning_rate must be a positive number, got {self.learning_rate}")
    if not (math.isfinite(self.gamma) and 0.0 < self.gamma <= 1.0):
      raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
    for name in ("target_smoothing",):
      if not 0.0 < getattr(self, name) <= 1.0:
        raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)}")
    for name in ("epsilon_start", "epsilon_end", "eval_epsilon",
                 "importance_exponent_start", "importance_exponent_end"):
      if not 0.0 <= getattr(self, name) <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
    if self.epsilon_decay_steps < 0:
      raise ValueError(f"epsilon_decay_steps must be >= 0 samples, got "
                       f"{self.epsilon_decay_steps}")
    if not (math.isfinite(self.cell_size) and self.cell_size > 0.0):
      raise ValueError(f"cell_size must be positive (metres), got {self.cell_size}")
    for name in ("max_grad_norm", "model_tau", "attention_logit_cap"):
      value = getattr(self, name)
      if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a positive number, got {value}")
    for name in ("weight_decay", "model_beta", "priority_exponent"):
      value = getattr(self, name)
      if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be >= 0, got {value}")
    _choice("attention_norm", self.attention_norm, ATTENTION_NORMS)
    _choice("model_kernel", self.model_kernel, MODEL_KERNELS)
    if not (math.isfinite(self.advantage_learning) and 0.0 <= self.advantage_learning < 1.0):
      raise ValueError(f"advantage_learning (alpha) must be in [0, 1), got "
                       f"{self.advantage_learning}")
    return self


FIELD_NAMES = tuple(f.name for f in dataclasses.fields(TrainConfig))
_HINTS = typing.get_type_hints(TrainConfig)

# ---------------------------------------------------------------------------- retired
# Switches no setting used (0-10 of 492 committed seeds), removed from TrainConfig; their
# code lives at git tag `retired-switches` (commit 855beee). field -> its old (paper)
# default: a saved record or a `--set` at that value means the switch was off.
RETIRED_DEFAULTS = {
    "learning_rate_end": None,
    "model_target_gradient": True,
    "oracle_episodes": 0.0,
    "q_init": 0.0,
    "advantage_learning_from": 0,
    "clip_advantage_term": False,
    "object_norm": "none",
    "curiosity_scale": 0.0,
}


def retired_message(field: str, value) -> str:
  """The one-line error for a retired switch used at a value other than its default."""
  return (f"{field}={value!r} is a retired switch (removed from TrainConfig); to run this "
          f"config, `git checkout retired-switches`")


def _is_retired_default(value, default) -> bool:
  if default is None:
    return value is None
  if isinstance(default, bool):
    return isinstance(value, bool) and value == default
  if isinstance(default, str):
    return value == default
  return (isinstance(value, numbers.Real) and not isinstance(value, bool)
          and value == default)


def _drop_retired(fields: dict) -> dict:
  """`fields` less the retired switches at their old default; ValueError for any other."""
  for name, value in fields.items():
    if name in RETIRED_DEFAULTS and not _is_retired_default(value, RETIRED_DEFAULTS[name]):
      raise ValueError(retired_message(name, value))
  return {k: v for k, v in fields.items() if k not in RETIRED_DEFAULTS}


def config_from_record(fields: dict) -> TrainConfig:
  """The TrainConfig of a saved record (a seed json's "config", a run's config.json).

  Retired switches at their old default are dropped; one set to another value raises
  ValueError (one line: the field, its value and `git checkout retired-switches`). Other
  unknown fields raise as TrainConfig.replace does.
  """
  return TrainConfig().replace(**_drop_retired(dict(fields)))


def field_help() -> dict:
  """{field: 'type, default: help'} for every TrainConfig field, in declaration order."""
  out = {}
  for f in dataclasses.fields(TrainConfig):
    tp = _type_name(_HINTS[f.name])
    out[f.name] = f"({tp}, default {f.default!r}) {f.metadata.get('help', '')}"
  return out


def _type_name(tp) -> str:
  if typing.get_origin(tp) is typing.Union:
    return "Optional[" + _type_name(next(a for a in typing.get_args(tp)
                                         if a is not type(None))) + "]"
  return getattr(tp, "__name__", str(tp))


def _choice(name, value, valid, plural=None):
  if value not in valid:
    label = f"valid {plural}" if plural else "valid"
    raise ValueError(f"Unknown {name} {value!r}; {label}: {', '.join(valid)}")


def _check_types(config) -> None:
  """Field values of the declared type (an int where a float is declared is fine)."""
  for name in FIELD_NAMES:
    tp, value = _HINTS[name], getattr(config, name)
    if typing.get_origin(tp) is typing.Union:
      if value is None:
        continue
      tp = next(a for a in typing.get_args(tp) if a is not type(None))
    is_bool = type(value).__name__ in ("bool", "bool_")  # numpy's too, without numpy
    ok = (is_bool if tp is bool
          else isinstance(value, numbers.Integral) and not is_bool if tp is int
          else isinstance(value, numbers.Real) and not is_bool if tp is float
          else isinstance(value, tp))
    if not ok and tp is bool:
      raise ValueError(f"{name} must be True or False, got {value!r}")
    if not ok:
      raise ValueError(f"{name} must be {_type_name(_HINTS[name])}, got {value!r}")


# ---------------------------------------------------------------------------- settings
# name -> (one-line reason, the fields it changes from TrainConfig's defaults).
_SHARED = dict(
    prioritized_replay=True, importance_exponent_end=0.4, learning_rate=1e-4, n_step=5,
    epsilon_decay_steps=1_000_000, advantage_learning=0.5, clip_bootstrap=True,
    target_smoothing=1e-3, attention_norm="logit_soft_cap", attention_logit_cap=15.0)
SETTINGS = {
    "paper": ("Table 3 exactly (the defaults); reaches 0% on the transport tasks", {}),
    "shared": ("one DQN setting for all agents: gt's best on toast_bread (6 departures)",
               _SHARED),
    "shared_1000": ("shared with twice the updates per collection",
                    {**_SHARED, "updates_per_collect": 1000}),
    "shared_2000": ("shared with 4x the updates: the default, the README's results",
                    {**_SHARED, "updates_per_collect": 2000}),
    "quick": ("shared_2000 for 15K samples, evaluated every 5K: a first look in minutes",
              {**_SHARED, "updates_per_collect": 2000, "total_steps": 15_000,
               "eval_every": 5_000}),
}
# eq. 14 with unit vectors (App. C.2's alternative) wants a larger tau: roma's object model
# in every setting but paper's (gt and rodqn have none).
ROMA_OBJECT_MODEL = dict(model_kernel="cosine", model_tau=0.1, model_beta=0.03)
SETTING_NAMES = tuple(SETTINGS)
DEFAULT_SETTING = "shared_2000"


def setting_overrides(setting: str, agent: str) -> dict:
  """The TrainConfig fields `setting` sets for `agent` (a new dict; {} for "paper")."""
  if setting not in SETTINGS:
    raise ValueError(f"Unknown setting {setting!r}; valid settings: {', '.join(SETTING_NAMES)}")
  extra = ROMA_OBJECT_MODEL if agent == "roma" and setting != "paper" else {}
  return {**SETTINGS[setting][1], **extra}


def make_config(setting: str = "paper", **fields) -> TrainConfig:
  """TrainConfig(**fields) over the setting's values: `fields` win where both set a field.

  The agent (fields["agent"], else TrainConfig's default) picks the object-model part.
  """
  agent = fields.get("agent", TrainConfig.agent)
  return TrainConfig(**{**setting_overrides(setting, agent), **fields})


# ---------------------------------------------------------------------------- --set
_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def parse_value(field: str, text: str):
  """`text` as TrainConfig.<field>'s type: bool (true/false/1/0/yes/no/on/off), int (5e4
  when whole), float, str; Optional fields take "none". Raises ValueError (one line)."""
  if field not in _HINTS:
    raise ValueError(unknown_field_message(field))
  tp = _HINTS[field]
  if typing.get_origin(tp) is typing.Union:  # Optional[X]
    if text.lower() in ("none", "null"):
      return None
    tp = next(a for a in typing.get_args(tp) if a is not type(None))
  if tp is bool:
    if text.lower() in _TRUE + _FALSE:
      return text.lower() in _TRUE
    raise ValueError(f"--set {field}={text}: expected true or false")
  if tp is int:
    try:
      return int(text)
    except ValueError:
      try:
        value = float(text)
      except ValueError:
        value = None
      if value is None or not math.isfinite(value) or not value.is_integer():
        raise ValueError(f"--set {field}={text}: expected an integer") from None
      return int(value)
  if tp is float:
    try:
      value = float(text)
    except ValueError:
      raise ValueError(f"--set {field}={text}: expected a number") from None
    if not math.isfinite(value):
      raise ValueError(f"--set {field}={text}: expected a finite number")
    return value
  if not text:
    raise ValueError(f"--set {field}=: expected a value")
  return text


def unknown_field_message(key: str) -> str:
  return (f"--set {key}=...: TrainConfig has no field {key!r}; valid: "
          f"{', '.join(FIELD_NAMES)}")


def parse_set(items, own_flags: Optional[dict] = None) -> dict:
  """['learning_rate=1e-4', ...] -> {'learning_rate': 0.0001}, typed by TrainConfig.

  own_flags: {field: '--flag'} of fields the launcher sets with a flag of their own
  (refused here, naming that flag). Raises ValueError with a one-line message.
  """
  own_flags = own_flags or {}
  overrides = {}
  for item in items:
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key:
      raise ValueError(f"--set {item!r}: expected key=value (fields: see --set=help)")
    if key in own_flags:
      raise ValueError(f"--set {key}=...: use {own_flags[key]} instead")
    if key in RETIRED_DEFAULTS:  # an old command at the switch's default: drop it
      _drop_retired({key: _parse_retired(key, text.strip())})
      continue
    if key not in _HINTS:
      raise ValueError(unknown_field_message(key))
    if key in overrides:
      raise ValueError(f"--set {key}=... is given twice")
    overrides[key] = parse_value(key, text.strip())
  return overrides


def _parse_retired(key: str, text: str):
  """`--set` text of a retired switch, typed as its old default's type could read it."""
  default, low = RETIRED_DEFAULTS[key], text.lower()
  if isinstance(default, str):
    return text
  if low in ("none", "null"):
    return None
  if isinstance(default, bool) and low in _TRUE + _FALSE:
    return low in _TRUE
  for kind in (int, float):
    try:
      return kind(text)
    except ValueError:
      pass
  return text


def format_value(value) -> str:
  """The `--set` text that parses back to `value` (repr for exact floats)."""
  if value is None or isinstance(value, bool):
    return str(value).lower()
  return value if isinstance(value, str) else repr(value)
