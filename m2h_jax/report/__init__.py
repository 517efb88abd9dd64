"""Reports of training and evaluation: tables, statistics, breakdowns, figures, listenable
media and the episode viewer. NumPy, matplotlib and PIL only: no JAX is imported here, so a
report can be rebuilt from the saved results on any machine."""
