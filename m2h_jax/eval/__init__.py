"""Evaluation suite: episodes, metrics, tables, figures and media (paper Sec. 5)."""
