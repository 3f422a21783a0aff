"""ROMA agents: the Relational Object-DQN backbone, the object model and their losses."""
from roma_jax.agent.networks import (AGENTS, ATTENTION_NORMS, NETWORK_PRESETS, NetworkConfig,
                                     QOutput, RelationalObjectDQN, make_network,
                                     masked_attention)
from roma_jax.agent.objectives import (contrastive_object_loss, double_dqn_loss,
                                       return_bounds, sample_negative_indices,
                                       select_positives)

__all__ = ["AGENTS", "ATTENTION_NORMS", "NETWORK_PRESETS", "NetworkConfig", "QOutput",
           "RelationalObjectDQN", "make_network", "masked_attention", "contrastive_object_loss",
           "double_dqn_loss", "return_bounds", "sample_negative_indices", "select_positives"]
