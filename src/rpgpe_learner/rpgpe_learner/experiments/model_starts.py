"""``rpgpe reproduce model_starts``: the search of ``--method model`` from perturbed starts
(issue 26; docs/investigations/model.md).

    .venv/bin/rpgpe reproduce model_starts --out results/model_starts [--workers 2]

Question: ``rpgpe reproduce model_choice`` made one model with a success margin the default
(chosen on seeds 0-9 by its rule: robust final policies, at least 18 of 20, in 3 of 10 seeds
and 3 of the fresh seeds 10-14, where one model without the margin had none), at a price:
a final success share of 0.51 (one model without the margin 0.80), sustained success in 6 of
10 seeds. The robustness check starts each trial from a perturbed pole and arm; the search
tried every candidate from the nominal start alone. Does a search whose virtual trials start
from ``model_starts`` perturbed starts (the robustness check's half-widths, drawn afresh
each generation; the virtual cart-pole's start is software, so this part is exact) make
more final policies robust, and the mean policy more reliable on the nominal start?

Protocol, written before its runs (seeds 0-9 gave model_choice's ideas; the choice is made
on them again, and seeds 10-14 show it out of sample):

- every run as in ``rpgpe reproduce model`` (N = 5, 16 iterations), the model's settings
  the new default's (one model, margin 0.15 rad, 1000 per rad);
- one arm: that default with ``model_starts`` 4 (the pole's angle +-0.1 rad and angular
  velocity +-0.2 rad/s, each arm joint +-0.02 rad: the check's half-widths; the check's
  own draws, seed 25000, are not used), seeds 0-14; it costs the search four virtual trials
  per candidate, as the ensemble of four did; the default itself is ``model_choice``'s
  margin arm, read from ``RESULTS/model_choice``, not run again;
- the choice, on seeds 0-9, between the two, by ``model_choice``'s rule: the most seeds with
  a robust final policy, then the highest mean final success share, then the fewest median
  trials to sustained success; the chosen settings become ``--method model``'s default.

Prediction, written before the runs: with the starts, at least 5 of 10 seeds have a robust
final policy (the default 3), the final success share is at least 0.7 (0.51), and the
starts' arm is chosen; the learner's seconds per iteration stay below 30.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from rpgpe_learner.experiments import model_choice
from rpgpe_learner.experiments.protocol import Options, RunSpec, fixed_experiment

TASK = "cartpole"
STARTS = {
    **model_choice.MARGIN,
    "model_starts": 4,
    "model_start_pole_angle": 0.1,
    "model_start_pole_velocity": 0.2,
    "model_start_arm": 0.02,
}
DEFAULT = model_choice.MARGIN_LABEL  # model_choice's arm, the default since
STARTS_LABEL = "one model with a success margin, searched from 4 perturbed starts"
SEEDS = range(15)


def specs() -> list[RunSpec]:
    """The runs this experiment makes: the starts' arm on seeds 0-14."""
    return [
        model_choice._spec(
            "starts", s, STARTS, STARTS_LABEL if s < 10 else f"{STARTS_LABEL}, seeds 10-14"
        )
        for s in SEEDS
    ]


def borrowed() -> list[RunSpec]:
    """``model_choice``'s margin arm on seeds 0-14, which this experiment reads."""
    return [
        model_choice._spec(
            "margin", s, model_choice.MARGIN, DEFAULT if s < 10 else f"{DEFAULT}, seeds 10-14"
        )
        for s in SEEDS
    ]


def _experiment(
    options: Options, run: bool, say: Callable[[str], None]
) -> tuple[dict[str, Any], list[str], Callable[[], Path] | None]:
    # model_choice's runs are copied in (their summary and rho), not run again
    return model_choice.compare_arms(
        "model_starts",
        specs(),
        borrowed(),
        "model_choice",
        (DEFAULT, STARTS_LABEL),
        options,
        run,
        say,
    )


EXPERIMENT = fixed_experiment(
    "model_starts",
    "--method model's search from perturbed starts against the default (one model with a "
    "success margin; chosen on seeds 0-9, shown on the fresh seeds 10-14)",
    _experiment,
    newline=True,
)
