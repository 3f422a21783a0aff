"""How many floor cells reach a task's objects (issue 66, docs/environment.md "Reach").

Usage: python -m docs.notebook.scripts.reach_cells
Per task (fixed layout, default 0.25 m cells), per transport of the oracle's plan (a
Pickup and the plan's next target): the floor cells from which the carried object is
interactable (visible in one of the N_max slots from some yaw and pitch, within the
1.5 m interaction distance), those for its destination, and those for both; then the
cells that reach every object the plan names (from there the task needs turns and looks
only). Prints a markdown table.
"""
import functools

import jax
import numpy as np

from roma_jax.env import core, generator, kitchen, oracle, tasks
from roma_jax.env.types import get_preset

CONFIG = get_preset("cpu", pixels=False)


@functools.lru_cache(maxsize=None)
def _reach_fn(config):
  return jax.jit(functools.partial(oracle.reach_cells, config))


def _target_name(target) -> str:
  return target if isinstance(target, str) else f"a {target.name}"


def task_reach(name: str, config=CONFIG) -> dict:
  """{"floor": floor cells, "pairs": [(carried, destination, n_carried, n_dest, n_both)],
  "all": cells reaching every plan target} for task `name` at reset."""
  params = generator.make_params(name, config)
  state, _ = core.reset(config, jax.random.key(0), params)
  reach = _reach_fn(config)
  spec = tasks.get_task(name)
  cells = []
  for k in range(len(spec.plan)):
    target = oracle.resolve_target(state, params.plan_target[k])
    cells.append(np.asarray(reach(params, state, target)))
  pairs = []
  for k, (inter, target) in enumerate(spec.plan[:-1]):
    if inter == tasks.I.Pickup:
      a, b = cells[k], cells[k + 1]
      pairs.append((_target_name(target), _target_name(spec.plan[k + 1][1]), int(a.sum()),
                    int(b.sum()), int((a & b).sum())))
  every = np.logical_and.reduce(cells)
  return dict(floor=int(kitchen.WALKABLE.sum()), pairs=pairs, all=int(every.sum()))


def main():
  print("| task | carried -> destination | cells reaching the carried object | the destination "
        "| both | every plan object |")
  print("|---|---|---|---|---|---|")
  for name in tasks.TASK_NAMES:
    r = task_reach(name)
    for i, (a, b, na, nb, both) in enumerate(r["pairs"]):
      every = r["all"] if i == 0 else ""
      print(f"| {name if i == 0 else ''} | {a} -> {b} | {na} | {nb} | {both} | {every} |")
  print(f"\n{int(kitchen.WALKABLE.sum())} floor cells of {CONFIG.cell_size} m; interaction "
        f"distance {CONFIG.interact_distance} m.")


if __name__ == "__main__":
  main()
