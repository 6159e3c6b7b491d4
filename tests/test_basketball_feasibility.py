"""The basketball task is feasible in the simulator: a 0.5 s right-arm motion from home throws
the ball from the cup so that it crosses z = 1.0 m descending within the goal ring.

THROW was found offline by a small cross-entropy search (32 samples x 22 iterations over the
21 parameters of sim.throw_trajectory, cost = distance at the crossing + penalties above 90 %
of the joint speed limits), not with the project's learner. The nominal trajectory (elbow
slowly extending) must not score.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported (collected first)

import mujoco
import numpy as np
from robot_sim_bridge.sim import (
    BASKETBALL_DURATION,
    BASKETBALL_JOINTS,
    CONTROL_PERIOD,
    VELOCITY_LIMITS,
    CBiSim,
    nominal_basketball_trajectory,
    throw_trajectory,
)

# (delta rad, start s, duration s) per joint, BASKETBALL_JOINTS order
THROW = (
    np.array([1.015, -0.0967, -0.0095, -0.6611, 0.0383, -0.7954, -0.1235]),
    np.array([0.1323, 0.0277, 0.1089, 0.2273, 0.0863, 0.0, 0.0821]),
    np.array([0.2891, 0.1714, 0.3378, 0.2727, 0.3272, 0.3186, 0.248]),
)
GOAL = np.array([0.0, 2.0])
RING_RADIUS = 0.23
PLANE_Z = 1.0


def _run(sim: CBiSim, trajectory, max_time: float = 2.0) -> dict:  # type: ignore[no-untyped-def]
    """Play ``trajectory(t) -> (q, qd)`` for 0.5 s, then hold; find the descending crossing."""
    sim.reset()
    r = slice(8, 15)
    vmax, tmax = np.zeros(7), np.zeros(7)
    qmin, qmax = np.full(7, np.inf), np.full(7, -np.inf)
    prev = sim.ball_position()
    crossing = None
    for k in range(round(max_time / CONTROL_PERIOD)):
        t = k * CONTROL_PERIOD
        q, qd = trajectory(min(t, BASKETBALL_DURATION))
        if t >= BASKETBALL_DURATION:
            qd = np.zeros(7)
        rep = sim.command(q, qd, BASKETBALL_JOINTS)
        assert rep.ok, rep.message
        sim.step()
        vmax = np.maximum(vmax, np.abs(sim.qvel()[r]))
        tmax = np.maximum(tmax, np.abs(sim.torques()[r]))
        qmin, qmax = np.minimum(qmin, sim.qpos()[r]), np.maximum(qmax, sim.qpos()[r])
        p = sim.ball_position()
        if prev[2] >= PLANE_Z > p[2]:
            a = (prev[2] - PLANE_Z) / (prev[2] - p[2])
            crossing = (prev + a * (p - prev))[:2]
            break
        prev = p
    return {
        "crossing": crossing,
        "time": sim.time,
        "vmax": vmax,
        "tmax": tmax,
        "qmin": qmin,
        "qmax": qmax,
        "vz": sim.ball_velocity()[2],
    }


def test_model_has_no_scripted_release() -> None:
    sim = CBiSim(scene="basketball")
    m = sim.model
    assert m.neq == 0  # no weld or other equality constraint
    ball = m.body("ball").id
    assert m.jnt_type[m.body_jntadr[ball]] == mujoco.mjtJoint.mjJNT_FREE
    assert m.body_mass[ball] == 0.5 and m.geom("ball").size[0] == 0.11
    ring = [g for g in range(m.ngeom) if m.geom(g).name.startswith("goal")]
    assert len(ring) == 17
    centre = np.mean([m.geom_pos[g] for g in ring[:16]], axis=0)
    np.testing.assert_allclose(centre, [0.0, 2.0, 0.9], atol=1e-9)
    assert all(m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0 for g in ring)


def test_throw_scores() -> None:
    sim = CBiSim(scene="basketball")
    res = _run(sim, lambda t: throw_trajectory(t, *THROW))
    assert res["crossing"] is not None, "the ball never crossed z = 1 m descending"
    d = float(np.linalg.norm(res["crossing"] - GOAL))
    print(f"\ncrossing point {res['crossing'].round(4)} at t = {res['time']:.3f} s, d = {d:.4f} m")
    print("peak |qdot| (rad/s)", res["vmax"].round(2), "limits", VELOCITY_LIMITS[8:])
    print("peak |tau| (Nm)", res["tmax"].round(2), "limits", sim.batch.torque_limits[8:])
    assert res["vz"] < 0
    assert d < RING_RADIUS
    assert np.all(res["vmax"] <= VELOCITY_LIMITS[8:])
    assert np.all(res["tmax"] <= sim.batch.torque_limits[8:])
    assert np.all(res["qmin"] >= sim.batch.q_min[8:] - 1e-3)
    assert np.all(res["qmax"] <= sim.batch.q_max[8:] + 1e-3)
    assert res["time"] > BASKETBALL_DURATION  # it crossed in free flight, after the motion


def test_nominal_trajectory_does_not_score() -> None:
    sim = CBiSim(scene="basketball")
    _, qd = nominal_basketball_trajectory(0.25)
    assert qd[BASKETBALL_JOINTS.index("r_elbow")] < 0  # extending
    assert np.count_nonzero(qd) == 1
    res = _run(sim, nominal_basketball_trajectory)
    if res["crossing"] is not None:
        assert np.linalg.norm(res["crossing"] - GOAL) > 1.0
