"""The plans of m2h_jax.experiments.reproduce as plain data: each step a command line's flags
as RESULTS.md gives them (`{step}` stands for that earlier step's run folder), what it feeds,
the steps it reads and, for an evaluation, the file that marks it done. Nothing is resolved
here: reproduce.steps(plan) derives the run folders when a plan is asked for."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Planned:
    """One step as a plan writes it. `module` is "m2h_jax.train" or "m2h_jax.eval"; `args` its
    flags; `needs` the steps whose runs it reads beyond the separators (which every step but
    the separators' reads); an evaluation's `out` is its marker inside the evaluated run's
    folder and `holds` what that file must contain; `table=False`: a training budget that only
    seeds a warm start skips its final table (--no-final-table)."""

    name: str
    module: str
    args: str
    feeds: str
    needs: tuple[str, ...] = ()
    out: str = ""
    holds: tuple[str, ...] = ()
    table: bool = True


def _train(name: str, feeds: str, args: str, *needs: str, table: bool = True) -> Planned:
    return Planned(name, "m2h_jax.train", args, feeds, needs, table=table)


def _eval(name: str, out: str, feeds: str, args: str, needs: tuple[str, ...],
          *holds: str) -> Planned:  # fmt: skip
    return Planned(name, "m2h_jax.eval", args, feeds, needs, out, holds)


# Round 6's pi_N settings: its own entropy, the auxiliary direction head, 10x the learning rate.
NAV = "--set nav.entropy_coef=0.01 --set nav.aux_coef=1.0"
LR1 = f"{NAV} --set nav.lr=1e-3"
FAR_EVAL = "--env far --episodes 64 --seeds 3 --batch 32"


# In priority order: with --jobs 2 the far Move2Hear budgets (which must run one after the
# other) take one lane and everything Table 2 needs beside them the other.
ROUND11: tuple[Planned, ...] = (
    _train("separators", "the bake, f_B and f_M (every run reads them)", "--stage pretrain"),
    _train("far-m2h-1", "Table 3 far (first budget)", f"--env far {LR1}", table=False),
    _train("near-m2h", "Table 1 Move2Hear (pi_Q + f_R); pi_Q of the far composite",
           "--env near"),
    _train("far-m2h-2", "the privileged bound (second budget)",
           f"--env far {LR1} --set nav.init_from={{far-m2h-1}}", "far-m2h-1", table=False),
    _train("far-novelty", "Table 2 Novelty",
           # The learned far baselines keep rounds 3-4's settings: pi_N's entropy only.
           "--env far --learner novelty --set nav.entropy_coef=0.01"),
    _train("far-m2h-3", "Table 2 Move2Hear (third budget)",
           f"--env far {NAV} --set nav.lr=5e-4 --set nav.init_from={{far-m2h-2}}",
           "far-m2h-2", "near-m2h"),
    _train("far-avnav", "Table 2 AV Navigator",
           "--env far --learner avnav --set nav.entropy_coef=0.01"),
    _eval("eval-far-table2", "eval/far-test/table_far.md", "Table 2, per-step curves",
          f"{FAR_EVAL} --methods stand rotate random novelty avnav --suites main {NAV} "
          "--set nav.lr=5e-4 --set nav.init_from={far-m2h-2} "
          "--baseline-set nav.entropy_coef=0.01",
          ("far-m2h-3", "near-m2h", "far-novelty", "far-avnav"), "| Novelty", "| AV Navigator"),
    _train("near-novelty", "Table 1 Novelty", "--env near --learner novelty"),
    _train("near-novision", "Table 3 near w/o vision", "--env near --learner novision"),
    _train("far-novision", "Table 3 far w/o vision", f"--env far --learner novision {LR1}"),
    _eval("eval-near", "eval/near-test/ablations_near.md",
          "Table 1, Table 3 near, near noise and k = 3",
          "--env near --episodes 128 --seeds 3 --batch 64 --extra-episodes 64 --snrs 20 10 0",
          ("near-m2h", "near-novelty", "near-novision"), "| w/o vision"),
    _eval("eval-far-table3", "eval/far-test/ablations_far.md",
          "Table 3 far", f"{FAR_EVAL} --methods stand rotate random --suites main ablations {LR1}",
          ("far-m2h-1", "near-m2h", "far-novision"), "| w/o vision"),
    _eval("eval-far-bound", "eval/far-test/ablations_far.md", "the privileged bound",
          f"{FAR_EVAL} --methods stand rotate random --suites main ablations {LR1} "
          "--set nav.init_from={far-m2h-1}",
          ("far-m2h-2", "near-m2h"), "| oracle pi_N"),
    _eval("eval-far-noise", "eval/far-test/k3.png", "far noise and k = 3",
          f"{FAR_EVAL} --methods stand proximity --suites noise k3 --extra-methods "
          "'Stand In-Place' 'Proximity Prior' Move2Hear --extra-episodes 32 --snrs 20 10 0 "
          f"{LR1}", ("far-m2h-1", "near-m2h")),
)  # fmt: skip


# Issue 27's tables: every policy and every baseline's f_R at >= 1 M env steps (3126 updates
# of 16 envs x 20 steps = 1,000,320; a multiple of the cycle U = 6), Move2Hear with two
# training seeds near and far (seed s's far composite uses seed s's pi_Q), in the issue's
# priority order. pi_N keeps round 6's settings (docs/departures.md). The evaluation steps
# follow once these runs exist.
M1 = "--set ppo.updates=3126 --set ppo.eval_every=312 --set ppo.ckpt_every=48"
SEED1 = "--set ppo.seed=1"
_TABLES_FAR = f"{M1} {LR1}"
# The heuristic baselines' --learner names per task (their own f_R runs; the tables' rows, in
# their order: rl.learners.baselines, which a test holds them to).
_HEURISTIC = {"near": ("stand", "rotate", "doa", "random", "proximity"),
              "far": ("stand", "rotate", "random", "proximity")}  # fmt: skip
def _extras(near: str, far: str, extra: str) -> tuple[Planned, Planned]:
    """The figures beside the tables on seed 0's runs (`near` / `far`: each task's run and
    episode flags; `extra`: the figures' methods and episodes)."""
    return (
        _eval("eval-near-extra", "eval/near-test/k3.png", "near noise and k = 3",
              f"--env near {near} --suites noise k3 media {extra}",
              ("near-m2h-s0", "near-stand-fr", "near-proximity-fr")),
        _eval("eval-far-extra", "eval/far-test/switch_time.png",
              "far noise, k = 3, navigation SPL / SR, T_N on val",
              f"--env far {far} --suites noise k3 nav switch media {extra}",
              ("far-m2h-s0", "near-m2h-s0", "far-stand-fr", "far-proximity-fr")),
    )  # fmt: skip


_TABLES_EVAL = "--episodes 256 --seeds 3 --batch 64"
_TABLES_EVAL_FAR = "--episodes 256 --seeds 3 --batch 32"
_TABLES_EXTRA = ("--methods stand proximity --extra-methods 'Stand In-Place' 'Proximity Prior' "
                 "Move2Hear --extra-episodes 64 --snrs 20 10 0")
# The far learned baselines' own flags (they read pi_N's entropy, not its lr or aux head).
_TABLES_BASE = ("--baseline-set ppo.updates=3126 --baseline-set ppo.eval_every=312 "
                "--baseline-set ppo.ckpt_every=48 --baseline-set nav.entropy_coef=0.01")
TABLES: tuple[Planned, ...] = (
    _train("separators", "the bake, f_B and f_M (every run reads them)", "--stage pretrain"),
    _train("near-m2h-s0", "Table 1 Move2Hear, seed 0 (pi_Q + f_R)", f"--env near {M1}"),
    _train("near-m2h-s1", "Table 1 Move2Hear, seed 1", f"--env near {M1} {SEED1}"),
    _train("far-m2h-s0", "Table 2 Move2Hear, seed 0 (pi_N + f_R; composite with seed 0's pi_Q)",
           f"--env far {_TABLES_FAR}", "near-m2h-s0"),
    _train("far-m2h-s1", "Table 2 Move2Hear, seed 1", f"--env far {_TABLES_FAR} {SEED1}",
           "near-m2h-s1"),
    _train("near-novelty-1m", "Table 1 Novelty", f"--env near --learner novelty {M1}"),
    _train("far-novelty-1m", "Table 2 Novelty",
           f"--env far --learner novelty {M1} --set nav.entropy_coef=0.01"),
    _train("far-avnav-1m", "Table 2 AV Navigator",
           f"--env far --learner avnav {M1} --set nav.entropy_coef=0.01"),
    *(_train(f"near-{k}-fr", f"Table 1 {k}'s own f_R (Move2Hear's refiner budget)",
             f"--env near --learner {k} {M1}")
      for k in _HEURISTIC["near"]),
    *(_train(f"far-{k}-fr", f"Table 2 {k}'s own f_R (Move2Hear's refiner budget)",
             f"--env far --learner {k} {M1}")
      for k in _HEURISTIC["far"]),
    _train("near-novision-1m", "Table 3 near w/o vision", f"--env near --learner novision {M1}"),
    _train("far-novision-1m", "Table 3 far w/o vision",
           f"--env far --learner novision {_TABLES_FAR}"),
    # Test split, every method on the same episodes (256 x 3 seeds per cell). Seed 0's run is
    # evaluated with every baseline and the ablations; seed 1's alone (--methods Move2Hear),
    # on the same episodes (they depend on policy_eval.seed, not ppo.seed): paper_tables
    # pools the two.
    _eval("eval-near-s0", "eval/near-test/ablations_near.md", "Table 1, Table 3 near",
          f"--env near {M1} {_TABLES_EVAL} --suites main ablations",
          ("near-m2h-s0", "near-novelty-1m", "near-novision-1m",
           *(f"near-{k}-fr" for k in _HEURISTIC["near"])),
          "| w/o vision"),
    _eval("eval-near-s1", "eval/near-test/table_near.md", "Table 1, Move2Hear seed 1",
          f"--env near {M1} {SEED1} {_TABLES_EVAL} --methods Move2Hear --suites main",
          ("near-m2h-s1",)),
    _eval("eval-far-s0", "eval/far-test/ablations_far.md", "Table 2, Table 3 far",
          f"--env far {_TABLES_FAR} {_TABLES_EVAL_FAR} --suites main ablations {_TABLES_BASE}",
          ("far-m2h-s0", "near-m2h-s0", "far-novelty-1m", "far-avnav-1m", "far-novision-1m",
           *(f"far-{k}-fr" for k in _HEURISTIC["far"])),
          "| w/o vision"),
    _eval("eval-far-s1", "eval/far-test/table_far.md", "Table 2, Move2Hear seed 1",
          f"--env far {_TABLES_FAR} {SEED1} {_TABLES_EVAL_FAR} --methods Move2Hear --suites main",
          ("far-m2h-s1", "near-m2h-s1")),
    # Table 2 again under the other reading of the far start rule (4-12 m from the target
    # alone), reported beside it (docs/departures.md, row 12).
    _eval("eval-far-s0-target", "eval/far-test-from-target/table_far.md",
          "Table 2, starts 4-12 m from the target alone",
          f"--env far {_TABLES_FAR} {_TABLES_EVAL_FAR} --suites main --far-start-from target "
          f"{_TABLES_BASE}",
          ("far-m2h-s0", "near-m2h-s0", "far-novelty-1m", "far-avnav-1m",
           *(f"far-{k}-fr" for k in _HEURISTIC["far"]))),
    _eval("eval-far-s1-target", "eval/far-test-from-target/table_far.md",
          "Table 2 from the target alone, Move2Hear seed 1",
          f"--env far {_TABLES_FAR} {SEED1} {_TABLES_EVAL_FAR} --methods Move2Hear --suites main "
          "--far-start-from target", ("far-m2h-s1", "near-m2h-s1")),
    # The figures beside the tables, on seed 0's runs: microphone noise (Fig. 4) and k = 3
    # sources (Fig. 3b) near and far, the far AV-navigation SPL / SR (supp.), and T_N swept on
    # val (supp.; the tables read policy_eval.switch_step, which this sweep is there to check),
    # and the media the episode viewer pages show (docs/viewer.md).
    *_extras(f"{M1} {_TABLES_EVAL}", f"{_TABLES_FAR} {_TABLES_EVAL_FAR}", _TABLES_EXTRA),
)  # fmt: skip


# Issue 44's tables at the mini preset, whose 1566 updates of 32 envs x 20 steps are 1,002,240
# env steps per policy: Move2Hear with three training seeds per task (seed s's far composite
# uses seed s's pi_Q), Novelty near and far and AV Navigator far with two, every heuristic
# baseline's own f_R, the w/o-vision ablations, in the priority order; then the test
# split at the paper's 1000 episodes x 3 evaluation seeds per cell, heard and unheard.
MINI = "--preset mini"
MINI_SEEDS = (0, 1, 2)
MINI_BASELINE_SEEDS = (0, 1)
_MINI_FAR = f"{MINI} {LR1}"
_MINI_EVAL = "--episodes 1000 --seeds 3 --batch 100"
_MINI_EVAL_FAR = "--episodes 1000 --seeds 3 --batch 50"
_MINI_EXTRA = _TABLES_EXTRA.replace("--extra-episodes 64", "--extra-episodes 250")
# The far learned baselines read pi_N's entropy, not its lr or aux head; a --baseline-set
# replaces --set for them, so their seed is given there too.
_MINI_BASE = "--baseline-set nav.entropy_coef=0.01"


def _seed(s: int) -> str:
    return f" --set ppo.seed={s}" if s else ""


def _base_seed(s: int) -> str:
    return f" --baseline-set ppo.seed={s}" if s else ""


def _mini_eval(task: str, s: int) -> Planned:
    """Seed s's evaluation: seed 0's with every baseline and the ablations, a later seed's
    Move2Hear (and, where it was trained, that seed's learned baselines) alone, on the same
    episodes (they depend on policy_eval.seed, not ppo.seed)."""
    far = task == "far"
    flags = f"--env {task} {_MINI_FAR if far else MINI}{_seed(s)} "
    flags += _MINI_EVAL_FAR if far else _MINI_EVAL
    learned = ("novelty", "avnav") if far else ("novelty",)
    base = f" {_MINI_BASE}{_base_seed(s)}" if far else ""
    pi_q = (f"near-m2h-s{s}",) if far else ()
    if s == 0:
        needs = (f"{task}-m2h-s0", *pi_q, *(f"{task}-{k}-s0" for k in learned),
                 f"{task}-novision", *(f"{task}-{k}-fr" for k in _HEURISTIC[task]))
        return _eval(f"eval-{task}-s0", f"eval/{task}-test/ablations_{task}.md",
                     f"Table {2 if far else 1}, Table 3 {task}",
                     f"{flags} --suites main ablations{base}", needs, "| w/o vision")
    own = learned if s in MINI_BASELINE_SEEDS else ()
    methods = " ".join(("Move2Hear", *own))
    return _eval(f"eval-{task}-s{s}", f"eval/{task}-test/table_{task}.md",
                 f"Table {2 if far else 1}, Move2Hear seed {s}",
                 f"{flags} --methods {methods} --suites main{base}",
                 (f"{task}-m2h-s{s}", *pi_q, *(f"{task}-{k}-s{s}" for k in own)),
                 *(f"| {n}" for n in ("Novelty", "AV Navigator")[: len(own)]))


def _mini_from_target(s: int) -> Planned:
    """Seed s's Table 2 with far starts 4-12 m from the target alone (seed 0's with every
    far baseline, a later seed's Move2Hear and learned baselines alone)."""
    step = _mini_eval("far", s)
    flags = step.args.replace(" --suites main ablations", " --suites main")
    flags = flags.replace(" --suites main", " --suites main --far-start-from target")
    needs = tuple(n for n in step.needs if n != "far-novision")
    feeds = "Table 2" + (f", Move2Hear seed {s}" if s else "") + ", starts 4-12 m from the target"
    return Planned(f"{step.name}-target", step.module, flags, f"{feeds} alone", needs,
                   "eval/far-test-from-target/table_far.md",
                   step.holds if s else ("| Novelty", "| AV Navigator"))


TABLES_MINI: tuple[Planned, ...] = (
    _train("separators", "the bake, f_B and f_M (every run reads them)",
           f"--stage pretrain {MINI}"),
    *(_train(f"near-m2h-s{s}", f"Table 1 Move2Hear, seed {s} (pi_Q + f_R)",
             f"--env near {MINI}{_seed(s)}") for s in MINI_SEEDS),
    *(_train(f"far-m2h-s{s}", f"Table 2 Move2Hear, seed {s} (pi_N + f_R; composite with "
             f"seed {s}'s pi_Q)", f"--env far {_MINI_FAR}{_seed(s)}", f"near-m2h-s{s}")
      for s in MINI_SEEDS),
    *(_train(f"{task}-{k}-fr", f"Table {1 if task == 'near' else 2} {k}'s own f_R "
             "(Move2Hear's refiner budget)", f"--env {task} --learner {k} {MINI}")
      for task in ("near", "far") for k in _HEURISTIC[task]),
    *(_train(f"near-novelty-s{s}", f"Table 1 Novelty, seed {s}",
             f"--env near --learner novelty {MINI}{_seed(s)}") for s in MINI_BASELINE_SEEDS),
    *(_train(f"far-{k}-s{s}", f"Table 2 {name}, seed {s}",
             f"--env far --learner {k} {MINI} --set nav.entropy_coef=0.01{_seed(s)}")
      for k, name in (("novelty", "Novelty"), ("avnav", "AV Navigator"))
      for s in MINI_BASELINE_SEEDS),
    _train("near-novision", "Table 3 near w/o vision", f"--env near --learner novision {MINI}"),
    _train("far-novision", "Table 3 far w/o vision",
           f"--env far --learner novision {_MINI_FAR}"),
    *(_mini_eval(task, s) for task in ("near", "far") for s in MINI_SEEDS),
    # Table 2 again under the other reading of the far start rule (docs/departures.md, row 12).
    *(_mini_from_target(s) for s in MINI_SEEDS),
    # Noise, k = 3, the far navigation SPL / SR, T_N on val and the viewer's media, on seed 0.
    *_extras(f"{MINI} {_MINI_EVAL}", f"{_MINI_FAR} {_MINI_EVAL_FAR}", _MINI_EXTRA),
)  # fmt: skip

# --plan: round11 holds the commands of the cpu tables (history, round 12; today's defaults name
# new run folders since the world and separators changed); tables is issue 27's (training);
# tables-mini is issue 44's, at the mini preset: RESULTS.md's tables.
PLANS: dict[str, tuple[Planned, ...]] = {"round11": ROUND11, "tables": TABLES,
                                         "tables-mini": TABLES_MINI}  # fmt: skip
