"""``rpgpe reproduce model_more_starts``: the search of ``--method model`` from 8 perturbed
starts instead of 4 (issue 26; docs/investigations/model.md).

    .venv/bin/rpgpe reproduce model_more_starts --out results/model_more_starts [--workers 2]

Question: ``rpgpe reproduce model_starts`` made the search from 4 perturbed starts the
default (robust final policies, at least 18 of 20, in 6 of 10 seeds against 3; 3 of the
fresh seeds 10-14; sustained success in 7 of 10). Each candidate's virtual return is a mean
over 4 starts drawn afresh each generation, so CMA-ES ranks candidates on a noisy estimate
of the robust objective, and several seeds' mean policies still flicker between success and
failure at the same return. Does a search from 8 starts per candidate (the same half-widths)
make more final policies robust and the mean policy more reliable? On this machine the
rollouts cost about a third more (the batch is larger, the per-step overhead the same:
16 candidates x 8 starts = 128 virtual trials per generation).

Protocol, written before its runs (seeds 0-9 gave the ideas of model_choice and
model_starts; the choice is made on them again, and seeds 10-14 show it out of sample, as
model_starts' fresh seeds did):

- every run as in ``rpgpe reproduce model_starts`` (N = 5, 16 iterations), its default's
  settings with ``model_starts`` 8; seeds 0-14;
- the default (4 starts) is ``model_starts``' starts arm, read from ``RESULTS/model_starts``,
  not run again;
- the choice, on seeds 0-9, between the two, by ``model_choice``'s rule: the most seeds with
  a robust final policy, then the highest mean final success share, then the fewest median
  trials to sustained success; a tie keeps the default (it is listed first); the chosen
  settings become ``--method model``'s default.

Prediction, written before the runs: with 8 starts, at least 7 of 10 seeds have a robust
final policy (4 starts: 6), sustained success in at least 8 of 10 (7), and the 8-start arm
is chosen; the learner's seconds per iteration stay below 30.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments import model_choice, model_starts
from rpgpe_learner.experiments.protocol import Options, RunSpec, fixed_experiment

TASK = "cartpole"
EIGHT = {**model_starts.STARTS, "model_starts": 8}
DEFAULT = model_starts.STARTS_LABEL  # model_starts' arm, the default since
EIGHT_LABEL = "one model with a success margin, searched from 8 perturbed starts"
SEEDS = range(15)


def specs() -> list[RunSpec]:
    """The runs this experiment makes: the 8-start arm on seeds 0-14."""
    return [
        model_choice._spec(
            "starts8", s, EIGHT, EIGHT_LABEL if s < 10 else f"{EIGHT_LABEL}, seeds 10-14"
        )
        for s in SEEDS
    ]


def borrowed() -> list[RunSpec]:
    """``model_starts``' 4-start arm on seeds 0-14, which this experiment reads."""
    return [
        model_choice._spec(
            "starts",
            s,
            model_starts.STARTS,
            DEFAULT if s < 10 else f"{DEFAULT}, seeds 10-14",
        )
        for s in SEEDS
    ]


def _experiment(
    options: Options, run: bool, say: Callable[[str], None]
) -> tuple[dict[str, Any], list[str], Callable[[], Path] | None]:
    # model_starts's runs are copied in (their summary and rho), not run again
    return model_choice.compare_arms(
        "model_more_starts",
        specs(),
        borrowed(),
        "model_starts",
        (DEFAULT, EIGHT_LABEL),
        options,
        run,
        say,
    )


EXPERIMENT = fixed_experiment(
    "model_more_starts",
    "--method model's search from 8 perturbed starts against the default's 4 (chosen on "
    "seeds 0-9, shown on the fresh seeds 10-14)",
    _experiment,
    newline=True,
)
