"""The paper's evaluation (Sec. 5): the engine that runs every method on the same episodes
(`suite`), its parts (`parts`: the tables, figures and media each `--suites` writes, through
m2h_jax.report) and the command line (`cli`, `python -m m2h_jax.eval`)."""
