"""``--method model``: the robot's previous experiences as a learned simulation model.

After every iteration the learner fits a model of what it cannot know in advance, the
robot's commanded joints under their PD controllers and the PS Move angular velocity that
results, from the recorded episodes only (:class:`EpisodeTrace`: ``/joint_commands``,
``/joint_states``, ``/psmove/imu``; never from MuJoCo), and searches for a better policy in
virtual trials: the learned arm driving the virtual cart-pole, whose equations are software
by design and used as they are (:class:`World`). Robot trials are spent on collecting data
and on checking what the model proposes.

The model (:class:`ArmModel`), per 2 ms control period:

- the joints: ``(q, qd)_{k+1} - (q, qd)_k`` linear in the tracking errors ``q_des - q``,
  ``qd_des - qd``, and ``q, qd, sin q, cos q`` (a PD controller plus gravity and friction,
  locally), by ridge regression on standardised features;
- the PS Move: ``omega_{k+1}`` linear in ``qd_{k+1}`` and ``qd_i sin q_j``, ``qd_i cos q_j``
  (the angular velocity of a hand on a chain of revolute joints is ``J(q) qd``).

Uncertainty: an ensemble of ``model_members`` models, the first fitted on every episode, the
others on bootstrap resamples of the episodes (PETS, Chua et al. 2018, with resampled
episodes, not steps: a step-level bootstrap of 2 ms steps would hide how much episodes
differ). A candidate policy's virtual return is its mean over the members. The default is
one model (``rpgpe reproduce model_choice``: the ensemble of four did worse on this task).

The search's objective (``search_score``): the virtual return, less ``model_margin_weight``
per rad by which the pole's worst angle of the success window exceeds ``model_margin``
(default 0.15 rad, half the success angle, chosen by ``model_choice``: it asks the model
for a swing-up that holds the pole with room to spare).

The search: one CMA-ES (the ``cma`` package) lives across iterations, ``model_generations``
generations of ``model_population`` virtual candidates per iteration, started where it
stopped (the model changes, the search goes on). rho's mean is its mean; the next
iteration's robot trials are that mean and ``N - 1`` samples of its search distribution
(iteration 0: ``N`` samples around zero, ``initial_std``, as the other methods start).

Per iteration it reports (``tell``'s diagnostics, in summary.json): the held-out prediction
error of the model fitted before the iteration's episodes, simulated open loop over each of
them from its recorded commands (PS Move angular velocity RMSE, rad/s, and joint RMSE, rad),
the model's return for rho's mean, and the seconds spent fitting and searching.

Robustness (``model_starts`` > 0): each candidate's virtual trials run from that many
perturbed starts of the pole and the arm, drawn afresh each generation (the same for every
candidate of a generation), and its virtual return is the mean over starts and members. The
virtual cart-pole's start is software, so perturbing it is exact; the arm's start is the
model's.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from rpgpe_learner.learning.tasks import CartPoleEpisode, CartPoleTask
from rpgpe_learner.learning.trials import Explorer, TrialBatch

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class EpisodeTrace:
    """One recorded cart-pole episode as arrays: ``q``, ``qd`` (T + 1, J) the commanded
    joints at t_0..t_T (``/joint_states``), ``q_des``, ``qd_des`` (T, J) the command at
    t_0..t_{T-1} (``/joint_commands``), ``gyro`` (T,) the PS Move's pitch rate at t_1..t_T
    (``/psmove/imu``)."""

    q: FloatArray
    qd: FloatArray
    q_des: FloatArray
    qd_des: FloatArray
    gyro: FloatArray

    def __post_init__(self) -> None:
        t = self.q_des.shape[0]
        j = self.q.shape[1] if self.q.ndim == 2 else -1
        shapes = {
            "q": (t + 1, j), "qd": (t + 1, j), "q_des": (t, j), "qd_des": (t, j), "gyro": (t,),
        }  # fmt: skip
        for name, shape in shapes.items():
            a = getattr(self, name)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"{name}: expected finite values of shape {shape}, got {a.shape}")


def dynamics_features(q: FloatArray, qd: FloatArray, q_des: FloatArray, qd_des: FloatArray) -> Any:
    """Features of the joints' step (..., 6 J + 1), the last one constant."""
    one = np.ones((*q.shape[:-1], 1))
    return np.concatenate([q_des - q, qd_des - qd, q, qd, np.sin(q), np.cos(q), one], axis=-1)


def gyro_features(q: FloatArray, qd: FloatArray) -> Any:
    """Features of the PS Move's angular velocity (..., J (2 J + 1) + 1): ``qd`` and every
    ``qd_i sin q_j``, ``qd_i cos q_j``, the last one constant."""
    sc = np.concatenate([np.sin(q), np.cos(q)], axis=-1)  # (..., 2J)
    prod = (sc[..., :, None] * qd[..., None, :]).reshape(*q.shape[:-1], -1)
    return np.concatenate([qd, prod, np.ones((*q.shape[:-1], 1))], axis=-1)


@dataclass(frozen=True)
class Ridge:
    """A linear map fitted by ridge regression (penalty ``ridge`` times the rows) on
    standardised features; a constant feature is left as it is."""

    mu: FloatArray
    sd: FloatArray
    w: FloatArray

    @classmethod
    def fit(cls, x: FloatArray, y: FloatArray, ridge: float) -> Ridge:
        mu, sd = x.mean(axis=0), x.std(axis=0)
        const = sd < 1e-12
        mu[const], sd[const] = 0.0, 1.0
        xs = (x - mu) / sd
        a = xs.T @ xs + ridge * x.shape[0] * np.eye(x.shape[1])
        return cls(mu=mu, sd=sd, w=np.linalg.solve(a, xs.T @ y))

    def __call__(self, x: FloatArray) -> Any:
        return ((x - self.mu) / self.sd) @ self.w

    def affine(self) -> tuple[FloatArray, FloatArray]:
        """``(a, b)`` with ``self(x) == x @ a + b`` (to rounding)."""
        a = self.w / self.sd[:, None]
        return a, -(self.mu @ a)


@dataclass(frozen=True)
class ArmModel:
    """The learned arm: the joints' step and the PS Move's angular velocity."""

    joints: Ridge
    gyro: Ridge

    @classmethod
    def fit(cls, traces: Sequence[EpisodeTrace], ridge: float) -> ArmModel:
        if not traces:
            raise ValueError("traces: expected at least one recorded episode, got none")
        x = np.concatenate(
            [dynamics_features(t.q[:-1], t.qd[:-1], t.q_des, t.qd_des) for t in traces]
        )
        y = np.concatenate(
            [np.concatenate([np.diff(t.q, axis=0), np.diff(t.qd, axis=0)], axis=1) for t in traces]
        )
        g = np.concatenate([gyro_features(t.q[1:], t.qd[1:]) for t in traces])
        w = np.concatenate([t.gyro for t in traces])[:, None]
        return cls(joints=Ridge.fit(x, y, ridge), gyro=Ridge.fit(g, w, ridge))

    def step(
        self, q: FloatArray, qd: FloatArray, q_des: FloatArray, qd_des: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(q, qd, omega)`` one control period later."""
        d = self.joints(dynamics_features(q, qd, q_des, qd_des))
        n = q.shape[-1]
        q2, qd2 = q + d[..., :n], qd + d[..., n:]
        return q2, qd2, self.gyro(gyro_features(q2, qd2))[..., 0]


class Ensemble:
    """The members' maps stacked, to step many rows of many members at once: row ``i`` of
    a batch of ``P * K`` rows is member ``i % K``."""

    def __init__(self, members: Sequence[ArmModel]) -> None:
        self.k = len(members)
        ja = [m.joints.affine() for m in members]
        ga = [m.gyro.affine() for m in members]
        self.ja, self.jb = np.stack([a for a, _ in ja]), np.stack([b for _, b in ja])
        self.ga, self.gb = np.stack([a for a, _ in ga]), np.stack([b for _, b in ga])

    def step(
        self, q: FloatArray, qd: FloatArray, q_des: FloatArray, qd_des: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`ArmModel.step` of every row by its member."""
        b, n = q.shape
        x = dynamics_features(q, qd, q_des, qd_des).reshape(b // self.k, self.k, -1)
        d = (np.einsum("pkf,kfo->pko", x, self.ja) + self.jb).reshape(b, 2 * n)
        q2, qd2 = q + d[:, :n], qd + d[:, n:]
        g = gyro_features(q2, qd2).reshape(b // self.k, self.k, -1)
        w = (np.einsum("pkf,kfo->pko", g, self.ga) + self.gb).reshape(b)
        return q2, qd2, w


def fit_ensemble(
    traces: Sequence[EpisodeTrace], members: int, ridge: float, rng: np.random.Generator
) -> list[ArmModel]:
    """``members`` models: the first on every episode, the others on bootstrap resamples of
    the episodes (drawn from ``rng``)."""
    out = [ArmModel.fit(traces, ridge)]
    for _ in range(members - 1):
        pick = rng.integers(0, len(traces), len(traces))
        out.append(ArmModel.fit([traces[i] for i in pick], ridge))
    return out


def prediction_error(model: ArmModel, traces: Sequence[EpisodeTrace]) -> dict[str, float]:
    """The model simulated open loop over each episode from its recorded start and
    commands: RMSE of the PS Move's angular velocity (rad/s) and of the joints (rad), over
    every step of every episode, and the recorded angular velocity's RMS for scale."""
    q = np.stack([t.q[0] for t in traces])
    qd = np.stack([t.qd[0] for t in traces])
    q_des = np.stack([t.q_des for t in traces], axis=1)  # (T, E, J)
    qd_des = np.stack([t.qd_des for t in traces], axis=1)
    gyro = np.stack([t.gyro for t in traces], axis=1)  # (T, E)
    qs = np.stack([t.q for t in traces], axis=1)
    se_w = se_q = 0.0
    for k in range(q_des.shape[0]):
        q, qd, w = model.step(q, qd, q_des[k], qd_des[k])
        se_w += float(np.sum((w - gyro[k]) ** 2))
        se_q += float(np.sum((q - qs[k + 1]) ** 2))
    n = gyro.size
    return {
        "gyro_rmse": (se_w / n) ** 0.5,
        "joint_rmse": (se_q / (n * q.shape[-1])) ** 0.5,
        "gyro_rms": float(np.sqrt(np.mean(gyro**2))),
    }


@dataclass(frozen=True)
class World:
    """What the learner knows without a model, given by the runtime: the commanded joints'
    ranges (the robot's description), the virtual cart-pole (``step``: state (B, 4) and
    force (B,) to the next state; ``force``: the PS Move's pitch rate (B,) to the force) and
    which axis of the PS Move's gyro is that pitch rate (``gyro_axis``)."""

    lower: FloatArray
    upper: FloatArray
    step: Callable[[FloatArray, FloatArray], FloatArray]
    force: Callable[[FloatArray], FloatArray]
    gyro_axis: int = 1


def virtual_trials(
    task: CartPoleTask,
    world: World,
    models: Sequence[ArmModel],
    params: FloatArray,
    q0: FloatArray,
    qd0: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Every row of ``params`` (P, dim) in every model: ``(returns, successes)``, (P, K).

    The trial is the robot's (``learning.tasks.CartPoleEpisode``: the same policy, command,
    reward and success), the robot replaced by the model, from the joints' start ``q0``,
    ``qd0`` and the cart-pole hanging at rest.
    """
    ret, succ, _ = rollout(task, world, models, params, q0, qd0)
    return ret, succ


def rollout(
    task: CartPoleTask,
    world: World,
    models: Sequence[ArmModel],
    params: FloatArray,
    q0: FloatArray,
    qd0: FloatArray,
    starts: tuple[FloatArray, FloatArray] | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`virtual_trials` and the pole's worst angle of the success window, (P, K);
    with ``starts`` = ``(arm offsets (S, J), pole offsets (S, 2))`` every candidate runs
    from each of the S perturbed starts in every model, (P, S * K)."""
    if starts is None:
        starts = (np.zeros((1, q0.size)), np.zeros((1, 2)))
    arm_off, pole_off = starts
    p, k, s = params.shape[0], len(models), arm_off.shape[0]
    # candidate-major, then start, then model: row (i * s + j) * k + m (Ensemble: member m)
    rows = np.repeat(params, s * k, axis=0)
    b = p * s * k
    q = q0[None] + np.repeat(np.tile(arm_off, (p, 1)), k, axis=0)
    qd = np.repeat(qd0[None], b, axis=0)
    ep = CartPoleEpisode(task, rows, q, world.lower, world.upper)
    state = np.zeros((b, 4))
    state[:, 2:] = np.repeat(np.tile(pole_off, (p, 1)), k, axis=0)
    state[:, 2] += np.pi
    arm = Ensemble(models)
    for _ in range(task.steps):
        q_des, qd_des = ep.step(q, state[:, [2, 3, 1]])
        q, qd, w = arm.step(q, qd, q_des, qd_des)
        state = world.step(state, world.force(w))
    return (
        ep.returns.reshape(p, s * k),
        ep.success().reshape(p, s * k).astype(float),
        ep.max_abs_psi_window.reshape(p, s * k),
    )


def draw_starts(task: CartPoleTask, rng: np.random.Generator, joints: int) -> Any:
    """``model_starts`` perturbed starts for :func:`rollout` (None with ``model_starts`` 0):
    uniform within the task's half-widths, as ``learning.tasks.Perturbation`` draws the
    robustness check's."""
    if task.model_starts == 0:
        return None
    n = task.model_starts
    arm = rng.uniform(-task.model_start_arm, task.model_start_arm, (n, joints))
    half = np.array([task.model_start_pole_angle, task.model_start_pole_velocity])
    return arm, rng.uniform(-half, half, (n, 2))


def search_score(task: CartPoleTask, returns: FloatArray, worst: FloatArray) -> Any:
    """What the search maximises, per candidate: the mean over the members of the return,
    less ``model_margin_weight`` per rad by which the pole's worst angle of the success
    window exceeds ``model_margin`` (``model_margin`` 0: the return alone)."""
    if task.model_margin > 0.0:
        excess = np.maximum(0.0, worst - task.model_margin)
        returns = returns - task.model_margin_weight * excess
    return returns.mean(axis=1)


class ModelLearner:
    """``--method model`` (see the module docstring): ``tell`` needs the iteration's
    episodes as read back from its bags (``episodes=``), and :meth:`attach` the
    :class:`World` before the first tell."""

    needs_episodes = True

    def __init__(self, task: CartPoleTask, dim: int, seed: int) -> None:
        import cma

        self.task = task
        self.dim = dim
        self.trials = task.trials
        self.seed = seed
        self.rng = np.random.default_rng([seed, 26])
        self.es = cma.CMAEvolutionStrategy(
            np.zeros(dim),
            float(task.initial_std),
            {"popsize": task.model_population, "seed": seed + 1, "verbose": -9},
        )
        self.world: World | None = None
        self.data: list[list[EpisodeTrace]] = []  # per iteration, in trial order
        self.models: list[ArmModel] = []
        self._iteration = 0
        self._pending: FloatArray | None = None

    def attach(self, world: World) -> None:
        self.world = world

    @property
    def iteration(self) -> int:
        return self._iteration

    def ask(self) -> tuple[FloatArray, Explorer | None]:
        if self._pending is None:
            n = self.trials
            with threadpool_limits(limits=1, user_api="blas"):
                if self._iteration == 0:
                    rows = np.array(self.es.ask(n), dtype=float)
                else:
                    more = np.array(self.es.ask(n - 1), dtype=float)
                    rows = np.vstack([self.rho()[0][None], more])
            self._pending = rows
        return self._pending.copy(), None

    def tell(
        self,
        batch: TrialBatch,
        *,
        mean_policy_success: bool | None = None,
        episodes: Sequence[EpisodeTrace] | None = None,
    ) -> dict[str, Any]:
        if self.world is None:
            raise RuntimeError("ModelLearner.tell: attach(world) first")
        if episodes is None or len(episodes) != self.trials:
            got = "none" if episodes is None else len(episodes)
            raise ValueError(
                f"method model: expected the {self.trials} recorded episodes of iteration "
                f"{self._iteration}, got {got}"
            )
        # one BLAS thread: sums in another order give another search (CMA-ES amplifies the
        # last bit), so a run is reproducible from its seed on any machine
        with threadpool_limits(limits=1, user_api="blas"):
            return self._tell(episodes)

    def _tell(self, episodes: Sequence[EpisodeTrace]) -> dict[str, Any]:
        assert self.world is not None
        t0 = time.perf_counter()
        diag: dict[str, Any] = {}
        if self.models:  # held out: the model fitted before these episodes
            for key, v in prediction_error(self.models[0], episodes).items():
                diag[f"model_heldout_{key}"] = v
        self.data.append(list(episodes))
        history = self.task.model_history
        recent = self.data[-history:] if history > 0 else self.data
        traces = [t for it in recent for t in it]
        self.models = fit_ensemble(traces, self.task.model_members, self.task.model_ridge, self.rng)
        q0 = np.mean([t.q[0] for t in traces], axis=0)
        qd0 = np.mean([t.qd[0] for t in traces], axis=0)
        t1 = time.perf_counter()
        for _ in range(self.task.model_generations):
            cand = np.array(self.es.ask(), dtype=float)
            starts = draw_starts(self.task, self.rng, q0.size)
            ret, _, worst = rollout(self.task, self.world, self.models, cand, q0, qd0, starts)
            self.es.tell(list(cand), list(-search_score(self.task, ret, worst)))
        t2 = time.perf_counter()
        ret, succ = virtual_trials(self.task, self.world, self.models, self.rho()[0][None], q0, qd0)
        self._pending = None
        self._iteration += 1
        diag.update(
            model_episodes=len(traces),
            model_return=float(ret.mean()),
            model_success=float(succ.mean()),
            model_fit_s=t1 - t0,
            model_search_s=t2 - t1,
            sigma=float(self.es.sigma),
        )
        return diag

    def rho(self) -> tuple[FloatArray, FloatArray]:
        mean = np.array(self.es.mean, dtype=float)
        std = float(self.es.sigma) * np.sqrt(np.array(self.es.C.diagonal(), dtype=float))
        return mean, std
