r"""Benchmarks of roma_jax, one module per suite:

    python -m launch.bench --suite=env [--preset=cpu] [--num_envs=1,10,1024]
    python -m launch.bench --suite=train [--agent=roma]
    python -m launch.bench --suite=targets --agent=gt --task=cook_potato
    python -m launch.bench --suite=updates --setting=shared_1000 --updates_per_collect=1000,2000

  __main__   dispatch (SUITES) and the entry point; `python -m launch.benchmark` is an alias
  common     the flags, the valid-action sampler, timers, interleaved rounds, writers
  env        env: Grid Kitchen steps/s, jitted scan and gymnasium vector env
  train      train: the fused train step against the Python-loop reference, a projection
  targets    targets: n-step targets and prioritized replay against the default step
  updates    updates: one setting's train step at several updates per collection
  reference  the Python-loop ("CleanRL way") reference the train suite times
  torch_peer a PyTorch peer of one default-setting update, checked against the JAX one
             (`python -m launch.bench.torch_peer`; needs the optional extra `torch`)

Results go to --out (default runs/benchmarks/, untracked); the committed figures in
results/benchmarks/ are replaced only with --update_committed. Every result file embeds
the machine (launch/_machine.py) and the command.
"""
