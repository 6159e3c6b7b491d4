"""The in-process trial backends: a batch of MuJoCo CB-i robots stepped in lockstep, with
virtual cart-poles (:class:`CartPoleInProcess`) or rendered stereo pairs for the ball tracker
(:class:`BasketballInProcess`).

The learner talks to trials through one narrow interface, :class:`TrialBackend`:
``run(iteration, params, explorer=None) -> TrialBatch``. The ROS transport implements the
same interface over topics (``rpgpe_learner.ros.backends``). Both use the episode logic of
``learning.tasks``, so for one seed they compute the same returns.

This module composes the other packages' cores (robot_sim_bridge, psmove_bridge,
ball_tracker); they are imported here only.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from rpgpe_learner import config as cfg
from rpgpe_learner.learning.tasks import (
    BasketballPlan,
    BasketballTask,
    CartPoleEpisode,
    CartPoleTask,
    Perturbation,
    basketball_terminal_reward,
    control_cost,
    plan_basketball,
)
from rpgpe_learner.learning.trials import Explorer, TrialBatch

FloatArray = NDArray[np.float64]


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
    #: a perturbed initial state for evaluations (cart-pole: the pole and the arm; trial i
    #: draws with ``default_rng([perturb_seed, i])``); None: the exact initial state
    perturbation: Perturbation | None = None
    perturb_seed = 0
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
        if self.perturbation is not None:
            arm, dpole = self.perturbation.draw(self.perturb_seed, b, len(self.task.joints))
            sim.displace(self.task.joints, arm)
            start = pole.state.copy()
            start[:, 2] += dpole[:, 0]
            start[:, 3] += dpole[:, 1]
            pole.reset(state=start)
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
        if self.perturbation is not None:
            # a displaced arm would leave the ball, which rests in the hand, behind
            raise ValueError(
                "perturbation: expected none for the basketball (its robustness is the "
                "test shots' torque noise), got a perturbed initial state"
            )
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


def default_sim_params() -> dict[str, Any]:
    return cfg.node_parameters("robot_sim_bridge", "sim_node")


def default_cartpole_params() -> dict[str, Any]:
    return cfg.node_parameters("psmove_bridge", "bridge_node")


def model_world(task: CartPoleTask, cartpole_params: dict[str, Any] | None = None) -> Any:
    """What ``--method model`` knows without a model (``learning.model.World``): the
    commanded joints' ranges from the robot's description and the virtual cart-pole of
    the bridge's parameters (software by design, its equations used as they are)."""
    from psmove_bridge.cartpole import CartPoleParams, force_from_gyro, step_arrays

    from robot_sim_bridge import sim
    from rpgpe_learner.learning.model import World

    cp = CartPoleParams.from_dict(
        dict(cartpole_params if cartpole_params is not None else default_cartpole_params())
    )
    model = sim.load_model(sim.model_path("cartpole"))
    idx = sim.joint_indices(task.joints)
    return World(
        lower=model.jnt_range[idx, 0].copy(),
        upper=model.jnt_range[idx, 1].copy(),
        step=lambda state, force: step_arrays(cp, state, force),
        force=lambda w: force_from_gyro(w, cp.gyro_gain, cp.force_limit),
        gyro_axis=cp.gyro_axis,
    )


def default_tracker_params() -> dict[str, Any]:
    return cfg.node_parameters("ball_tracker", "tracker_node")


def inprocess_backend(
    task: CartPoleTask | BasketballTask, *, log: bool = False
) -> CartPoleInProcess | BasketballInProcess:
    """The one-process in-process backend of ``task`` (``runtime.workers.make_backend``
    spreads a batch over several processes)."""
    if isinstance(task, CartPoleTask):
        return CartPoleInProcess(task, log=log)
    return BasketballInProcess(task, log=log)
