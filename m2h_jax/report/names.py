"""Display names of what the tables list, keyed by identifier: code refers to a method by its
identifier (an agent's `id`, a --learner name) and looks its name up here, so a name is
written once. The names are the row keys of every written table (tables.json, final_eval.json)
and of the paper's tables beside them (experiments.paper_tables)."""

from __future__ import annotations

METHODS: dict[str, str] = {
    # Move2Hear: pi_Q near-target, the composite pi_N -> pi_Q far-target (paper §3.2)
    "move2hear": "Move2Hear",
    # the baselines (paper §4; supp. AV navigation)
    "stand": "Stand In-Place",
    "rotate": "Rotate In-Place",
    "doa": "DoA",
    "random": "Random",
    "proximity": "Proximity Prior",
    "novelty": "Novelty",
    "avnav": "AV Navigator",
    "forward": "Move Forward",
    # Table 3's ablations
    "novision": "w/o vision",
    "no_refiner": "w/o f_R",
    "no_pi_n": "w/o pi_N",
    "no_pi_q": "w/o pi_Q",
    # the parts of Move2Hear on their own: training's final table, the navigation table
    "pi_q": "Move2Hear (pi_Q)",
    "composite": "Move2Hear (pi_N -> pi_Q)",
    "pi_n": "Move2Hear (pi_N)",
    # not methods: the privileged bound and the unprocessed mixture
    "oracle_nav": "oracle pi_N (privileged)",
    "mixture": "Mixture at the start pose",
}

# Table labels of the sound conditions (constants.SOUNDS); their clip splits:
# env.types.sound_split (unheard = the clips of the evaluated scenes' own split).
SOUND_LABELS: dict[str, str] = {"heard": "Heard", "unheard": "Unheard"}

# Blocks of a table beside the sound conditions' own.
BLOCKS: dict[str, str] = {
    "reference": "Reference (no separation)",
    "bound": "Bound (privileged, not a baseline)",
}


def name(method: str) -> str:
    """The display name of method identifier `method` (KeyError naming the known ones)."""
    if method not in METHODS:
        raise KeyError(f"no display name for {method!r} (known: {', '.join(METHODS)})")
    return METHODS[method]


def identifier(text: str) -> str | None:
    """The identifier of `text`, given as an identifier or as a display name (None: neither)."""
    if text in METHODS:
        return text
    return next((k for k, v in METHODS.items() if v == text), None)
