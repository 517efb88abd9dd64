"""Drivers: the Python loops around the jitted chunks (pretraining of f_B / f_M, policy
training with f_R), their checkpoints, logs, validation and final tables."""
