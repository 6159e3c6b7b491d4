"""REINFORCE (Williams 1992) with Gaussian action noise, the paper's baseline method.

The policy mean is linear in its parameters, ``mu_j(z) = w_j . f(z)`` with ``f`` the
``features`` of :class:`~rpgpe_learner.learning.policies.FeedbackPolicy` or
:class:`~rpgpe_learner.learning.policies.FeedforwardPolicy`; actions are ``u = mu + sigma_a xi``,
``xi ~ N(0, I)``, drawn anew at every step.  ``w`` has layout (J, F).

One iteration over ``N`` trials run side by side (batch ``B = N``)::

    learner.begin()
    for t in steps:
        u = learner.act(policy.features(z), mean_action)   # (N, J), also accumulates e_n
    info = learner.tell(returns)                            # (N,)

Eligibility of trial ``n``: ``e_n = sum_t grad_w log pi(u_t | z_t, w)
= sum_t (xi_t / sigma_a) f(z_t)^T`` (J, F).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Reinforce", "ReinforceInfo", "reinforce_gradient"]


def reinforce_gradient(
    eligibilities: ArrayLike, returns: ArrayLike, baseline: float = 0.0
) -> NDArray:
    """Raw REINFORCE estimate ``(1/N) sum_n (R_n - b) e_n`` of ``grad_w J(w)`` (Williams 1992).

    Parameters
    ----------
    eligibilities : array (N, J, F)
        ``e_n = sum_t grad_w log pi(u_t | z_t, w)``.
    returns : array (N,)
    baseline : float

    Returns
    -------
    array (J, F)
    """
    e = np.asarray(eligibilities, dtype=float)
    r = np.asarray(returns, dtype=float) - baseline
    return np.mean(r[:, None, None] * e, axis=0)


@dataclass(frozen=True)
class ReinforceInfo:
    """Diagnostics of one REINFORCE update.

    Attributes
    ----------
    iteration : int
    baseline, return_scale : float
        ``r_n = (R_n - baseline) / return_scale``.
    step_norm : float
        ``||Delta w||``.
    """

    iteration: int
    baseline: float
    return_scale: float
    step_norm: float


class Reinforce:
    """Episodic REINFORCE with a baseline, batched over the ``N`` trials of an iteration.

    Parameters
    ----------
    mean_params : array_like (J * F,) or (J, F)
        Initial ``w``.
    n_outputs : int
        ``J``.
    action_std : float
        ``sigma_a`` of the Gaussian exploration noise on every action.
    trials : int
        ``N`` trials per update.
    learning_rate : float
        ``epsilon``.
    seed : int or None
        Iteration ``k`` draws its noise from ``default_rng([seed, k])``.
    baseline : {"optimal", "mean", "none"}
        ``"optimal"``: ``b = sum_n ||e_n||^2 R_n / sum_n ||e_n||^2`` (the variance-minimising
        scalar baseline, Williams 1992 / Peters & Schaal 2008); ``"mean"``: mean return.

    Notes
    -----
    Decisions, chosen to mirror :class:`~rpgpe_learner.learning.pgpe.RIWPGPE` so that the same
    learning rate is comparable: returns are normalised, ``r = (R - b) / std(R)`` (floored at
    ``1e-12 max|R|``), and the step is preconditioned by the diagonal of the Fisher matrix of
    the trajectory distribution, ``F_k = mean_n sum_t f_k(z_t)^2 / sigma_a^2``, i.e.
    ``Delta w = epsilon mean_n[r_n e_n] / F`` -- the analogue of PGPE's
    ``Delta mu = epsilon sigma^2 grad_mu J`` (``1/sigma^2`` is the Fisher of ``p(w | rho)``).
    """

    def __init__(
        self,
        mean_params: ArrayLike,
        *,
        n_outputs: int,
        action_std: float,
        trials: int = 10,
        learning_rate: float = 0.05,
        seed: int | None = None,
        baseline: Literal["optimal", "mean", "none"] = "optimal",
    ) -> None:
        if isinstance(n_outputs, bool) or not isinstance(n_outputs, int) or n_outputs < 1:
            raise ValueError(f"n_outputs: expected an integer >= 1, got {n_outputs!r}")
        w = np.array(mean_params, dtype=float)
        if w.ndim == 1 and w.size % n_outputs == 0 and w.size > 0:
            w = w.reshape(n_outputs, -1)
        if w.ndim != 2 or w.shape[0] != n_outputs or w.shape[1] < 1:
            raise ValueError(
                f"mean_params: expected shape ({n_outputs}, F) or ({n_outputs} * F,), "
                f"got {np.shape(mean_params)}"
            )
        if not np.all(np.isfinite(w)):
            raise ValueError("mean_params: expected finite values, got non-finite entries")
        if not (isinstance(action_std, int | float) and math.isfinite(action_std)):
            raise ValueError(f"action_std: expected a finite number > 0, got {action_std!r}")
        if action_std <= 0:
            raise ValueError(f"action_std: expected a finite number > 0, got {action_std!r}")
        if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
            raise ValueError(f"trials: expected an integer >= 1, got {trials!r}")
        lr_ok = isinstance(learning_rate, int | float) and math.isfinite(learning_rate)
        if not lr_ok or learning_rate <= 0:
            raise ValueError(f"learning_rate: expected a finite number > 0, got {learning_rate!r}")
        if baseline not in ("optimal", "mean", "none"):
            raise ValueError(
                f"baseline: expected one of ('optimal', 'mean', 'none'), got {baseline!r}"
            )
        if seed is None:
            seed = int(np.random.SeedSequence().entropy)  # type: ignore[arg-type]
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
        self._w = w
        self.n_outputs = n_outputs
        self.action_std = float(action_std)
        self.trials = trials
        self.learning_rate = float(learning_rate)
        self.seed = seed
        self.baseline = baseline
        self.iteration = 0
        self._rng: np.random.Generator | None = None
        self._elig = np.zeros((trials, *w.shape))
        self._fisher = np.zeros((trials, w.shape[1]))
        self.last_update: ReinforceInfo | None = None

    @property
    def params(self) -> NDArray:
        """Current ``w`` (J, F) (a copy)."""
        return self._w.copy()

    @property
    def eligibilities(self) -> NDArray:
        """Accumulated ``e_n`` (N, J, F) of the current iteration (a copy)."""
        return self._elig.copy()

    def begin(self) -> None:
        """Start iteration ``k``: reset the eligibilities, seed ``default_rng([seed, k])``."""
        self._rng = np.random.default_rng([self.seed, self.iteration])
        self._elig[...] = 0.0
        self._fisher[...] = 0.0

    def mean_action(self, features: ArrayLike) -> NDArray:
        """``mu(z) = w f(z)`` for features (B, F) -> (B, J), row by row."""
        f = self._features(features)
        return np.sum(self._w[None, :, :] * f[:, None, :], axis=-1)

    def _features(self, features: ArrayLike) -> NDArray:
        f = np.asarray(features, dtype=float)
        if f.shape != (self.trials, self._w.shape[1]):
            raise ValueError(
                f"features: expected shape ({self.trials}, {self._w.shape[1]}), got {f.shape}"
            )
        return f

    def act(self, features: ArrayLike, mean_action: ArrayLike | None = None) -> NDArray:
        """Sample ``u = mu + sigma_a xi`` (N, J) and accumulate the eligibilities.

        Parameters
        ----------
        features : array (N, F)
            ``f(z_t)`` of each trial.
        mean_action : array (N, J), optional
            ``mu(z_t)`` if already computed (must equal ``w f``); default computed here.
        """
        if self._rng is None:
            raise ValueError("act: expected begin() to start an iteration first, got act()")
        f = self._features(features)
        if mean_action is None:
            mu = self.mean_action(f)
        else:
            mu = np.asarray(mean_action, dtype=float)
            if mu.shape != (self.trials, self.n_outputs):
                raise ValueError(
                    f"mean_action: expected shape ({self.trials}, {self.n_outputs}), got {mu.shape}"
                )
        xi = self._rng.standard_normal((self.trials, self.n_outputs))
        # grad_w log N(u | w f, sigma^2) = (u - w f) / sigma^2 f^T = (xi / sigma) f^T
        self._elig += (xi / self.action_std)[:, :, None] * f[:, None, :]
        self._fisher += f * f / self.action_std**2
        return mu + self.action_std * xi

    def tell(self, returns: ArrayLike) -> ReinforceInfo:
        """Update ``w`` from the returns of the ``N`` trials of this iteration."""
        if self._rng is None:
            raise ValueError("returns: expected begin() and act() before tell(), got tell()")
        R = np.asarray(returns, dtype=float)
        if R.shape != (self.trials,):
            raise ValueError(f"returns: expected shape ({self.trials},), got {R.shape}")
        if not np.all(np.isfinite(R)):
            raise ValueError(f"returns: expected finite values, got {R.tolist()}")
        e = self._elig
        if self.baseline == "optimal":
            e2 = np.sum(e * e, axis=(1, 2))
            b = float(np.sum(e2 * R) / np.sum(e2)) if np.sum(e2) > 0 else float(np.mean(R))
        elif self.baseline == "mean":
            b = float(np.mean(R))
        else:
            b = 0.0
        floor = max(1e-12 * float(np.max(np.abs(R))), np.finfo(float).tiny)
        scale = max(float(np.std(R)), floor)
        g = reinforce_gradient(e, (R - b) / scale)
        fisher = np.mean(self._fisher, axis=0)
        safe = np.where(fisher > 0, fisher, 1.0)
        step = np.where(fisher > 0, self.learning_rate * g / safe, 0.0)
        self._w = self._w + step
        info = ReinforceInfo(self.iteration, b, scale, float(np.linalg.norm(step)))
        self.last_update = info
        self.iteration += 1
        self._rng = None
        return info
