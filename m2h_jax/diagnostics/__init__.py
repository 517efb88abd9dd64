"""Stand-alone diagnostics: questions about the world and a trained agent that the paper's
evaluation (m2h_jax.eval) does not ask, each a command line writing `<name>.{md,json,png}`.

* `calibrate`: is the world calibrated as the paper's (separation by distance, the moving
  baselines against Stand In-Place, near against far, the far direction cue, f_M's margin
  over the mixture)?

* `oracle` (near-target listening-pose oracle): could any pose near the start be heard better
  than the start pose? The best SI-SDR of the mixture and of f_M's estimate M~ over every
  heading of the nodes nearest the start, with no policy: is there anything for pi_Q to learn?
* `cue_probe` (far-target direction-cue probe): is the target's direction in pi_N's audio
  observation? Linear probes on f_B's output B~ (and the mixture) along random walks, per
  geodesic distance, and the onset share of the target's RIR.
* `policy_probe` (far-target policy probe): does a trained pi_N (or the AV Navigator's policy)
  act on that direction? Its action probabilities by the target's side and distance, the
  geodesic gain per step, and its auxiliary direction head's accuracy where it has one.
* `walks`: random walks as the unit of evidence: which record follows which, and intervals
  that resample whole walks (a walk's steps are not independent samples).
* `tools`: what they share (command-line shell, loading a task's config and frozen
  separators f_B / f_M, writing the outputs).

Run them as `python -m m2h_jax.diagnostics.<name>`; `calibrate` (the calibration of the world
and the separators against the paper's figures) is run the same way.
"""
