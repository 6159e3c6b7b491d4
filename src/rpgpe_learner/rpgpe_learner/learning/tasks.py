"""The paper's two tasks as data plus pure functions (no rclpy, no MuJoCo).

Both transports (the in-process runtime and the ROS learner node) drive a trial through
the same objects defined here, so that for the same seed they compute the same returns:

* :class:`CartPoleEpisode` — the feedback loop of the cart-pole swing-up (eq. 2, 8, 9, 10),
  batched over the N trials of an iteration (the ROS node uses a batch of one).
* :class:`BasketballEpisode` — the feedforward shot (eq. 3, 11, 12): the whole desired
  trajectory is computed up front, the terminal reward comes from the tracked crossing.

Per-step semantics of a cart-pole trial (``docs/ros_protocol.md`` gives the same over topics):

    k = 0 .. K-1, t_k = k dt:
      observe robot joints q_k and the cart-pole z_k = (psi_k, psidot_k, etadot_k)
      r_k = exp(-alpha psi_k^2) - beta sum_j (q_kj - theta_des_kj)^2      (eq. 9, 10)
      R  += gamma^k r_k                                                   (eq. 1)
      u_k = W_fb phi(z_k)          (desired joint velocities, eq. 2 and 8)
      theta_des_{k+1} = clip(theta_des_k + dt u_k, joint range)
      command: positions theta_des_{k+1}, velocities u_k
      robot PD step -> q_{k+1}, PS Move gyro -> cart force F_k -> cart-pole step
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Literal, overload

import numpy as np
from numpy.typing import NDArray

from rpgpe_learner import config as cfg
from rpgpe_learner.learning.policies import FeedbackPolicy, FeedforwardPolicy

FloatArray = NDArray[np.float64]

CARTPOLE_JOINTS: tuple[str, ...] = (
    "torso_yaw",
    "l_shoulder_pitch",
    "l_shoulder_roll",
    "l_shoulder_yaw",
    "l_elbow",
)
BASKETBALL_JOINTS: tuple[str, ...] = (
    "r_shoulder_pitch",
    "r_shoulder_roll",
    "r_shoulder_yaw",
    "r_elbow",
    "r_wrist_yaw",
    "r_wrist_pitch",
    "r_wrist_roll",
)


def _from_mapping(cls: type, values: Mapping[str, Any], where: str) -> Any:
    """Build dataclass ``cls`` from ``values``, refusing keys it does not know and values
    outside their meaning (:data:`_RULES`)."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; expected a subset of {sorted(known)}")
    kwargs = {}
    for f in fields(cls):
        if f.name in values:
            v = values[f.name]
            kwargs[f.name] = tuple(v) if isinstance(v, list) else v
    task = cls(**kwargs)
    _validate(task, where)
    return task


def _number(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    return float(x)


#: what each learner or trial parameter means: (kind, lower, lower inclusive, upper) with
#: kind "int" or "float"; every value must also be finite
_RULES: dict[str, tuple[str, float, bool, float]] = {
    "duration": ("float", 0.0, False, math.inf),
    "dt": ("float", 0.0, False, math.inf),
    "gamma": ("float", 0.0, False, 1.0),
    "trials": ("int", 1, True, math.inf),
    "reuse": ("int", 0, True, math.inf),
    "recursions": ("int", 0, True, math.inf),
    "learning_rate": ("float", 0.0, False, math.inf),
    "initial_std": ("float", 0.0, False, math.inf),
    "max_weight": ("float", 0.0, False, math.inf),
    "max_std_shift": ("float", 1.0, False, math.inf),
    "max_mean_kl": ("float", 0.0, False, math.inf),
    "bound_penalty": ("float", 0.0, True, math.inf),
    "hold_kl": ("float", 0.0, False, math.inf),
    "evaluate_every": ("int", 0, True, math.inf),
    "max_joint_velocity": ("float", 0.0, False, math.inf),
    "alpha": ("float", 0.0, True, math.inf),
    "beta": ("float", 0.0, True, math.inf),
    "success_angle": ("float", 0.0, False, math.inf),
    "success_window": ("float", 0.0, False, math.inf),
    "n_basis": ("int", 1, True, math.inf),
    "basis_width": ("float", 0.0, True, math.inf),
    "alpha0": ("float", 0.0, False, math.inf),
    "alpha1": ("float", 0.0, False, math.inf),
    "ring_radius": ("float", 0.0, False, math.inf),
    "flight_timeout": ("float", 0.0, False, math.inf),
    "goal_y": ("float", -math.inf, False, math.inf),  # any finite distance
    "plane_height": ("float", 0.0, False, math.inf),
    "model_members": ("int", 1, True, math.inf),
    "model_population": ("int", 2, True, math.inf),
    "model_generations": ("int", 0, True, math.inf),
    "model_history": ("int", 0, True, math.inf),
    "model_ridge": ("float", 0.0, False, math.inf),
    "model_margin": ("float", 0.0, True, math.inf),
    "model_margin_weight": ("float", 0.0, True, math.inf),
    "model_starts": ("int", 0, True, math.inf),
    "model_start_pole_angle": ("float", 0.0, True, math.inf),
    "model_start_pole_velocity": ("float", 0.0, True, math.inf),
    "model_start_arm": ("float", 0.0, True, math.inf),
}
_UNBOUNDED_OK = {"max_weight", "max_std_shift", "max_mean_kl", "hold_kl"}  # inf switches them off


def _validate(task: Any, where: str) -> None:
    """ValueError naming the parameter, what was expected and what came."""
    for name, (kind, lo, inclusive, hi) in _RULES.items():
        if not hasattr(task, name):
            continue
        value = getattr(task, name)
        x = _number(value)
        bound = f"{'>=' if inclusive else '>'} {lo:g}" + (
            f" and <= {hi:g}" if hi < math.inf else ""
        )
        bound = "(finite)" if lo == -math.inf else bound
        what = "an integer" if kind == "int" else "a number"
        ok = x is not None and not math.isnan(x)
        ok = ok and (x >= lo if inclusive else x > lo) and x <= hi  # type: ignore[operator]
        ok = ok and (math.isfinite(x) or name in _UNBOUNDED_OK)  # type: ignore[arg-type]
        if kind == "int":
            ok = ok and isinstance(value, int)
        if not ok:
            raise ValueError(f"{where}: {name}: expected {what} {bound}, got {value!r}")
    steps = task.duration / task.dt
    if abs(steps - round(steps)) > 1e-6:
        raise ValueError(
            f"{where}: duration: expected a whole number of control periods dt={task.dt}, "
            f"got {task.duration}"
        )
    from robot_sim_bridge.sim import JOINT_NAMES

    from rpgpe_learner.learning.pgpe import VARIANTS

    joints = list(getattr(task, "joints", ()))
    if not joints or len(set(joints)) != len(joints) or not set(joints) <= set(JOINT_NAMES):
        raise ValueError(
            f"{where}: joints: expected distinct names from {list(JOINT_NAMES)}, got {joints}"
        )
    if task.variant not in VARIANTS:
        raise ValueError(f"{where}: variant: expected one of {VARIANTS}, got {task.variant!r}")


# --------------------------------------------------------------------------- rewards


def cartpole_step_reward(
    psi: FloatArray, q: FloatArray, q_des: FloatArray, *, alpha: float, beta: float
) -> tuple[FloatArray, dict[str, FloatArray]]:
    """Immediate reward of the swing-up, eq. 9 minus eq. 10, and its two components.

    ``psi`` (B,), ``q`` and ``q_des`` (B, 5). Returns ``(r, {"pole": q(x), "tracking": c})``.
    """
    pole = np.exp(-alpha * psi * psi)
    err = q - q_des
    tracking = beta * np.add.reduce(err * err, axis=-1)
    return pole - tracking, {"pole": pole, "tracking": tracking}


def basketball_terminal_reward(
    px: FloatArray, py: FloatArray, *, alpha0: float, alpha1: float, goal_y: float
) -> FloatArray:
    """Terminal reward eq. 11: ``alpha0 exp(-alpha1 d^2)``, ``d^2 = p_x^2 + (p_y - goal_y)^2``."""
    d2 = px * px + (py - goal_y) ** 2
    return alpha0 * np.exp(-alpha1 * d2)


# --------------------------------------------------------------------------- cart-pole


@dataclass(frozen=True)
class Perturbation:
    """A small random perturbation of a trial's initial state, drawn afresh for each trial
    (uniform within +- each half-width): the pole's angle (rad) and angular velocity (rad/s)
    from hanging at rest, and each commanded arm joint (rad) from the home posture. All
    zero: the exact initial state. Trial ``i`` of a batch draws from ``default_rng([seed,
    i])``, so it does not depend on the batch it runs in."""

    pole_angle: float = 0.0
    pole_velocity: float = 0.0
    arm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("pole_angle", "pole_velocity", "arm"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name}: expected a finite half-width >= 0, got {v!r}")

    def draw(self, seed: int, trials: int, joints: int) -> tuple[FloatArray, FloatArray]:
        """``(arm offsets (trials, joints), pole offsets (trials, 2))``: the offsets of
        each trial's arm joints and of the pole's (angle, angular velocity)."""
        arm = np.zeros((trials, joints))
        pole = np.zeros((trials, 2))
        half = np.array([self.pole_angle, self.pole_velocity])
        for i in range(trials):
            rng = np.random.default_rng([int(seed), i])
            arm[i] = rng.uniform(-self.arm, self.arm, joints)
            pole[i] = rng.uniform(-half, half)
        return arm, pole


@dataclass(frozen=True)
class CartPoleTask:
    """Constants of the cart-pole swing-up (paper: 'Cart-Pole Swing-Up Experiment').

    Learner hyperparameters N, L, S, epsilon, gamma are the paper's; ``initial_std`` and
    ``max_joint_velocity`` are ours (the paper gives no prior: the mean starts at zero).
    """

    joints: tuple[str, ...] = CARTPOLE_JOINTS
    duration: float = 2.0  # s, "The length of one trial was 2 s"
    dt: float = 0.002  # s, control period
    alpha: float = 0.5  # eq. 9
    beta: float = 5e-4  # eq. 10
    gamma: float = 0.999  # discount per step
    trials: int = 10  # N
    reuse: int = 100  # L
    recursions: int = 100  # S
    learning_rate: float = 0.2  # epsilon (the paper: 0.05; see learner_node.yaml)
    initial_std: float = 0.5  # std of every parameter of p(w | rho) at the start
    variant: str = "mis"  # estimator of RIWPGPE: "mis" (default) | "paper" (eq. 4-7)
    max_weight: float = 1.0  # "mis": truncation of the weights (on-policy samples)
    max_std_shift: float = 1.03  # "mis": per tell, sigma within this factor
    max_mean_kl: float = math.inf  # "mis": per tell, bound on the mean's KL (nats)
    bound_penalty: float = 0.0  # "mis": lambda of the bound that stops the recursion (0: off)
    hold_kl: float = 0.5  # "mis": after a successful mean policy, the next tell's KL bound
    evaluate_every: int = 1  # run the mean policy every k iterations (0: never)
    max_joint_velocity: float = 4.0  # rad/s, desired velocities are clipped to this
    success_angle: float = 0.3  # rad: success = |psi| < this over the last success_window
    success_window: float = 0.5  # s
    # --method model (learning.model): the learned arm and the search inside it
    model_members: int = 1  # models in the ensemble (1: no uncertainty; model_choice chose 1)
    model_population: int = 16  # virtual candidates per generation of the search
    model_generations: int = 30  # generations of the search per iteration
    model_history: int = 0  # the model learns from the last this many iterations (0: all)
    model_ridge: float = 1e-6  # ridge penalty per row of standardised features
    # the search's objective: the return, less model_margin_weight per rad by which the pole's
    # worst angle of the success window exceeds model_margin (rad; 0: the return alone;
    # 0.15 chosen by rpgpe reproduce model_choice)
    model_margin: float = 0.15
    model_margin_weight: float = 1000.0
    # the search's virtual trials: each candidate from model_starts perturbed starts, drawn
    # afresh each generation within these half-widths (the robustness check's: the pole's
    # angle, rad, and angular velocity, rad/s, from hanging at rest, each arm joint, rad,
    # from home); 0: from the nominal start alone; 4 chosen by rpgpe reproduce model_starts,
    # then 8 by rpgpe reproduce model_more_starts
    model_starts: int = 8
    model_start_pole_angle: float = 0.1
    model_start_pole_velocity: float = 0.2
    model_start_arm: float = 0.02

    @property
    def steps(self) -> int:
        return round(self.duration / self.dt)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> CartPoleTask:
        return _from_mapping(cls, values, "cartpole task parameters")  # type: ignore[no-any-return]

    def policy(self) -> FeedbackPolicy:
        return FeedbackPolicy.cartpole(n_outputs=len(self.joints))


class CartPoleEpisode:
    """The feedback loop of one batch of cart-pole trials (see the module docstring).

    Parameters
    ----------
    task : the constants.
    params : (B, dim) policy parameters w, one row per trial.
    q0 : (B, 5) joint positions at reset (theta_des starts there).
    lower, upper : (5,) joint ranges; theta_des is kept inside them.
    """

    def __init__(
        self,
        task: CartPoleTask,
        params: FloatArray,
        q0: FloatArray,
        lower: FloatArray,
        upper: FloatArray,
    ) -> None:
        self.task = task
        self.policy = task.policy()
        self.params = np.ascontiguousarray(params, dtype=float)
        if self.params.ndim != 2 or self.params.shape[1] != self.policy.dim:
            raise ValueError(
                f"params: expected shape (B, {self.policy.dim}), got {self.params.shape}"
            )
        b = self.params.shape[0]
        self._u = self.policy.bind(self.params)
        self.theta_des = np.array(q0, dtype=float).reshape(b, len(task.joints))
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.k = 0
        self.returns = np.zeros(b)
        self.pole_sum = np.zeros(b)
        self.tracking_sum = np.zeros(b)
        window = round(task.success_window / task.dt)
        self._success_from = task.steps - window
        self.max_abs_psi_window = np.zeros(b)
        #: Optional per-step action exploration (REINFORCE): ``act(features, mean) -> u``.
        self.explorer: Any = None

    @property
    def done(self) -> bool:
        return self.k >= self.task.steps

    def step(self, q: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Account the reward of step k and return the command ``(theta_des_{k+1}, u_k)``.

        ``q`` (B, 5) measured joint positions, ``z`` (B, 3) = (psi, psidot, etadot).
        """
        t = self.task
        psi = z[:, 0]
        r, comp = cartpole_step_reward(psi, q, self.theta_des, alpha=t.alpha, beta=t.beta)
        disc = t.gamma**self.k
        self.returns += disc * r
        self.pole_sum += disc * comp["pole"]
        self.tracking_sum += disc * comp["tracking"]
        if self.k >= self._success_from:
            np.maximum(self.max_abs_psi_window, np.abs(psi), out=self.max_abs_psi_window)
        u = self._u(z)
        if self.explorer is not None:
            u = self.explorer.act(self.policy.features(z), u)
        u = np.minimum(np.maximum(u, -t.max_joint_velocity), t.max_joint_velocity)
        self.theta_des = np.minimum(np.maximum(self.theta_des + t.dt * u, self.lower), self.upper)
        self.k += 1
        return self.theta_des, u

    def success(self) -> NDArray[np.bool_]:
        """Pole within ``success_angle`` of upright over the whole last ``success_window``."""
        return self.max_abs_psi_window < self.task.success_angle

    def components(self) -> dict[str, FloatArray]:
        return {"pole": self.pole_sum.copy(), "tracking": self.tracking_sum.copy()}


# --------------------------------------------------------------------------- basketball


@dataclass(frozen=True)
class BasketballTask:
    """Constants of the basketball shot (paper: 'Basketball-Shooting Experiment')."""

    joints: tuple[str, ...] = BASKETBALL_JOINTS
    duration: float = 0.5  # s
    dt: float = 0.002  # s
    n_basis: int = 10  # feedforward basis functions per joint (not given in the paper)
    basis_width: float = 0.0  # s; 0 means "the spacing of the centres"
    alpha0: float = 100.0  # eq. 11
    alpha1: float = 5.0  # eq. 11
    beta: float = 5e-4  # eq. 12
    gamma: float = 0.999
    goal_y: float = 2.0  # m, "The position of the goal was 2 m from the robot"
    plane_height: float = 1.0  # m (text: 1 m; Fig. 9 caption: 0.5 m)
    ring_radius: float = 0.23  # m, success when the ball centre crosses inside it
    flight_timeout: float = 2.5  # s after the end of the arm motion
    trials: int = 10  # N
    reuse: int = 10  # L
    recursions: int = 10  # S
    learning_rate: float = 0.2
    initial_std: float = 2.0  # rad/s of desired joint velocity per basis weight
    variant: str = "mis"
    max_weight: float = 1.0
    max_std_shift: float = 1.1
    max_mean_kl: float = math.inf
    bound_penalty: float = 0.0
    hold_kl: float = math.inf
    evaluate_every: int = 1
    max_joint_velocity: float = 12.0  # rad/s

    @property
    def steps(self) -> int:
        return round(self.duration / self.dt)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> BasketballTask:
        return _from_mapping(cls, values, "basketball task parameters")  # type: ignore[no-any-return]

    def policy(self) -> FeedforwardPolicy:
        width = self.basis_width if self.basis_width > 0 else None
        return FeedforwardPolicy(
            n_basis=self.n_basis, duration=self.duration, n_outputs=len(self.joints), width=width
        )


@dataclass
class BasketballPlan:
    """Desired trajectories of a batch of shots: ``positions``/``velocities`` (B, K, 7)."""

    times: FloatArray  # (K,) time of each command, t_k = k dt
    positions: FloatArray
    velocities: FloatArray
    extras: dict[str, FloatArray] = field(default_factory=dict)


def plan_basketball(
    task: BasketballTask,
    params: FloatArray,
    q0: FloatArray,
    nominal_velocity: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    explorer: Any = None,
) -> BasketballPlan:
    """Desired right-arm trajectories for a batch of feedforward parameters (eq. 3).

    With ``explorer`` (REINFORCE) every step's learned velocity gets exploration noise.

    ``nominal_velocity`` (K, 7) is the simple nominal trajectory's desired velocity (it
    slowly extends the elbow); the policy adds ``W_ff phi_ff(t)`` to it and the desired
    positions are its integral from ``q0`` (7,), clipped to the joint range.
    """
    policy = task.policy()
    params = np.ascontiguousarray(params, dtype=float)
    if params.ndim != 2 or params.shape[1] != policy.dim:
        raise ValueError(f"params: expected shape (B, {policy.dim}), got {params.shape}")
    k = task.steps
    nominal_velocity = np.asarray(nominal_velocity, dtype=float)
    if nominal_velocity.shape != (k, len(task.joints)):
        raise ValueError(
            f"nominal_velocity: expected shape {(k, len(task.joints))}, "
            f"got {nominal_velocity.shape}"
        )
    b = params.shape[0]
    times = np.arange(k, dtype=np.float64) * task.dt
    vel = np.empty((b, k, len(task.joints)))
    pos = np.empty_like(vel)
    theta = np.broadcast_to(np.asarray(q0, dtype=float), (b, len(task.joints))).copy()
    for i, t in enumerate(times):
        tb = np.full(b, t)
        u = policy(params, tb)
        if explorer is not None:  # REINFORCE: Gaussian noise on the learned part
            u = explorer.act(policy.features(tb), u)
        u = u + nominal_velocity[i]
        u = np.clip(u, -task.max_joint_velocity, task.max_joint_velocity)
        theta = np.clip(theta + task.dt * u, lower, upper)
        vel[:, i] = u
        pos[:, i] = theta
    return BasketballPlan(times=times, positions=pos, velocities=vel)


def control_cost(q: FloatArray, q_des: FloatArray, *, beta: float, gamma: float) -> FloatArray:
    """Discounted control cost eq. 12 over a trial: ``sum_k gamma^k beta ||q_k - q_des_k||^2``.

    ``q`` and ``q_des`` (B, K, J).
    """
    err = q - q_des
    per_step = beta * np.sum(err * err, axis=-1)
    disc = gamma ** np.arange(per_step.shape[-1])
    return np.sum(per_step * disc, axis=-1)


TASKS = ("cartpole", "basketball")
"""The task names (``rpgpe learn --task``)."""


#: parameters that runs recorded before them did not have, with the value they ran with
_BEFORE_RECORDED = {"hold_kl": math.inf, "model_margin": 0.0, "model_starts": 0}


def recorded_overrides(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The overrides that rebuild a recorded run's task whatever the defaults are now (for
    resume, evaluate, video): its ``task_parameters`` as recorded, with JSON's null read back
    as the infinity it was written for where infinity switches a bound off, a parameter
    that did not exist when the run was recorded at the value it ran with, and the run's
    ``overrides`` on top."""

    def back(values: Mapping[str, Any]) -> dict[str, Any]:
        return {
            k: (math.inf if v is None and k in _UNBOUNDED_OK else v)
            for k, v in values.items()
            if k in _RULES
        }

    recorded = summary.get("task_parameters") or {}
    out = back(recorded)
    if recorded:
        task_cls = BasketballTask if summary.get("task") == "basketball" else CartPoleTask
        own = {f.name for f in fields(task_cls)}
        out.update({k: v for k, v in _BEFORE_RECORDED.items() if k in own and k not in recorded})
    out.update(back(summary.get("overrides") or {}))
    return out


def learner_defaults() -> dict[str, Any]:
    """learner_node's parameter file (config/learner_node.yaml): the tasks' defaults."""
    return cfg.node_parameters("rpgpe_learner", "learner_node")


@overload
def make_task(
    name: Literal["cartpole"], overrides: dict[str, Any] | None = ...
) -> CartPoleTask: ...
@overload
def make_task(
    name: Literal["basketball"], overrides: dict[str, Any] | None = ...
) -> BasketballTask: ...
@overload
def make_task(
    name: str, overrides: dict[str, Any] | None = ...
) -> CartPoleTask | BasketballTask: ...
def make_task(name: str, overrides: dict[str, Any] | None = None) -> CartPoleTask | BasketballTask:
    """The task ``name`` with its defaults from :func:`learner_defaults` and ``overrides``."""
    if name not in TASKS:
        raise ValueError(f"task: expected one of {TASKS}, got {name!r}")
    values = dict(learner_defaults().get(name, {}))
    values.update(overrides or {})
    if name == "cartpole":
        return CartPoleTask.from_mapping(values)
    return BasketballTask.from_mapping(values)
