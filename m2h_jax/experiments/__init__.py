"""Experiments: the reproduction of RESULTS.md's tables (`reproduce`: every training run and
evaluation behind them, as plain plans of command lines) and the paper's tables beside ours
(`paper_tables`)."""
