"""ROMA agents: the Relational Object-DQN backbone, the object model, their losses and
the learner (eq. 9 and one gradient step)."""
from roma_jax.agent.learner import make_gradient_step, make_loss, make_optimizer
from roma_jax.agent.networks import (AGENTS, ATTENTION_NORMS, NETWORK_PRESETS, NetworkConfig,
                                     QOutput, RelationalObjectDQN, make_network,
                                     masked_attention)
from roma_jax.agent.objectives import (beta_vae_loss, contrastive_object_loss,
                                       double_dqn_loss, gaussian_kl, ocn_loss,
                                       return_bounds, sample_negative_indices,
                                       scene_contrastive_loss, select_positives)

__all__ = ["AGENTS", "ATTENTION_NORMS", "NETWORK_PRESETS", "NetworkConfig", "QOutput",
           "RelationalObjectDQN", "make_network", "masked_attention", "contrastive_object_loss",
           "double_dqn_loss", "return_bounds", "sample_negative_indices", "select_positives",
           "make_gradient_step", "make_loss", "make_optimizer", "scene_contrastive_loss",
           "beta_vae_loss", "gaussian_kl", "ocn_loss"]
