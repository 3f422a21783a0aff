"""Train ROMA (or a baseline) on a Grid Kitchen task.

    python -m launch.train --task=toast_bread                 # ROMA, 500K samples, cpu preset
    python -m launch.train --task=fill_cup --agent=gt --num_seeds=3 --logdir=runs/fill_gt
    python -m launch.train --logdir=runs/fill_gt --resume     # continue after a crash
    python -m launch.train --setting=shared_1000 --learning_rate=2e-4  # flags over a setting

Writes <logdir>/metrics.csv (one row per evaluation per seed, appended as it goes),
<logdir>/config.json, checkpoints <logdir>/checkpoint.msgpack (atomically replaced) and,
if tensorboardX is installed (pip install -e ".[tensorboard]"), TensorBoard events.
The loop is launch.runner.run_training (also used by launch/experiment.py).
"""
from __future__ import annotations

from absl import app, flags

# The loop lives in launch/runner.py (no flags there, so other launchers can use it);
# CSV_COLUMNS and MetricsLog stay importable from here.
from launch.runner import AGENTS as _AGENTS, SETTINGS as _SETTINGS, RunSetupError, run_training
from launch.runner import CSV_COLUMNS, MetricsLog  # noqa: F401

FLAGS = flags.FLAGS
flags.DEFINE_string("task", "toast_bread", "Grid Kitchen task (see README).")
flags.DEFINE_enum("agent", "roma", _AGENTS, "Agent: ROMA, Relational Object-DQN, ground truth.")
flags.DEFINE_enum("preset", "cpu", ["cpu", "paper"], "Environment and network sizes.")
flags.DEFINE_enum("setting", "paper", _SETTINGS, "Named hyperparameters (roma_jax.settings) "
                  "that the flags below override: paper (TrainConfig's defaults), shared (one "
                  "DQN setting for every agent, README), shared_1000 or shared_2000 (the same "
                  "with 1000 or 2000 updates per collection; shared_2000 is the README's "
                  "current setting).")
flags.DEFINE_integer("seed", 0, "First seed; seeds are seed .. seed+num_seeds-1.")
flags.DEFINE_integer("num_seeds", 1, "Independent seeds trained together (vmapped).")
flags.DEFINE_integer("total_steps", 500_000, "Environment samples per seed.")
flags.DEFINE_string("logdir", "runs/default", "Where metrics, config and checkpoints go.")
flags.DEFINE_bool("resume", False, "Continue the run in --logdir from its checkpoint.")
flags.DEFINE_integer("checkpoint_every", 100_000, "Environment steps between checkpoints.")
flags.DEFINE_integer("keep_checkpoints_from", None, "Keep every checkpoint from this many "
                     "environment steps on, as <logdir>/snapshots/checkpoint_<steps>.msgpack "
                     "(one checkpoint's size each). Unset: only the latest.")
flags.DEFINE_bool("randomize_layout", False, "Random object placements every episode.")
flags.DEFINE_bool("distributed", False, "Call jax.distributed.initialize() first (multi-host: "
                  "process k trains seeds seed + k*num_seeds ... into <logdir>/process_<k>).")
# Hyperparameter overrides, over --setting's values (Table 3 defaults live in
# roma_jax.train.TrainConfig).
flags.DEFINE_float("learning_rate", None, "AdamW learning rate.")
flags.DEFINE_float("learning_rate_end", None, "Beyond the paper, which keeps the rate fixed: "
                   "decay it linearly to this value over the run's updates (unset: constant).")
flags.DEFINE_integer("updates_per_collect", None, "Gradient steps per collection phase (m).")
flags.DEFINE_integer("collect_steps", None, "Steps per env per collection phase (T / envs).")
flags.DEFINE_integer("num_envs", None, "Parallel environments per seed.")
flags.DEFINE_integer("batch_size", None, "Replay batch size.")
flags.DEFINE_integer("replay_capacity", None, "Replay capacity (transitions).")
flags.DEFINE_float("gamma", None, "Discount.")
flags.DEFINE_float("target_smoothing", None, "Soft target update coefficient (eta_2).")
flags.DEFINE_float("max_grad_norm", None, "Global-norm gradient clip.")
flags.DEFINE_integer("epsilon_decay_steps", None, "Steps to anneal epsilon 1 -> 0.1.")
flags.DEFINE_integer("eval_every", None, "Environment steps between evaluations.")
flags.DEFINE_integer("eval_frames", None, "Frames per evaluation.")
flags.DEFINE_float("model_beta", None, "Object-model loss coefficient.")
flags.DEFINE_float("model_tau", None, "Object-model temperature.")
flags.DEFINE_float("model_clip", None, "Object-model clip m (<= 0 disables it).")
flags.DEFINE_integer("max_episode_steps", None, "Episode time limit.")
flags.DEFINE_float("cell_size", None, "Grid cell size in metres (default 0.25, AI2-THOR's "
                   "step; 0.5 reproduces the first Grid Kitchen layout).")
flags.DEFINE_float("oracle_episodes", None, "Diagnostic beyond the paper: share of training "
                   "episodes the scripted oracle acts in (evaluation never uses it).")
flags.DEFINE_float("q_init", None, "Beyond the paper: initial value of every Q-value (the "
                   "Q heads' output bias; default 0). -4 = -0.04 / (1 - gamma) starts "
                   "failed self-loop actions at their fixed point.")
flags.DEFINE_integer("n_step", None, "Beyond the paper (eq. 1 is one-step): rewards summed "
                     "in the Double DQN target before it bootstraps (default 1).")
flags.DEFINE_float("advantage_learning", None, "Beyond the paper: advantage learning's "
                   "alpha (Bellemare et al. 2016), y - alpha (max_b Q_old(s, b) - "
                   "Q_old(s, a)), in [0, 1) (default 0, off; they use 0.9).")
flags.DEFINE_integer("advantage_learning_from", None, "Beyond the paper: samples before "
                     "which advantage learning's alpha is 0 (default 0: from the start).")
flags.DEFINE_bool("clip_bootstrap", None, "Beyond the paper: clip the bootstrapped value "
                  "Q_old(s', a') to the task's return range [-4, 1] (default off).")
flags.DEFINE_bool("clip_advantage_term", None, "Beyond the paper: also clip the Q_old(s, .) "
                  "that advantage learning's term reads to that range (needs "
                  "--clip_bootstrap and --advantage_learning > 0; default off).")
flags.DEFINE_bool("prioritized_replay", None, "Beyond the paper (uniform replay): "
                  "proportional prioritized replay (Schaul et al. 2016).")
flags.DEFINE_float("priority_exponent", None, "Prioritized replay: alpha in "
                   "P(i) ~ (|delta_i| + 1e-6)^alpha (default 0.6).")
flags.DEFINE_float("importance_exponent_start", None, "Prioritized replay: the "
                   "importance-sampling exponent at the start (default 0.4).")
flags.DEFINE_float("importance_exponent_end", None, "Prioritized replay: the "
                   "importance-sampling exponent at total_steps, annealed linearly from "
                   "the start (default 1, Schaul et al.; Ape-X keeps 0.4).")
# A string checked by TrainConfig.validate, so the valid names live in one place.
flags.DEFINE_string("object_norm", None, "Beyond the paper: normalise the object "
                    "encodings the attention and Q heads read (layer_norm, no learned "
                    "gain; the object model keeps raw ones) or not (none, the paper's "
                    "network).")
flags.DEFINE_string("attention_norm", None, "Beyond the paper: normalise the attention's "
                    "queries and keys (qk_layer_norm, no learned gain: logits bounded by "
                    "sqrt(d_k)), soft-cap its logits (logit_soft_cap: cap * tanh(logit / "
                    "cap)) or neither (none, the paper's network).")
flags.DEFINE_float("attention_logit_cap", None, "The cap of --attention_norm=logit_soft_cap "
                   "(default 15).")

flags.DEFINE_string("model_kernel", None, "eq. 14's kernel: dot (the paper's) or cosine "
                    "(unit vectors, App. C.2; wants a larger --model_tau, e.g. 0.1).")
flags.DEFINE_bool("model_target_gradient", None, "Whether eq. 6's positives and negatives "
                  "(the encodings at t+1) carry the object-model loss's gradient (default "
                  "true; --nomodel_target_gradient holds them out, as CURL's keys).")

flags.DEFINE_float("curiosity_scale", None, "Beyond the paper (its sec. 6 idea): intrinsic "
                   "reward scale x the object model's worst forecast error "
                   "1 - cos(F, z_+) of an interaction, added in the DQN target (roma, "
                   "n_step 1; default 0, off).")

_OVERRIDES = ("learning_rate", "learning_rate_end", "updates_per_collect", "collect_steps",
              "num_envs", "batch_size", "replay_capacity", "gamma", "target_smoothing",
              "max_grad_norm", "epsilon_decay_steps", "eval_every", "eval_frames",
              "model_beta", "model_tau", "model_clip", "max_episode_steps", "cell_size",
              "oracle_episodes", "q_init", "n_step", "advantage_learning",
              "advantage_learning_from", "clip_bootstrap", "clip_advantage_term",
              "prioritized_replay", "priority_exponent", "importance_exponent_start",
              "importance_exponent_end", "object_norm", "attention_norm", "attention_logit_cap",
              "model_kernel", "model_target_gradient",
              "curiosity_scale")


def config_from_flags():
  from roma_jax.settings import make_config
  import roma_jax
  if FLAGS.task not in roma_jax.TASK_NAMES:
    raise app.UsageError(f"--task={FLAGS.task!r} is not a task; valid: "
                         f"{', '.join(roma_jax.TASK_NAMES)}")
  if FLAGS.num_seeds < 1:
    raise app.UsageError(f"--num_seeds must be >= 1, got {FLAGS.num_seeds}")
  overrides = {k: FLAGS[k].value for k in _OVERRIDES if FLAGS[k].value is not None}
  if "model_clip" in overrides and overrides["model_clip"] <= 0:
    overrides["model_clip"] = None
  config = make_config(FLAGS.setting, task=FLAGS.task, agent=FLAGS.agent, preset=FLAGS.preset,
                       total_steps=FLAGS.total_steps,
                       randomize_layout=FLAGS.randomize_layout, **overrides)
  try:
    return config.validate()
  except ValueError as e:
    raise app.UsageError(str(e)) from e


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"Unexpected arguments: {argv[1:]}")
  config = config_from_flags()
  seeds = range(FLAGS.seed, FLAGS.seed + FLAGS.num_seeds)
  try:
    run_training(config, seeds, FLAGS.logdir, resume=FLAGS.resume,
                 checkpoint_every=FLAGS.checkpoint_every,
                 keep_checkpoints_from=FLAGS.keep_checkpoints_from,
                 distributed=FLAGS.distributed)
  except RunSetupError as e:
    raise app.UsageError(str(e)) from e


if __name__ == "__main__":
  app.run(main)
