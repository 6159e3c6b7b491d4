"""Tests of the stereo ball tracker (ball_tracker/stereo.py), with rendered MuJoCo images."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

os.environ.setdefault("MUJOCO_GL", "egl")

from ball_tracker.stereo import (
    BallTracker,
    ballistic_start,
    detect_ball,
    fit_ballistic,
    plane_crossing,
    to_world,
    triangulate,
)

CONFIG = (
    Path(__file__).resolve().parents[1] / "src/ball_tracker/ball_tracker/config/tracker_node.yaml"
)
W, H = 320, 240
G = np.array([0.0, 0.0, -9.81])
FPS = 60.0

# Two parallel cameras 3 m from the flight (x = 0 plane), looking along -x, baseline 0.3 m
# along +y (the left camera's +x optical axis), shadows off.
SCENE = f"""
<mujoco>
  <visual><quality shadowsize="0"/><global offwidth="{W}" offheight="{H}"/></visual>
  <asset><material name="orange" rgba="1 0.45 0.05 1" specular="0.3" shininess="0.5"/></asset>
  <worldbody>
    <light pos="1 1 5" dir="0 0 -1" castshadow="false" diffuse="0.8 0.8 0.8"/>
    <geom type="plane" size="5 5 0.1" rgba="0.5 0.5 0.5 1"/>
    <camera name="left" pos="3 1.1 1.5" xyaxes="0 1 0 0 0 1" fovy="45"/>
    <camera name="right" pos="3 1.4 1.5" xyaxes="0 1 0 0 0 1" fovy="45"/>
    <body name="ball" mocap="true" pos="0 0 -1">
      <geom type="sphere" size="0.11" material="orange" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""


class Rig:
    """The MuJoCo scene, one renderer, and the calibration from robot_sim_bridge.cameras."""

    def __init__(self) -> None:
        import mujoco
        from robot_sim_bridge.cameras import StereoCalibration, from_mujoco

        self.mj = mujoco
        self.model = mujoco.MjModel.from_xml_string(SCENE)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.calib = StereoCalibration(
            from_mujoco(self.model, self.data, "left", W, H),
            from_mujoco(self.model, self.data, "right", W, H),
        )
        self.P_left, self.P_right = self.calib.projection_matrices()
        self.T_world_left = self.calib.T_world_left()
        self.renderer = mujoco.Renderer(self.model, H, W)

    def render(self, ball: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.data.mocap_pos[0] = ball
        self.mj.mj_forward(self.model, self.data)
        self.renderer.update_scene(self.data, "left")
        left = self.renderer.render().copy()
        self.renderer.update_scene(self.data, "right")
        right = self.renderer.render().copy()
        return left, right


@pytest.fixture(scope="module")
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.renderer.close()


# -- triangulation -----------------------------------------------------------------------------
def test_triangulation_of_known_points_is_exact_without_noise() -> None:
    rng = np.random.default_rng(3)
    f, cx, cy, B = 290.0, 159.5, 119.5, 0.3
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
    P_l = np.hstack([K, np.zeros((3, 1))])
    P_r = np.hstack([K, [[-f * B], [0.0], [0.0]]])
    X = np.column_stack(
        [rng.uniform(-1.5, 1.5, 50), rng.uniform(-1, 1, 50), rng.uniform(1.5, 5.0, 50)]
    )

    def proj(P: np.ndarray) -> np.ndarray:
        h = X @ P[:, :3].T + P[:, 3]
        return h[:, :2] / h[:, 2:]

    for refine in (False, True):
        got = triangulate(P_l, P_r, proj(P_l), proj(P_r), refine=refine)
        assert np.max(np.abs(got - X)) < 1e-6  # far below a millimetre
    one = triangulate(P_l, P_r, proj(P_l)[0], proj(P_r)[0])
    assert one.shape == (3,) and np.allclose(one, X[0], atol=1e-9)
    # a general (non-rectified) pair too
    R = np.array([[0.96, 0.0, -0.28], [0.0, 1.0, 0.0], [0.28, 0.0, 0.96]])
    R /= np.linalg.norm(R, axis=0)
    P_g = K @ np.hstack([R, [[-0.5], [0.1], [0.2]]])
    assert np.max(np.abs(triangulate(P_l, P_g, proj(P_l), proj(P_g)) - X)) < 1e-6
    # noise is reduced, not amplified, by the refinement (ML estimate)
    noisy_l = proj(P_l) + rng.normal(0, 0.3, (50, 2))
    noisy_r = proj(P_r) + rng.normal(0, 0.3, (50, 2))
    e0 = np.linalg.norm(triangulate(P_l, P_r, noisy_l, noisy_r, refine=False) - X, axis=1)
    e1 = np.linalg.norm(triangulate(P_l, P_r, noisy_l, noisy_r, refine=True) - X, axis=1)
    assert e1.mean() <= e0.mean() * 1.05


def test_to_world_uses_the_left_camera_pose(rig: Rig) -> None:
    p_world = np.array([0.2, 1.3, 1.7])
    cam = rig.calib.left
    p_left = cam.world_to_camera(p_world)
    assert np.allclose(to_world(p_left, rig.T_world_left), p_world, atol=1e-12)
    with pytest.raises(ValueError, match="T_world_left"):
        to_world(p_left, np.eye(3))


def test_rendered_ball_is_detected_and_triangulated(rig: Rig) -> None:
    for pos in ([0.0, 1.0, 1.5], [0.3, 0.3, 2.0], [-0.4, 1.9, 1.0]):
        ball = np.array(pos)
        left, right = rig.render(ball)
        ul, ur = detect_ball(left), detect_ball(right)
        assert ul is not None and ur is not None
        assert np.allclose(ul, rig.calib.left.project(ball), atol=0.25)
        assert np.allclose(ur, rig.calib.right.project(ball), atol=0.25)
        xyz = to_world(triangulate(rig.P_left, rig.P_right, ul, ur), rig.T_world_left)
        assert np.linalg.norm(xyz - ball) < 0.03


# -- ballistic fit -----------------------------------------------------------------------------
def test_fit_ballistic_recovers_the_path_and_rejects_outliers() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(40) / FPS + 3.0
    p0, v0 = np.array([0.1, 0.2, 1.3]), np.array([0.2, 2.3, 3.6])
    tau = t - t[0]
    pts = p0 + v0 * tau[:, None] + 0.5 * G * tau[:, None] ** 2
    exact = fit_ballistic(t, pts)
    assert np.allclose(exact.p0, p0, atol=1e-9) and np.allclose(exact.v0, v0, atol=1e-9)
    assert exact.inliers.all() and exact.rms < 1e-9
    noisy = pts + rng.normal(0, 0.003, pts.shape)
    noisy[[5, 17, 30]] += [[0.3, 0, 0], [0, -0.2, 0.1], [0, 0, 0.5]]
    fit = fit_ballistic(t, noisy)
    assert set(np.flatnonzero(~fit.inliers)) == {5, 17, 30}
    assert np.allclose(fit.v0, v0, atol=0.05) and np.allclose(fit.p0, p0, atol=0.01)
    assert np.allclose(fit.position(t[10]), pts[10], atol=0.005)
    # without the rejection round the outliers would drag the fit
    naive = fit_ballistic(t, noisy, outlier_threshold=np.inf)
    err_naive, err_fit = np.linalg.norm(naive.v0 - v0), np.linalg.norm(fit.v0 - v0)
    assert naive.inliers.all() and err_naive > 0.05 and err_naive > 3 * err_fit
    with pytest.raises(ValueError, match="points"):
        fit_ballistic(t, noisy[:-1])
    with pytest.raises(ValueError, match="times"):
        fit_ballistic(t[:2], noisy[:2])


def test_plane_crossing_closed_form() -> None:
    t = np.arange(30) / FPS
    p0, v0 = np.array([0.0, 0.2, 1.3]), np.array([0.1, 2.0, 3.0])
    pts = p0 + v0 * t[:, None] + 0.5 * G * t[:, None] ** 2
    fit = fit_ballistic(t, pts)
    # z(t) = 1.3 + 3 t - 4.905 t^2 = 1.0
    roots = np.roots([-4.905, 3.0, 0.3])
    t_down, t_up = roots.max(), roots.min()
    x, y, tc = plane_crossing(fit, 1.0) or (np.nan,) * 3
    assert tc == pytest.approx(t_down, abs=1e-9)
    assert (x, y) == pytest.approx((0.1 * t_down, 0.2 + 2.0 * t_down), abs=1e-9)
    # the ascending root of the 1.0 m plane lies before the release (t < 0)
    up = plane_crossing(fit, 1.0, descending=False)
    assert up is not None and up[2] == pytest.approx(t_up, abs=1e-9)
    assert plane_crossing(fit, 5.0) is None  # above the apex


# -- the tracker on rendered throws -------------------------------------------------------------
def _throws() -> list[tuple[np.ndarray, np.ndarray]]:
    """Six throws from the robot's hand towards the goal region around (0, 2)."""
    rng = np.random.default_rng(11)
    out = []
    for _ in range(6):
        p0 = np.array([rng.uniform(-0.3, 0.3), 0.2, 1.3])
        vz = rng.uniform(3.0, 4.0)
        y_goal = rng.uniform(1.6, 2.4)
        t_cross = (vz + np.sqrt(vz**2 + 2 * 9.81 * (p0[2] - 1.0))) / 9.81
        out.append((p0, np.array([rng.uniform(-0.3, 0.3), (y_goal - p0[1]) / t_cross, vz])))
    return out


def test_tracker_crossing_within_2_cm_on_rendered_throws(rig: Rig) -> None:
    params = yaml.safe_load(CONFIG.read_text())["tracker_node"]["ros__parameters"]
    tracker = BallTracker.from_params(
        params, P_left=rig.P_left, P_right=rig.P_right, T_world_left=rig.T_world_left
    )
    errors = []
    for p0, v0 in _throws():
        tracker.reset()
        t_release = 12.5  # arbitrary clock offset
        # ground truth: z(t) = 1.0 on the way down
        tc = (v0[2] + np.sqrt(v0[2] ** 2 + 2 * 9.81 * (p0[2] - 1.0))) / 9.81
        truth = p0 + v0 * tc + 0.5 * G * tc**2
        predicted: Any = None
        for k in range(200):
            t = k / FPS
            ball = p0 + v0 * t + 0.5 * G * t**2
            if ball[2] < 0.5:
                break
            left, right = rig.render(ball)
            tracker.add(t_release + t, left, right)
            if t < tc:  # before the ball reaches the plane: no observed crossing yet
                assert tracker.crossing() is None
                if t > 0.45 and predicted is None:
                    predicted = tracker.crossing(extrapolate=True)
        assert tracker.complete
        c = tracker.crossing()
        assert c is not None
        err = float(np.hypot(c[0] - truth[0], c[1] - truth[1]))
        errors.append(err)
        assert c[2] == pytest.approx(t_release + tc, abs=0.005)
        assert predicted is not None  # an early extrapolated prediction was available
        assert np.hypot(predicted[0] - truth[0], predicted[1] - truth[1]) < 0.05
    print("crossing errors [cm]:", np.round(np.array(errors) * 100, 2))
    assert max(errors) < 0.02, errors


def test_the_ball_in_the_hand_before_the_release_is_left_out_of_the_fit(rig: Rig) -> None:
    """A shot: the hand carries the ball for 0.4 s, accelerating it (not on a ballistic
    path), then releases it. The crossing comes from the free flight only."""
    params = yaml.safe_load(CONFIG.read_text())["tracker_node"]["ros__parameters"]
    tracker = BallTracker.from_params(
        params, P_left=rig.P_left, P_right=rig.P_right, T_world_left=rig.T_world_left
    )
    rng = np.random.default_rng(23)
    errors = []
    for _ in range(4):
        tracker.reset()
        t_release = 0.4
        p_rel = np.array([rng.uniform(-0.2, 0.2), 0.25, 1.25])
        v_rel = np.array([rng.uniform(-0.2, 0.2), rng.uniform(1.6, 2.0), rng.uniform(3.0, 3.6)])
        a_hand = v_rel / t_release  # from rest, uniformly accelerated along the release velocity
        tc = (v_rel[2] + np.sqrt(v_rel[2] ** 2 + 2 * 9.81 * (p_rel[2] - 1.0))) / 9.81
        truth = p_rel + v_rel * tc + 0.5 * G * tc**2
        release_frame = None
        for k in range(200):
            t = k / FPS
            if t < t_release:
                ball = p_rel - 0.5 * a_hand * (t_release - t) ** 2  # p(t_release) = p_rel
            else:
                release_frame = k if release_frame is None else release_frame
                tau = t - t_release
                ball = p_rel + v_rel * tau + 0.5 * G * tau**2
            if ball[2] < 0.6:
                break
            tracker.add(t, *rig.render(ball))
        c = tracker.crossing()
        assert c is not None
        errors.append(float(np.hypot(c[0] - truth[0], c[1] - truth[1])))
        start = ballistic_start(
            tracker.times, np.array(tracker.points), G, tracker.flight_tolerance, 6
        )
        assert abs(start - release_frame) <= 3, (start, release_frame)
    assert max(errors) < 0.01, errors


def test_ballistic_start_steps_over_one_stray_observation_not_two() -> None:
    t = np.arange(30) / FPS
    flight = np.array([0.0, 1.0, 1.2]) + np.outer(t, [0.1, 2.0, 3.0]) + 0.5 * np.outer(t**2, G)
    hand = flight.copy()
    hand[:10] += np.array([0.0, 0.0, 0.05])  # carried 5 cm off the path
    assert ballistic_start(t, hand, G, 0.01, 6) == 10
    stray = flight.copy()
    stray[15] += 0.2  # one bad detection in the flight
    assert ballistic_start(t, stray, G, 0.01, 6) == 0
    two = flight.copy()
    two[[14, 15]] += 0.2
    assert ballistic_start(t, two, G, 0.01, 6) == 16
    assert ballistic_start(t[:5], flight[:5], G, 0.01, 6) == 0  # fewer than min_points


def test_no_ball_gives_none(rig: Rig) -> None:
    left, right = rig.render(np.array([0.0, 0.0, -5.0]))  # below the floor: not visible
    assert detect_ball(left) is None and detect_ball(right) is None
    tr = BallTracker(rig.P_left, rig.P_right, rig.T_world_left)
    assert tr.add(0.0, left, right) is None
    assert tr.crossing() is None and tr.crossing(extrapolate=True) is None
    # a blob smaller than min_area is no ball either
    img = np.zeros((H, W, 3), np.uint8)
    img[100:103, 100:103] = (255, 115, 13)
    assert detect_ball(img, min_area=20) is None
    assert detect_ball(img, min_area=5) == pytest.approx((101.0, 101.0))
    # the largest orange blob wins; a blob cut by the border is rejected
    img[50:70, 200:220] = (255, 115, 13)
    assert detect_ball(img) == pytest.approx((209.5, 59.5))
    edge = np.zeros((H, W, 3), np.uint8)
    edge[0:10, 30:50] = (255, 115, 13)
    assert detect_ball(edge) is None


def _detect_on_the_whole_image(image: np.ndarray, min_area: int = 20) -> tuple[float, float] | None:
    """detect_ball as it was before the bounding-box crop: every step on the whole mask."""
    import cv2
    from ball_tracker.stereo import ball_mask

    mask = ball_mask(image)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    best = int(np.argmax(areas)) + 1
    if areas[best - 1] < min_area:
        return None
    x, y, w, h = (int(stats[best, k]) for k in range(4))
    if x == 0 or y == 0 or x + w == mask.shape[1] or y + h == mask.shape[0]:
        return None
    blob = np.where(labels[y : y + h, x : x + w] == best, 255, 0).astype(np.uint8)
    contours, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros_like(blob)
    cv2.drawContours(filled, contours, -1, 255, thickness=cv2.FILLED)
    m = cv2.moments(filled, binaryImage=True)
    return (x + m["m10"] / m["m00"], y + m["m01"] / m["m00"])


def test_detection_on_the_masks_bounding_box_equals_the_whole_image_bit_for_bit() -> None:
    """Random scenes of orange blobs (equal areas: the raster order decides; holes; blobs at
    the border; stray pixels; none): the same position, bit for bit, as labelling the whole
    image."""
    rng = np.random.default_rng(20261215)
    orange = np.array([255, 115, 13], np.uint8)
    seen = {"none": 0, "found": 0}
    for _ in range(300):
        grey = rng.integers(0, 256, size=(H, W, 1), dtype=np.uint8)  # saturation 0
        img = np.repeat(grey, 3, axis=2)
        if rng.random() < 0.1:  # two blobs of the same area: the first in raster order
            img[40:50, 200:210] = orange
            img[120:130, 60:70] = orange
        for _ in range(int(rng.integers(0, 4))):
            h, w = (int(v) for v in rng.integers(3, 25, size=2))
            y, x = int(rng.integers(0, H - h + 1)), int(rng.integers(0, W - w + 1))
            img[y : y + h, x : x + w] = orange
            if rng.random() < 0.3 and h > 6 and w > 6:  # a hole (a highlight)
                img[y + h // 2, x + w // 2] = (250, 250, 250)
        for _ in range(int(rng.integers(0, 6))):  # single stray pixels
            img[int(rng.integers(0, H)), int(rng.integers(0, W))] = orange
        got, want = detect_ball(img), _detect_on_the_whole_image(img)
        seen["none" if want is None else "found"] += 1
        assert got == want  # tuples of floats: exact equality
    assert min(seen.values()) > 30  # both outcomes were exercised


def test_encoding_and_size_errors(rig: Rig) -> None:
    left, right = rig.render(np.array([0.0, 1.0, 1.5]))
    with pytest.raises(ValueError, match=r"dtype uint8.*got float32"):
        detect_ball(left.astype(np.float32))
    with pytest.raises(ValueError, match=r"shape \(H, W, 3\).*got \(240, 320\)"):
        detect_ball(left[:, :, 0])
    with pytest.raises(ValueError, match=r"shape \(H, W, 3\).*got \(240, 320, 4\)"):
        detect_ball(np.dstack([left, left[:, :, :1]]))
    with pytest.raises(ValueError, match=r"encoding: expected one of \['rgb8', 'bgr8'\]"):
        detect_ball(left, encoding="mono8")
    # bgr8 input of the same scene gives the same answer
    assert detect_ball(left[:, :, ::-1].copy(), encoding="bgr8") == pytest.approx(detect_ball(left))
    # interpreting RGB as BGR turns orange into blue: not a ball
    assert detect_ball(left, encoding="bgr8") is None
    tr = BallTracker(rig.P_left, rig.P_right, rig.T_world_left)
    with pytest.raises(ValueError, match=r"right: expected the size of left"):
        tr.add(0.0, left, right[:200])
    with pytest.raises(ValueError, match="left"):
        tr.add(0.0, left.astype(np.uint16), right)
    with pytest.raises(ValueError, match="P_left"):
        BallTracker(np.eye(3), rig.P_right)
    with pytest.raises(RuntimeError, match="calibration"):
        BallTracker().add(0.0, left, right)


def test_config_keys_are_constructor_keywords() -> None:
    params = yaml.safe_load(CONFIG.read_text())["tracker_node"]["ros__parameters"]
    tr = BallTracker(**params)  # every key is a keyword of the constructor
    assert tr.plane_height == 1.0 and tr.min_area == params["min_area"]
    assert tr.hsv_low == tuple(float(x) for x in params["hsv_low"])
