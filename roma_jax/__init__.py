"""roma_jax: ROMA (a Relational, Object-Model learning Agent) and Grid Kitchen in JAX."""
from roma_jax.env import (AutoResetWrapper, EnvConfig, GridKitchen, TASK_NAMES, make)

__version__ = "0.1.0"
__all__ = ["AutoResetWrapper", "EnvConfig", "GridKitchen", "TASK_NAMES", "make"]
