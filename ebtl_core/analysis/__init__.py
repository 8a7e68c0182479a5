"""Numbers rebuilt from the results database: learning-curve summaries, guidance correctness,
method comparisons. Every function takes frames from ``ebtl_core.store`` and returns frames."""
