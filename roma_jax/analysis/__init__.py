"""Analysis of training results (learning curves over seeds), numpy only.

The patch dataset and the linear probes of object encoders (paper Table 1) use jax and
are imported by name: roma_jax.analysis.patch_data, roma_jax.analysis.probes."""
from roma_jax.analysis.curves import (auc, common_points, interquartile_mean, iqm_bootstrap_ci,
                                      load_runs, mean_and_standard_error,
                                      percent_of_reference_auc, percent_of_reference_auc_ci,
                                      restrict, steps_to_threshold)

__all__ = ["auc", "common_points", "interquartile_mean", "iqm_bootstrap_ci", "load_runs",
           "mean_and_standard_error", "percent_of_reference_auc",
           "percent_of_reference_auc_ci", "restrict", "steps_to_threshold"]
