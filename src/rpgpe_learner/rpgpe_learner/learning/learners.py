"""The methods as the run loop drives them (:class:`Learner`: ask, tell, rho): PGPE, IW-PGPE
and R-IW-PGPE (one :class:`~rpgpe_learner.learning.pgpe.RIWPGPE`, three settings),
REINFORCE, CMA-ES as an outside peer, and the learned model (``learning.model``)."""

from __future__ import annotations

import math
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from rpgpe_learner.learning.model import ModelLearner
from rpgpe_learner.learning.tasks import BasketballTask, CartPoleTask
from rpgpe_learner.learning.trials import Explorer, TrialBatch

FloatArray = NDArray[np.float64]


METHODS = ("reinforce", "pgpe", "iwpgpe", "riwpgpe", "cmaes", "model")


# ------------------------------------------------------------------------ learners


#: the age bins of ``share_by_age_*`` (a stored set's age: iterations since it was collected)
AGE_BINS: tuple[tuple[str, int, int], ...] = (
    ("0", 0, 0), ("1", 1, 1), ("2", 2, 2), ("3", 3, 3), ("4", 4, 4), ("5-9", 5, 9),
    ("10+", 10, 10**9),
)  # fmt: skip


def share_by_age(share_oldest_first: FloatArray) -> dict[str, float]:
    """A per-set weight share (oldest set first, as ``UpdateInfo`` gives it) summed by the
    sets' age, in the bins of :data:`AGE_BINS` (empty bins: 0)."""
    by_age = np.asarray(share_oldest_first, dtype=float)[::-1]  # age 0 first
    return {label: float(np.sum(by_age[lo : hi + 1])) for label, lo, hi in AGE_BINS}


class Learner(Protocol):
    """What the loop needs from a method: parameters to try, and an update from returns."""

    @property
    def iteration(self) -> int: ...

    def ask(self) -> tuple[FloatArray, Explorer | None]: ...

    def tell(
        self, batch: TrialBatch, *, mean_policy_success: bool | None = None
    ) -> dict[str, Any]: ...

    def rho(self) -> tuple[FloatArray, FloatArray]: ...


class PGPELearner:
    """PGPE, IW-PGPE and R-IW-PGPE: one :class:`~rpgpe_learner.learning.pgpe.RIWPGPE`, three
    settings.

    ``pgpe``: L = 0, S = 0; ``iwpgpe``: L = task.reuse, S = 0; ``riwpgpe``: L, S of the task.
    """

    def __init__(self, method: str, task: CartPoleTask | BasketballTask, dim: int, seed: int):
        from rpgpe_learner.learning.pgpe import RIWPGPE

        reuse = 0 if method == "pgpe" else task.reuse
        recursions = task.recursions if method == "riwpgpe" else 0
        self.opt = RIWPGPE(
            np.zeros(dim),
            np.full(dim, task.initial_std),
            variant=task.variant,  # type: ignore[arg-type]
            trials=task.trials,
            reuse=reuse,
            recursions=recursions,
            learning_rate=task.learning_rate,
            seed=seed,
            max_weight=task.max_weight,
            max_std_shift=task.max_std_shift,
            max_mean_kl=task.max_mean_kl,
            bound_penalty=task.bound_penalty,
            hold_kl=task.hold_kl,
        )

    @property
    def iteration(self) -> int:
        return int(self.opt.iteration)

    def ask(self) -> tuple[FloatArray, Explorer | None]:
        return self.opt.ask(), None

    def tell(self, batch: TrialBatch, *, mean_policy_success: bool | None = None) -> dict[str, Any]:
        hold = self.holds(mean_policy_success)
        info = self.opt.tell(batch.returns, valid=batch.valid, hold=hold)
        if info.applications == 0:  # nothing valid to learn from
            return {"applications": 0}
        share = np.asarray(info.weight_share_first)
        return {
            "ess_total": float(info.ess_total_first),
            "ess_current": float(info.ess_first[-1]),
            # share of the estimator's weight carried by data of earlier iterations (reuse)
            "old_data_weight": float(np.sum(share[:-1])),
            "kl": float(info.kl),
            "recursions": int(info.recursions),
            "mean_step": float(np.sum(info.mean_step_norms)),
            "std_mean": float(np.mean(self.opt.std)),
            # the recursion seen whole: the ESS at its last application of H, and the share
            # of the weight by the stored sets' age (iterations; 0: this iteration's) at its
            # first and at its last application
            "ess_total_last": float(info.ess_total_last),
            "share_by_age_first": share_by_age(info.weight_share_first),
            "share_by_age_last": share_by_age(info.weight_share_last),
            "held": hold,
        }

    def holds(self, mean_policy_success: bool | None) -> bool:
        """Whether this tell holds the mean within ``hold_kl``: after an evaluation of the
        mean policy (of the rho that sampled this iteration) that succeeded."""
        return bool(mean_policy_success) and self.opt.hold_kl < math.inf

    def rho(self) -> tuple[FloatArray, FloatArray]:
        return self.opt.mean.copy(), self.opt.std.copy()


class ReinforceLearner:
    """REINFORCE (Williams 1992): Gaussian noise on every action, one ``w`` for all trials."""

    def __init__(
        self, task: CartPoleTask | BasketballTask, n_outputs: int, dim: int, seed: int
    ) -> None:
        from rpgpe_learner.learning.reinforce import Reinforce

        self.dim = dim
        self.trials = task.trials
        self.opt = Reinforce(
            np.zeros(dim),
            n_outputs=n_outputs,
            action_std=task.initial_std,
            trials=task.trials,
            learning_rate=task.learning_rate,
            seed=seed,
        )

    @property
    def iteration(self) -> int:
        return int(self.opt.iteration)

    def ask(self) -> tuple[FloatArray, Explorer | None]:
        self.opt.begin()
        w = self.opt.params.reshape(1, -1)
        return np.repeat(w, self.trials, axis=0), self.opt

    def tell(self, batch: TrialBatch, *, mean_policy_success: bool | None = None) -> dict[str, Any]:
        info = self.opt.tell(batch.returns)
        return {"mean_step": float(info.step_norm)}

    def rho(self) -> tuple[FloatArray, FloatArray]:
        return self.opt.params.reshape(-1), np.zeros(self.dim)


class CMAESLearner:
    """CMA-ES (Hansen 2016, the ``cma`` package) as an outside peer: population ``N``,
    initial step size ``initial_std``, the same policy, start and budget as the PGPE family.

    ``cma`` minimises, so it is told ``-R``; its own random generator is seeded with
    ``seed + 1`` (``cma`` treats seed 0 as "draw one").  Not resumable from episode bags (its
    evolution paths and covariance are not recorded).
    """

    def __init__(self, task: CartPoleTask | BasketballTask, dim: int, seed: int) -> None:
        import cma

        self.dim = dim
        self.trials = task.trials
        self.es = cma.CMAEvolutionStrategy(
            np.zeros(dim),
            float(task.initial_std),
            {"popsize": task.trials, "seed": seed + 1, "verbose": -9},
        )
        self._iteration = 0
        self._pending: list[Any] | None = None

    @property
    def iteration(self) -> int:
        return self._iteration

    def ask(self) -> tuple[FloatArray, Explorer | None]:
        if self._pending is None:
            self._pending = self.es.ask()
        return np.array(self._pending, dtype=float), None

    def tell(self, batch: TrialBatch, *, mean_policy_success: bool | None = None) -> dict[str, Any]:
        assert self._pending is not None
        ok = np.asarray(batch.valid, dtype=bool)
        # an invalid trial ranks last (cma needs a value for every member of the population)
        worst = float(np.min(batch.returns[ok])) if ok.any() else 0.0
        fitness = [-float(r) if v else -worst + 1.0 for r, v in zip(batch.returns, ok, strict=True)]
        self.es.tell(self._pending, fitness)
        self._pending = None
        self._iteration += 1
        return {"sigma": float(self.es.sigma)}

    def rho(self) -> tuple[FloatArray, FloatArray]:
        mean = np.array(self.es.mean, dtype=float)
        std = float(self.es.sigma) * np.sqrt(np.array(self.es.C.diagonal(), dtype=float))
        return mean, std


def make_learner(
    method: str, task: CartPoleTask | BasketballTask, seed: int
) -> PGPELearner | ReinforceLearner | CMAESLearner | ModelLearner:
    """The learner of ``method`` for ``task`` (all methods share the task's learning rate;
    ``model`` needs its ``World`` attached, ``runtime.backends.model_world``)."""
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    policy = task.policy()
    if method == "model":
        if not isinstance(task, CartPoleTask):
            raise ValueError(
                "method model: expected the cartpole task, got the basketball (it has no "
                "learned model yet)"
            )
        return ModelLearner(task, policy.dim, seed)
    if method == "reinforce":
        return ReinforceLearner(task, len(task.joints), policy.dim, seed)
    if method == "cmaes":
        return CMAESLearner(task, policy.dim, seed)
    return PGPELearner(method, task, policy.dim, seed)
