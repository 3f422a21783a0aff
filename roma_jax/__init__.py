"""roma_jax: ROMA (a Relational, Object-Model learning Agent) and Grid Kitchen in JAX."""
from roma_jax.env import (AutoResetWrapper, EnvConfig, GridKitchen, TASK_NAMES, make)
from roma_jax.env.gym_adapter import (GridKitchenGymEnv, GridKitchenVectorEnv,
                                      register_envs)

register_envs()  # gymnasium ids roma_jax/<task>-v0 (re-import is harmless)

__version__ = "0.1.0"
__all__ = ["AutoResetWrapper", "EnvConfig", "GridKitchen", "TASK_NAMES", "make",
           "GridKitchenGymEnv", "GridKitchenVectorEnv", "register_envs"]
