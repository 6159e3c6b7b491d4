"""The in-process learning loop: ask -> run the trials -> tell, all cores in one process.

The learner talks to trials through one narrow interface, :class:`TrialBackend`:
``run(iteration, params, explorer=None) -> TrialBatch``. The in-process backends below step
a batch of MuJoCo robots and virtual cart-poles in lockstep; the ROS transport implements the
same interface over topics (``learner_node.py``). Both use the episode logic of ``tasks.py``,
so for one seed they compute the same returns.

This module composes the other packages' cores; they are imported here only.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from rpgpe_learner import config as cfg
from rpgpe_learner.tasks import (
    BasketballPlan,
    BasketballTask,
    CartPoleEpisode,
    CartPoleTask,
    basketball_terminal_reward,
    control_cost,
    plan_basketball,
)

FloatArray = NDArray[np.float64]
METHODS = ("reinforce", "pgpe", "iwpgpe", "riwpgpe", "cmaes")
TASKS = ("cartpole", "basketball")


@dataclass
class TrialBatch:
    """What a batch of trials gave back: one entry per trial (row of ``params``)."""

    returns: FloatArray
    valid: NDArray[np.bool_]
    success: NDArray[np.bool_]
    components: dict[str, FloatArray] = field(default_factory=dict)
    extras: dict[str, FloatArray] = field(default_factory=dict)
    robot_time: float = 0.0  # simulated seconds of this batch (all trials together)


class IterationIncomplete(RuntimeError):
    """A trial of the iteration stayed invalid after its retries: the run stops before
    the iteration is told to the learner or recorded (so no iteration ever has fewer than
    N valid trials); what was completed is kept and ``--resume`` runs the rest."""


class Explorer(Protocol):
    """Per-step action exploration (REINFORCE): actions from features and mean actions."""

    def act(self, features: FloatArray, mean_action: FloatArray) -> FloatArray: ...


class TrialBackend(Protocol):
    def run(
        self, iteration: int, params: FloatArray, explorer: Explorer | None = None
    ) -> TrialBatch: ...


# ------------------------------------------------------------------------ cart-pole


class _InProcessBackend:
    """What both in-process backends share: the scene's simulator, one per batch size."""

    #: rows of a batch are independent trials: ``run_loop`` may append the mean policy's
    #: evaluation as one more row of the learning batch
    extra_rows = True

    def __init__(
        self,
        task: CartPoleTask | BasketballTask,
        scene: str,
        sim_params: dict[str, Any] | None,
        log: bool,
    ) -> None:
        from robot_sim_bridge import sim

        self._sim_mod = sim
        self.sim_params = dict(sim_params if sim_params is not None else default_sim_params())
        self.sim_params["scene"] = scene
        self.log = log
        self.last_log: dict[str, Any] = {}
        self._sims: dict[int, Any] = {}
        self.joint_idx = sim.joint_indices(task.joints)

    def _sim(self, b: int) -> Any:
        if b not in self._sims:
            self._sims[b] = self._sim_mod.CBiSimBatch(b, **self.sim_params)
        sim = self._sims[b]
        if self.torque_noise > 0.0:  # fresh, seeded generators for every batch
            sim.set_torque_noise(
                self.torque_noise, [self.noise_seed * 100_003 + i for i in range(b)]
            )
        return sim

    #: execution noise for evaluations (``CBiSimBatch.set_torque_noise``); 0: exact robot
    torque_noise = 0.0
    noise_seed = 0
    #: basketball: called as ``observer(k, sim)`` after each control step k >= 1 (the
    #: throw and the flight; ``rpgpe video`` films with it); None: nothing is called
    observer: Callable[[int, Any], None] | None = None


class CartPoleInProcess(_InProcessBackend):
    """Batched cart-pole trials: N MuJoCo CB-i robots, N virtual cart-poles, one loop."""

    def __init__(
        self,
        task: CartPoleTask,
        *,
        sim_params: dict[str, Any] | None = None,
        cartpole_params: dict[str, Any] | None = None,
        log: bool = False,
    ) -> None:
        from psmove_bridge.cartpole import CartPoleParams

        super().__init__(task, "cartpole", sim_params, log)
        self.task = task
        cp = dict(cartpole_params if cartpole_params is not None else default_cartpole_params())
        self.cartpole = CartPoleParams.from_dict(cp)

    def run(
        self, iteration: int, params: FloatArray, explorer: Explorer | None = None
    ) -> TrialBatch:
        from psmove_bridge.cartpole import CartPole, force_from_gyro

        b = params.shape[0]
        sim = self._sim(b)
        sim.reset()
        pole = CartPole(self.cartpole, batch=b)
        pole.reset()
        idx = self.joint_idx
        q_all = sim.qpos()
        ep = CartPoleEpisode(self.task, params, q_all[:, idx], sim.q_min[idx], sim.q_max[idx])
        if explorer is not None:
            ep.explorer = explorer
        cp = self.cartpole
        k_steps = self.task.steps
        logs = _Log(self.log, k_steps, b)
        joints = self.task.joints
        if logs.on:
            logs.initial = {"q": q_all, "qd": sim.qvel(), "cartpole": pole.state.copy()}
        for k in range(k_steps):
            q = sim.qpos()
            z = pole.observation()
            q_des, qd_des = ep.step(q[:, idx], z)
            sim.command(q_des, qd_des, joints)
            sim.step()
            gyro = sim.psmove_angular_velocity()
            force = force_from_gyro(gyro[:, cp.gyro_axis], cp.gyro_gain, cp.force_limit)
            state = pole.step(force)
            if logs.on:  # commands at t_k, everything else at t_{k+1}
                logs.put(
                    k,
                    q_des=q_des,
                    qd_des=qd_des,
                    q=sim.qpos(),
                    qd=sim.qvel(),
                    tau=sim.torques(),
                    gyro=gyro,
                    force=force,
                    cartpole=state,
                )
        self.last_log = dict(logs.data, **{f"initial_{k}": v for k, v in logs.initial.items()})
        comps = ep.components()
        return TrialBatch(
            returns=ep.returns.copy(),
            valid=np.ones(b, dtype=bool),
            success=ep.success(),
            components=comps,
            extras={"max_abs_psi_last_window": ep.max_abs_psi_window.copy()},
            robot_time=b * self.task.duration,
        )

    @staticmethod
    def merge_logs(logs: list[dict[str, Any]]) -> dict[str, Any]:
        """The ``last_log`` of consecutive row chunks of one batch, as one batch's
        (``workers.ParallelBackend``): per-step arrays (steps, B, ...) joined on axis 1,
        the ``initial_*`` states (B, ...) on axis 0."""
        return {
            k: np.concatenate([log[k] for log in logs], axis=0 if k.startswith("initial_") else 1)
            for k in logs[0]
        }


class _Log:
    """Preallocated per-step arrays of a batch run (only when asked: recording, plots)."""

    def __init__(self, on: bool, steps: int, batch: int) -> None:
        self.on = on
        self.steps, self.batch = steps, batch
        self.data: dict[str, FloatArray] = {}
        self.initial: dict[str, FloatArray] = {}

    def put(self, k: int, **values: Any) -> None:
        for name, v in values.items():
            a = np.asarray(v, dtype=float)
            if name not in self.data:
                self.data[name] = np.zeros((self.steps, *a.shape))
            self.data[name][k] = a


# ------------------------------------------------------------------------ basketball


class BasketballInProcess(_InProcessBackend):
    """Batched basketball shots: the whole desired trajectory is planned, then executed;
    the crossing point comes from the stereo ball tracker on rendered images.

    Each robot keeps flying (arm holding its final posture) until its tracker reports the
    descending crossing of the goal plane or ``flight_timeout`` has passed.
    """

    def __init__(
        self,
        task: BasketballTask,
        *,
        sim_params: dict[str, Any] | None = None,
        tracker_params: dict[str, Any] | None = None,
        log: bool = False,
        cache_static: bool = True,
    ) -> None:
        from robot_sim_bridge import sim

        super().__init__(task, "basketball", sim_params, log)
        self.cache_static = cache_static  # StereoRig: the static geoms rendered once
        self.task = task
        self.tracker_params = dict(
            tracker_params if tracker_params is not None else default_tracker_params()
        )
        self.tracker_params["plane_height"] = task.plane_height
        self._rig: Any = None
        k = task.steps
        nominal = [sim.nominal_basketball_trajectory(i * task.dt) for i in range(k)]
        self.nominal_velocity = np.array([qd for _, qd in nominal])

    def rig(self, sim: Any) -> Any:
        if self._rig is None:
            self._rig = sim.stereo_rig(cache_static=self.cache_static)
            self.calibration = self._rig.calibration()
        return self._rig

    def run(
        self, iteration: int, params: FloatArray, explorer: Explorer | None = None
    ) -> TrialBatch:
        from ball_tracker.stereo import BallTracker

        task = self.task
        b = params.shape[0]
        sim = self._sim(b)
        sim.reset()
        rig = self.rig(sim)
        P_l, P_r = self.calibration.projection_matrices()
        T = self.calibration.T_world_left()
        trackers = [
            BallTracker.from_params(self.tracker_params, P_left=P_l, P_right=P_r, T_world_left=T)
            for _ in range(b)
        ]
        idx = self.joint_idx
        q0 = sim.qpos()[0, idx]
        plan = plan_basketball(
            task, params, q0, self.nominal_velocity, sim.q_min[idx], sim.q_max[idx], explorer
        )
        k_steps = task.steps
        n_j = len(idx)
        q_meas = np.empty((b, k_steps, n_j))
        q_target = np.empty_like(q_meas)
        theta_des = np.broadcast_to(q0, (b, n_j)).copy()
        done = np.zeros(b, dtype=bool)
        sent = np.zeros(b, dtype=bool)
        crossings = np.full((b, 3), np.nan)
        true_crossings = np.full((b, 2), np.nan)  # the simulator's ball, for the tracker's error
        end_time = np.zeros(b)
        end_reason = ["timeout"] * b  # sim_node's sim/trial_done frame_id
        frames: list[list[Any]] = [[] for _ in range(b)]
        flight_steps = round(task.flight_timeout / task.dt)
        rate = rig.rate_hz
        next_frame = 0
        dt_ns = round(task.dt * 1e9)

        def frame(k: int) -> None:
            # what sim_node publishes and tracker_node sees: a pair whenever a frame is due,
            # stamped k * dt in integer nanoseconds, converted back as tracker_node does
            nonlocal next_frame
            t_sim = k * task.dt
            if t_sim < next_frame / rate - 1e-9:
                return
            next_frame = int(np.floor(t_sim * rate + 1e-9)) + 1
            ns = k * dt_ns
            t = ns // 1_000_000_000 + 1e-9 * (ns % 1_000_000_000)
            for i in np.flatnonzero(~done):
                left, right = rig.render(sim.data(i))
                xyz = trackers[i].add(t, left, right)
                if self.log:
                    frames[i].append((t, left, right, xyz))
                if trackers[i].complete and not sent[i]:
                    c = trackers[i].crossing(extrapolate=False)
                    if c is not None:
                        crossings[i], sent[i] = c, True

        frame(0)  # the pair published at reset
        k = 0
        prev_ball = sim.ball_position()  # the ball's position one step before, in flight
        while not done.all():
            if k < k_steps:
                q_meas[:, k] = sim.qpos()[:, idx]
                q_target[:, k] = theta_des
                sim.command(plan.positions[:, k], plan.velocities[:, k], task.joints)
                theta_des = plan.positions[:, k]
            elif k == k_steps:  # hold the final posture while the ball flies
                sim.command(theta_des, np.zeros_like(theta_des), task.joints)
            sim.step()
            k += 1
            frame(k)
            if self.observer is not None:
                self.observer(k, sim)
            if k > k_steps:  # the flight ends when the ball falls below the plane (or timeout)
                pos, vel = sim.ball_position(), sim.ball_velocity()
                descended = (pos[:, 2] < task.plane_height) & (vel[:, 2] < 0)
                over = descended.copy()
                if k - k_steps >= flight_steps:
                    over[:] = True
                for i in np.flatnonzero(over & ~done):
                    done[i] = True
                    end_time[i] = k * task.dt
                    if descended[i]:
                        end_reason[i] = "descended"
                    z0, z1 = prev_ball[i, 2], pos[i, 2]
                    if z0 >= task.plane_height > z1:  # crossed down during this step
                        a = (z0 - task.plane_height) / (z0 - z1)
                        true_crossings[i] = (prev_ball[i] + a * (pos[i] - prev_ball[i]))[:2]
                    if not sent[i]:
                        c = trackers[i].crossing(extrapolate=True)
                        if c is not None:
                            crossings[i] = c
                prev_ball = pos
            elif k == k_steps:
                prev_ball = sim.ball_position()
        self.last_log = {
            "frames": frames,
            "crossings": crossings,
            "true_crossings": true_crossings,
            "end_time": end_time,
            "end_reason": end_reason,
            "plan": plan,
            "q": q_meas,
        }
        cost = control_cost(q_meas, q_target, beta=task.beta, gamma=task.gamma)
        px, py = crossings[:, 0], crossings[:, 1]
        found = np.isfinite(px)
        terminal = np.zeros(b)
        terminal[found] = basketball_terminal_reward(
            px[found], py[found], alpha0=task.alpha0, alpha1=task.alpha1, goal_y=task.goal_y
        )
        returns = terminal - cost  # eq. 1: the terminal reward Phi is not discounted
        dist = np.full(b, np.inf)
        dist[found] = np.hypot(px[found], py[found] - task.goal_y)
        return TrialBatch(
            returns=returns,
            valid=np.ones(b, dtype=bool),
            success=dist < task.ring_radius,
            components={"terminal": terminal, "control_cost": cost},
            extras={"crossing_x": px, "crossing_y": py, "distance": dist, "trial_time": end_time},
            robot_time=float(np.sum(end_time)),
        )

    @staticmethod
    def merge_logs(logs: list[dict[str, Any]]) -> dict[str, Any]:
        """The ``last_log`` of consecutive row chunks of one batch, as one batch's
        (``workers.ParallelBackend``): every per-shot entry joined in row order."""
        plans = [log["plan"] for log in logs]
        return {
            "frames": [f for log in logs for f in log["frames"]],
            "crossings": np.concatenate([log["crossings"] for log in logs]),
            "true_crossings": np.concatenate([log["true_crossings"] for log in logs]),
            "end_time": np.concatenate([log["end_time"] for log in logs]),
            "end_reason": [r for log in logs for r in log["end_reason"]],
            "plan": BasketballPlan(
                times=plans[0].times,
                positions=np.concatenate([p.positions for p in plans]),
                velocities=np.concatenate([p.velocities for p in plans]),
                extras={k: np.concatenate([p.extras[k] for p in plans]) for k in plans[0].extras},
            ),
            "q": np.concatenate([log["q"] for log in logs]),
        }


# ------------------------------------------------------------------------ learners


class Learner(Protocol):
    """What the loop needs from a method: parameters to try, and an update from returns."""

    @property
    def iteration(self) -> int: ...

    def ask(self) -> tuple[FloatArray, Explorer | None]: ...

    def tell(self, batch: TrialBatch) -> dict[str, Any]: ...

    def rho(self) -> tuple[FloatArray, FloatArray]: ...


class PGPELearner:
    """PGPE, IW-PGPE and R-IW-PGPE: one :class:`~rpgpe_learner.pgpe.RIWPGPE`, three settings.

    ``pgpe``: L = 0, S = 0; ``iwpgpe``: L = task.reuse, S = 0; ``riwpgpe``: L, S of the task.
    """

    def __init__(self, method: str, task: CartPoleTask | BasketballTask, dim: int, seed: int):
        from rpgpe_learner.pgpe import RIWPGPE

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
        )

    @property
    def iteration(self) -> int:
        return int(self.opt.iteration)

    def ask(self) -> tuple[FloatArray, Explorer | None]:
        return self.opt.ask(), None

    def tell(self, batch: TrialBatch) -> dict[str, Any]:
        info = self.opt.tell(batch.returns, valid=batch.valid)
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
        }

    def rho(self) -> tuple[FloatArray, FloatArray]:
        return self.opt.mean.copy(), self.opt.std.copy()


class ReinforceLearner:
    """REINFORCE (Williams 1992): Gaussian noise on every action, one ``w`` for all trials."""

    def __init__(
        self, task: CartPoleTask | BasketballTask, n_outputs: int, dim: int, seed: int
    ) -> None:
        from rpgpe_learner.reinforce import Reinforce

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

    def tell(self, batch: TrialBatch) -> dict[str, Any]:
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

    def tell(self, batch: TrialBatch) -> dict[str, Any]:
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
) -> PGPELearner | ReinforceLearner | CMAESLearner:
    """The learner of ``method`` for ``task`` (all methods share the task's learning rate)."""
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    policy = task.policy()
    if method == "reinforce":
        return ReinforceLearner(task, len(task.joints), policy.dim, seed)
    if method == "cmaes":
        return CMAESLearner(task, policy.dim, seed)
    return PGPELearner(method, task, policy.dim, seed)


def make_backend(
    task: CartPoleTask | BasketballTask, *, log: bool = False, workers: int = 1
) -> Any:
    """The in-process backend of ``task``; with ``workers`` > 1 its batches run as row
    chunks on that many processes (``workers.ParallelBackend``: the same results)."""
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    if workers > 1:
        from rpgpe_learner.workers import ParallelBackend

        return ParallelBackend(task, workers=workers, log=log)
    if isinstance(task, CartPoleTask):
        return CartPoleInProcess(task, log=log)
    return BasketballInProcess(task, log=log)


# ------------------------------------------------------------------------ the loop


@dataclass
class IterationSummary:
    iteration: int
    trials_so_far: int
    mean_return: float
    max_return: float
    success_rate: float
    valid: int
    elapsed_s: float
    robot_time_s: float
    diagnostics: dict[str, Any] = field(default_factory=dict)
    #: per trial, in order: return (None if invalid) and success
    returns: list[float | None] = field(default_factory=list)
    successes: list[bool] = field(default_factory=list)
    #: the mean policy (rho's mean, no exploration) after this iteration's update, when it
    #: was evaluated (``evaluate_every``): its return, success, and what the trial cost
    mean_policy_return: float | None = None
    mean_policy_success: bool | None = None
    evaluation_robot_time_s: float = 0.0
    evaluation_wall_s: float = 0.0


def learn(
    *,
    task_name: str,
    method: str,
    iterations: int,
    seed: int,
    run_dir: str | Path,
    record: bool = True,
    overrides: dict[str, Any] | None = None,
    backend: TrialBackend | None = None,
    progress: Callable[[str], None] | None = print,
    transport: str = "inprocess",
    workers: int = 1,
    clock_origin_ns: int | None = None,
) -> dict[str, Any]:
    """Run ``iterations`` learning iterations and write ``run_dir/summary.json``.

    Returns the summary document. ``progress`` receives one line per iteration. ``workers``
    > 1 runs each batch's trials on that many processes (unless ``backend`` is given).
    ``clock_origin_ns``: where the run's episodes begin on the wall clock (default: now;
    ``recording.EpisodeClock``); give it to make two runs' bags byte-identical.
    """
    if iterations < 1:
        raise ValueError(f"iterations: expected an integer >= 1, got {iterations}")
    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    task = make_task(task_name, overrides)
    learner = make_learner(method, task, seed)
    own = backend is None
    if backend is None:
        backend = make_backend(task, log=record, workers=workers)
    summary: dict[str, Any] = {
        "task": task_name,
        "method": method,
        "seed": seed,
        "transport": transport,
        "overrides": dict(overrides or {}),
        "task_parameters": _task_dict(task),
        "requested_iterations": iterations,
        "episode_clock": {
            "origin_ns": time.time_ns() if clock_origin_ns is None else int(clock_origin_ns),
            "slot_ns": episode_slot_ns(task),
            "trials": learner_trials(learner),
        },
        "iterations": [],
    }
    # the run exists from its first moment: a failure in iteration 0 resumes like any other
    write_json(run / "summary.json", summary)
    try:
        return run_loop(
            learner, backend, task_name, summary, run, iterations, record=record, progress=progress
        )
    finally:
        if own:
            close_backend(backend)


def close_backend(backend: Any) -> None:
    """Stop a backend's worker processes, if it has any."""
    close = getattr(backend, "close", None)
    if close is not None:
        close()


def run_loop(
    learner: Learner,
    backend: TrialBackend,
    task_name: str,
    summary: dict[str, Any],
    run: Path,
    iterations: int,
    *,
    record: bool,
    progress: Callable[[str], None] | None,
    done_trials: dict[int, tuple[float, bool, bool]] | None = None,
) -> dict[str, Any]:
    """Iterate from ``learner.iteration`` to ``iterations`` (total), appending to ``summary``.

    ``done_trials`` (resume) maps trial index -> (return, valid, success) of trials of the
    first iteration that were already recorded: they are not run again.
    """
    t_start = time.perf_counter() - float(summary.get("elapsed_s", 0.0))
    rows = summary["iterations"]
    trials_so_far = int(rows[-1]["trials_so_far"]) if rows else 0
    every = int(summary.get("task_parameters", {}).get("evaluate_every", 0) or 0)
    from rpgpe_learner.recording import EpisodeClock

    clock = EpisodeClock.from_dict(summary.get("episode_clock"))
    if hasattr(backend, "episode_clock"):  # a backend that writes its own bags (ROS)
        backend.episode_clock = clock  # type: ignore[attr-defined]
    with _BagWriter() as bags:
        while learner.iteration < iterations:
            it = learner.iteration
            if record:  # stop before writing when the next iteration's bags would not fit
                from rpgpe_learner import recording

                # the last two iterations (the last one's bags may still be being written)
                last = max(
                    [recording.iteration_bytes(run, k) for k in (it - 1, it - 2) if k >= 0] or [0]
                )
                guess = BAG_BYTES_PER_TRIAL.get(task_name, 2**20) * learner_trials(learner)
                recording.check_free_space(run, max(2 * last, guess))
            params, explorer = learner.ask()
            mean, std = learner.rho()
            todo = np.arange(params.shape[0])
            if done_trials:
                todo = np.array([i for i in todo if i not in done_trials], dtype=int)
            begin = getattr(backend, "begin_iteration", None)
            if begin is not None:  # e.g. the ROS backend: it records its own episodes
                begin(it, mean, std, todo)
            # the mean policy of the rho that samples this iteration, learned from the trials
            # of the iterations before it
            evaluation: tuple[float | None, bool | None, float, float] | None = None
            due = every > 0 and it % every == 0
            t_eval = time.perf_counter()
            if (
                due
                and explorer is None
                and getattr(backend, "extra_rows", False)
                and (todo.size == params.shape[0])
            ):  # in-process: one more row of the same batch (rows are independent)
                both = backend.run(it, np.concatenate([params, mean[None]]))
                batch, ev = _split_rows(both, params.shape[0])
                # its wall time: its share of the batch (the rows cost about the same)
                t_eval = time.perf_counter() - (time.perf_counter() - t_eval) / (
                    params.shape[0] + 1
                )
                evaluation = (*_evaluation(ev), float("nan"))
            else:
                batch = _run_subset(backend, it, params, explorer, todo, done_trials or {})
                if due:
                    t_eval = time.perf_counter()
                    evaluation = (*evaluate_mean_policy(backend, it, mean), float("nan"))
            if evaluation is not None:
                evaluation = (*evaluation[:3], time.perf_counter() - t_eval)
            ran = np.zeros(params.shape[0], dtype=bool)
            ran[todo] = True
            if not batch.valid[ran].all():
                why = dict(getattr(backend, "last_invalid", []) or [])
                bad = [int(i) for i in np.flatnonzero(ran & ~batch.valid)]
                raise IterationIncomplete(
                    f"iteration {it}: trial(s) {bad} still invalid after their retries ("
                    + "; ".join(f"{i}: {why.get(i, 'invalid')}" for i in bad)
                    + f"); the run stopped after its last completed trial; fix the cause and "
                    f"continue with rpgpe learn --resume {run}"
                )
            if record and todo.size and not getattr(backend, "records_episodes", False):
                bags.submit(run, it, task_name, backend, params, mean, std, batch, todo, clock)
            done_trials = None
            diag = learner.tell(batch)
            ok = batch.valid
            trials_so_far += int(np.sum(ok))
            row = IterationSummary(
                iteration=it,
                trials_so_far=trials_so_far,
                mean_return=float(np.mean(batch.returns[ok])) if ok.any() else float("nan"),
                max_return=float(np.max(batch.returns[ok])) if ok.any() else float("nan"),
                success_rate=float(np.mean(batch.success[ok])) if ok.any() else 0.0,
                valid=int(np.sum(ok)),
                elapsed_s=time.perf_counter() - t_start,
                robot_time_s=batch.robot_time,
                diagnostics=diag,
                returns=[float(r) if v else None for r, v in zip(batch.returns, ok, strict=True)],
                successes=[bool(x) for x in batch.success],
            )
            if evaluation is not None:
                ret, succ, robot_s, wall_s = evaluation
                row.mean_policy_return, row.mean_policy_success = ret, succ
                row.evaluation_robot_time_s, row.evaluation_wall_s = robot_s, wall_s
            rows.append(row.__dict__)
            summary["elapsed_s"] = row.elapsed_s
            if every > 0 and learner.iteration == iterations:  # the policy the run ends with
                t_eval = time.perf_counter()
                ret, succ, robot_s = evaluate_mean_policy(
                    backend, learner.iteration, learner.rho()[0]
                )
                summary["final_mean_policy"] = {
                    "after_iterations": learner.iteration,
                    "after_trials": trials_so_far,
                    "return": ret,
                    "success": succ,
                    "robot_time_s": robot_s,
                    "wall_s": time.perf_counter() - t_eval,
                }
            save_rho(run, learner)
            write_json(run / "summary.json", summary)
            if progress is not None:
                progress(format_progress(row, iterations))
    return summary


#: bag bytes per trial before any was written (measured: cart-pole 0.6 MB, basketball 16 MB)
BAG_BYTES_PER_TRIAL = {"cartpole": 2**20, "basketball": 20 * 2**20}


def episode_slot_ns(task: CartPoleTask | BasketballTask) -> int:
    """Whole seconds, at least 1 s more than the longest episode of ``task`` (its
    trial, and for the basketball the longest flight), in ns (``EpisodeClock.slot_ns``)."""
    longest = task.duration + float(getattr(task, "flight_timeout", 0.0))
    return (math.ceil(longest - 1e-9) + 1) * 1_000_000_000


def learner_trials(learner: Any) -> int:
    """Trials per iteration of a learner (N)."""
    opt = getattr(learner, "opt", None)
    return int(getattr(opt, "trials", None) or getattr(learner, "trials", 10) or 10)


class _BagWriter:
    """Writes each iteration's episode bags on one background thread, so that recording
    overlaps the next iteration's trials (zstd, CRC-32, file writes and fsync release the
    GIL). At most one iteration is in flight: :meth:`submit` first waits for the previous
    one and re-raises its error; leaving the ``with`` block waits for the last one, also
    when the loop stops by an exception (Ctrl-C), so no finished trial loses its bag.

    ``summary.json`` may list an iteration whose bags are still being written; a run killed
    then resumes correctly, because ``--resume`` trusts the bags, not the summary (the
    missing trials run again with the same seeded parameters).
    """

    def __init__(self) -> None:
        self._pool: ThreadPoolExecutor | None = None
        self._pending: Future[Any] | None = None

    def submit(self, run: Path, it: int, task_name: str, backend: Any, *args: Any) -> None:
        # what the writer thread imports, imported here first: an extension module loaded
        # on that thread (dlopen, holding the GIL) deadlocks against threadpoolctl walking
        # the loaded libraries (dl_iterate_phdr, then a Python callback) in tell (seen with
        # the trials on worker processes, where this process had not loaded MuJoCo)
        import robot_sim_bridge.sim  # noqa: F401

        from rpgpe_learner.episodes import record_batch

        self.wait()
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rpgpe-bags")
        # the backend's next run makes a new log: keep references to this one's
        snapshot = SimpleNamespace(
            last_log=backend.last_log,
            task=backend.task,
            calibration=getattr(backend, "calibration", None),
        )
        params, mean, std, batch, todo, clock = args
        self._pending = self._pool.submit(
            record_batch,
            run,
            it,
            task_name,
            snapshot,
            params,
            mean,
            std,
            batch,
            trials=todo,
            clock=clock,
        )

    def wait(self) -> None:
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def __enter__(self) -> _BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.wait()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)


def _split_rows(batch: TrialBatch, n: int) -> tuple[TrialBatch, TrialBatch]:
    """The first ``n`` rows of a batch and the rest, as two batches (robot time split per
    row: every row of a batch has the same duration)."""

    def part(sl: slice, k: int) -> TrialBatch:
        return TrialBatch(
            returns=batch.returns[sl],
            valid=batch.valid[sl],
            success=batch.success[sl],
            components={c: v[sl] for c, v in batch.components.items()},
            extras={c: v[sl] for c, v in batch.extras.items()},
            robot_time=float(np.sum(batch.extras["trial_time"][sl]))
            if "trial_time" in batch.extras
            else batch.robot_time * k / batch.returns.size,
        )

    total = batch.returns.size
    return part(slice(0, n), n), part(slice(n, total), total - n)


def _evaluation(batch: TrialBatch) -> tuple[float | None, bool | None, float]:
    ok = batch.valid
    if not ok.any():
        return None, None, float(batch.robot_time)
    return (
        float(np.mean(batch.returns[ok])),
        bool(np.all(batch.success[ok])),
        float(batch.robot_time),
    )


def evaluate_mean_policy(
    backend: TrialBackend, iteration: int, mean: FloatArray, trials: int = 1
) -> tuple[float | None, bool | None, float]:
    """Run the mean policy (no exploration) ``trials`` times: (mean return, all succeeded,
    robot seconds).  Not recorded and not told to the learner.  The simulation has no noise,
    so repeated trials of the same policy are identical; a backend that drops trials (ROS)
    may return fewer valid ones, and (None, None, t) when none was valid."""
    params = np.repeat(np.asarray(mean, dtype=float)[None], trials, axis=0)
    evaluating = getattr(backend, "evaluating", None)
    if evaluating is not None:  # the ROS backends: no trial record, no episode bag
        backend.evaluating = True  # type: ignore[attr-defined]
    # the in-process backends: the batch's log stays the last one, for its bags (the
    # evaluation's own log would otherwise replace it: a row index error, or with one trial
    # left to run on --resume the mean policy's states written as that trial's episode)
    batch_log = getattr(backend, "last_log", None)
    try:
        batch = backend.run(iteration, params)
    finally:
        if evaluating is not None:
            backend.evaluating = False  # type: ignore[attr-defined]
        if batch_log is not None:
            backend.last_log = batch_log  # type: ignore[attr-defined]
    return _evaluation(batch)


def save_rho(run: Path, learner: Learner) -> None:
    """``run/rho.npz``: the current rho (mean, std) after the last update, atomically."""
    mean, std = learner.rho()
    tmp = run / "rho.tmp.npz"
    np.savez(tmp, mean=mean, std=std, iteration=learner.iteration)
    tmp.replace(run / "rho.npz")


def load_rho(run: str | Path) -> tuple[FloatArray, FloatArray]:
    """The (mean, std) saved by the last iteration of the run in ``run``."""
    path = Path(run) / "rho.npz"
    try:
        with np.load(path) as f:
            return np.array(f["mean"]), np.array(f["std"])
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: expected the rho.npz of a run, found none") from None


def _run_subset(
    backend: TrialBackend,
    it: int,
    params: FloatArray,
    explorer: Explorer | None,
    todo: NDArray[np.int_],
    done: dict[int, tuple[float, bool, bool]],
) -> TrialBatch:
    """Run the trials ``todo`` of an iteration; fill the others from ``done`` (resume).

    Trials are independent and a batch is bit-identical to single runs, so running a subset
    gives the same returns as the full batch would have.
    """
    n = params.shape[0]
    if todo.size == n:
        return backend.run(it, params, explorer)
    returns = np.zeros(n)
    valid = np.zeros(n, dtype=bool)
    success = np.zeros(n, dtype=bool)
    for i, (r, v, s_) in done.items():
        returns[i], valid[i], success[i] = r, v, s_
    part = backend.run(it, params[todo], explorer) if todo.size else None
    robot_time = 0.0
    components: dict[str, FloatArray] = {}
    if part is not None:
        returns[todo], valid[todo], success[todo] = part.returns, part.valid, part.success
        robot_time = part.robot_time
        for name, values in part.components.items():
            components[name] = np.full(n, np.nan)
            components[name][todo] = values
    return TrialBatch(
        returns=returns,
        valid=valid,
        success=success,
        components=components,
        robot_time=robot_time,
        extras={"resumed_trials": np.array(sorted(done), dtype=float)},
    )


def format_progress(row: IterationSummary, iterations: int) -> str:
    d = row.diagnostics
    extra = ""
    if row.mean_policy_return is not None:
        extra += f"  mean policy {row.mean_policy_return:8.2f}" + (
            " (success)" if row.mean_policy_success else ""
        )
    if "ess_total" in d:
        extra += f"  ESS {d['ess_total']:6.2f}  std {d['std_mean']:.3f}"
    return (
        f"iter {row.iteration + 1:4d}/{iterations}  trials {row.trials_so_far:5d}  "
        f"mean return {row.mean_return:9.3f}  best {row.max_return:9.3f}  "
        f"success {100 * row.success_rate:5.1f}%{extra}  elapsed {elapsed_str(row.elapsed_s)}"
    )


def _task_dict(task: CartPoleTask | BasketballTask) -> dict[str, Any]:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in task.__dict__.items()}


def default_sim_params() -> dict[str, Any]:
    return cfg.node_parameters("robot_sim_bridge", "sim_node")


def default_cartpole_params() -> dict[str, Any]:
    return cfg.node_parameters("psmove_bridge", "bridge_node")


def default_tracker_params() -> dict[str, Any]:
    return cfg.node_parameters("ball_tracker", "tracker_node")


def learner_defaults() -> dict[str, Any]:
    return cfg.node_parameters("rpgpe_learner", "learner_node")


def make_task(name: str, overrides: dict[str, Any] | None = None) -> CartPoleTask | BasketballTask:
    if name not in TASKS:
        raise ValueError(f"task: expected one of {TASKS}, got {name!r}")
    values = dict(learner_defaults().get(name, {}))
    values.update(overrides or {})
    if name == "cartpole":
        return CartPoleTask.from_mapping(values)
    return BasketballTask.from_mapping(values)


def elapsed_str(seconds: float) -> str:
    m, s = divmod(seconds, 60.0)
    return f"{int(m)}m{s:04.1f}s" if m else f"{s:.1f}s"


def write_json(path: Path, doc: dict[str, Any]) -> None:
    """Write atomically (tmp + rename) so a killed run never leaves a torn summary."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_finite(doc), indent=1, allow_nan=False, default=_json_default))
    tmp.replace(path)


def _finite(x: Any) -> Any:
    """NaN/inf -> None (JSON has no NaN), recursively."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, float | np.floating) and not math.isfinite(float(x)):
        return None
    return x


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


__all__ = [
    "METHODS",
    "TASKS",
    "BasketballInProcess",
    "CartPoleInProcess",
    "TrialBackend",
    "TrialBatch",
    "elapsed_str",
    "make_task",
    "time",
]
