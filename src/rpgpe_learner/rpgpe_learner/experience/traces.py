"""A cart-pole episode bag as the per-step arrays a learned model trains on
(:class:`~rpgpe_learner.learning.model.EpisodeTrace`): what the robot was commanded
(``/joint_commands``), what its joints did (``/joint_states``) and what the PS Move measured
(``/psmove/imu``). Read from the bags only, so a run over ROS and a run in-process, whose
bags are bit-identical, give the same traces.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rpgpe_learner.experience.reader import EpisodeReader
from rpgpe_learner.experience.store import IncompleteEpisodeError, episode_path
from rpgpe_learner.learning.model import EpisodeTrace

TOPICS = ("/joint_states", "/joint_commands", "/psmove/imu")


def read_trace(path: str | os.PathLike[str], joints: Sequence[str], gyro_axis: int) -> EpisodeTrace:
    """The trace of the cart-pole episode bag at ``path``: the ``joints`` (the task's
    commanded joints, by name) and the PS Move's angular velocity about ``gyro_axis`` after
    each step (a reading stamped at the reset, as sim_node publishes, is left out: the
    in-process bags have none).

    Raises:
        IncompleteEpisodeError: the bag cannot be read, or its messages do not make one
            trial of the cart-pole (a joint missing, counts that do not match).
    """
    states: list[tuple[list[float], list[float]]] = []
    commands: list[tuple[list[float], list[float]]] = []
    gyro: list[float] = []
    where = Path(path)
    with EpisodeReader(path) as reader:
        for topic, _, t_ns, msg in reader.messages(TOPICS):
            if topic == "/joint_states":
                names = list(msg.name)
                try:
                    idx = [names.index(j) for j in joints]
                except ValueError:
                    raise IncompleteEpisodeError(
                        f"{where}: /joint_states: expected the joints {list(joints)}, got {names}"
                    ) from None
                states.append(([msg.position[i] for i in idx], [msg.velocity[i] for i in idx]))
            elif topic == "/joint_commands":
                if list(msg.joint_names) != list(joints) or len(msg.points) != 1:
                    raise IncompleteEpisodeError(
                        f"{where}: /joint_commands: expected one point for {list(joints)}, "
                        f"got {len(msg.points)} for {list(msg.joint_names)}"
                    )
                point = msg.points[0]
                commands.append((list(point.positions), list(point.velocities)))
            elif t_ns > 0:  # the reading at reset (sim_node publishes one) is not a step's
                w = msg.angular_velocity
                gyro.append(float((w.x, w.y, w.z)[gyro_axis]))
    steps = len(commands)
    if steps < 1 or len(states) != steps + 1 or len(gyro) != steps:
        raise IncompleteEpisodeError(
            f"{where}: expected T commands, T + 1 joint states and T IMU messages, got "
            f"{steps}, {len(states)} and {len(gyro)}"
        )
    q = np.array([s[0] for s in states], dtype=float)
    qd = np.array([s[1] for s in states], dtype=float)
    q_des = np.array([c[0] for c in commands], dtype=float)
    qd_des = np.array([c[1] for c in commands], dtype=float)
    return EpisodeTrace(q=q, qd=qd, q_des=q_des, qd_des=qd_des, gyro=np.array(gyro))


def read_iteration(
    run_dir: str | os.PathLike[str],
    iteration: int,
    trials: Sequence[int],
    joints: Sequence[str],
    gyro_axis: int,
) -> list[EpisodeTrace]:
    """The traces of ``trials`` of ``iteration`` of the run in ``run_dir``, in that order."""
    return [read_trace(episode_path(run_dir, iteration, int(i)), joints, gyro_axis) for i in trials]
