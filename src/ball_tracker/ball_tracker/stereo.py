"""Stereo ball tracker of the basketball task (Sugimoto et al. 2016, eq. 11, Fig. 9).

Pipeline per image pair: colour segmentation of the orange ball in each image
(:func:`detect_ball`), linear triangulation in the left optical frame with the ROS stereo
projection matrices (:func:`triangulate`), transform to the world (:func:`to_world`).
Over a throw: least-squares fit of a ballistic path with known gravity and one round of
outlier rejection (:func:`fit_ballistic`), and the point where the path crosses the
horizontal plane ``z = height`` on the way down (:func:`plane_crossing`), which is what
the terminal reward of eq. 11 is computed from. :class:`BallTracker` strings it together.

Conventions (docs/CONVENTIONS.md, robot_sim_bridge/cameras.py): pixel ``(u, v)`` with
``u`` to the right, ``v`` down and the centre of pixel ``(0, 0)`` at ``(0, 0)``;
``P_left = K [I | 0]``, ``P_right = K [I | (-f_x B, 0, 0)]`` in the left optical frame;
``T_world_left`` is the 4x4 pose of the left optical frame in the world (z up).

No rclpy here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "BallTracker",
    "BallisticFit",
    "detect_ball",
    "fit_ballistic",
    "plane_crossing",
    "to_world",
    "triangulate",
]

_ENCODINGS = ("rgb8", "bgr8")
DEFAULT_HSV_LOW = (5, 100, 5)
DEFAULT_HSV_HIGH = (25, 255, 255)


# -- detection ---------------------------------------------------------------------------
def _check_image(image: Any, encoding: str, name: str = "image") -> NDArray[np.uint8]:
    if encoding not in _ENCODINGS:
        raise ValueError(f"encoding: expected one of {list(_ENCODINGS)}, got {encoding!r}")
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name}: expected a numpy array (H, W, 3) uint8, got {type(image)}")
    if image.dtype != np.uint8:
        raise ValueError(f"{name}: expected dtype uint8 ({encoding}), got {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"{name}: expected shape (H, W, 3) ({encoding}), got {image.shape}")
    return image


def _check_hsv(value: Sequence[float], name: str) -> NDArray[np.uint8]:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (3,) or np.any(a < 0) or a[0] > 180 or np.any(a[1:] > 255):
        raise ValueError(
            f"{name}: expected (H, S, V) with H in [0, 180], S, V in [0, 255] (OpenCV), "
            f"got {list(np.ravel(value))}"
        )
    return a.astype(np.uint8)


def ball_mask(
    image: NDArray[np.uint8],
    hsv_low: Sequence[float] = DEFAULT_HSV_LOW,
    hsv_high: Sequence[float] = DEFAULT_HSV_HIGH,
    encoding: str = "rgb8",
) -> NDArray[np.uint8]:
    """Binary mask (0/255, ``H x W``) of the pixels inside the HSV box.

    HSV in OpenCV units (H in [0, 180]). If ``hsv_low[0] > hsv_high[0]`` the hue range
    wraps through red (``H >= low or H <= high``).
    """
    img = _check_image(image, encoding)
    lo, hi = _check_hsv(hsv_low, "hsv_low"), _check_hsv(hsv_high, "hsv_high")
    code = cv2.COLOR_RGB2HSV if encoding == "rgb8" else cv2.COLOR_BGR2HSV
    hsv = cv2.cvtColor(np.ascontiguousarray(img), code)
    if lo[0] <= hi[0]:
        return np.asarray(cv2.inRange(hsv, lo, hi), dtype=np.uint8)
    a = cv2.inRange(hsv, lo, np.array([180, hi[1], hi[2]], dtype=np.uint8))
    b = cv2.inRange(hsv, np.array([0, lo[1], lo[2]], dtype=np.uint8), hi)
    return np.asarray(cv2.bitwise_or(a, b), dtype=np.uint8)


def detect_ball(
    image: NDArray[np.uint8],
    hsv_low: Sequence[float] = DEFAULT_HSV_LOW,
    hsv_high: Sequence[float] = DEFAULT_HSV_HIGH,
    min_area: int = 20,
    encoding: str = "rgb8",
) -> tuple[float, float] | None:
    """Sub-pixel image position ``(u, v)`` of the orange ball, or ``None``.

    Colour segmentation in HSV, the largest 8-connected blob of at least ``min_area``
    pixels, its holes filled (a specular highlight is desaturated and falls out of the
    colour box), and the centroid of the filled silhouette from its image moments.

    The silhouette centroid is used rather than a colour- or brightness-weighted centroid
    because shading shifts the latter towards the lit side. For the same reason the
    default value floor is very low (V >= 5): anti-aliased edge pixels keep the ball's hue
    and saturation but lose value, more so on the shaded side, so a higher floor erodes
    the shaded rim and moves the centroid towards the light (measured in the rendered
    test scene: V >= 40 gives a 0.3 px bias, V >= 5 less than 0.1 px). Blobs touching the
    image border are rejected (cut off: biased centroid). Remaining bias: the image of a
    sphere is an ellipse whose centre lies slightly outwards of the projected sphere
    centre, by ``~ f tan(theta) (r/d)^2`` (<= 0.1 px for a 0.11 m ball at 3 m).

    Parameters
    ----------
    image : ndarray
        ``(H, W, 3)`` uint8 in ``encoding``.
    hsv_low, hsv_high : sequence of 3 numbers
        Inclusive HSV box (OpenCV units: H in [0, 180], S and V in [0, 255]).
    min_area : int
        Smallest blob [pixels] accepted as the ball.
    encoding : str
        ``"rgb8"`` (default) or ``"bgr8"`` (``sensor_msgs/Image`` encodings).

    Returns
    -------
    (u, v) or None
        Pixel coordinates (pixel centres at integers), ``None`` when no blob is big enough.

    Raises
    ------
    ValueError
        Wrong dtype, shape or encoding, or an invalid HSV box.
    """
    mask = ball_mask(image, hsv_low, hsv_high, encoding)
    if min_area < 1:
        raise ValueError(f"min_area: expected an integer >= 1, got {min_area!r}")
    # the components of the bounding box of the mask's pixels are those of the whole mask,
    # in the same (raster) order: labelled there, at a fraction of the cost
    x0, y0, bw, bh = cv2.boundingRect(mask)
    if bw == 0 or bh == 0:
        return None
    n, labels, stats, _ = cv2.connectedComponentsWithStats(
        mask[y0 : y0 + bh, x0 : x0 + bw], connectivity=8
    )
    if n <= 1:  # pragma: no cover - a non-empty box holds a component
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    best = int(np.argmax(areas)) + 1
    if areas[best - 1] < min_area:
        return None
    x, y, w, h = (int(stats[best, k]) for k in range(4))
    blob = np.where(labels[y : y + h, x : x + w] == best, 255, 0).astype(np.uint8)
    x, y = x + x0, y + y0
    H, W = mask.shape
    if x == 0 or y == 0 or x + w == W or y + h == H:
        return None  # cut by the image border: its centroid would be biased
    # fill holes: draw the outer contour filled
    contours, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros_like(blob)
    cv2.drawContours(filled, contours, -1, 255, thickness=cv2.FILLED)
    m = cv2.moments(filled, binaryImage=True)
    if m["m00"] <= 0:  # pragma: no cover - a non-empty blob has area
        return None
    return (x + m["m10"] / m["m00"], y + m["m01"] / m["m00"])


# -- geometry ------------------------------------------------------------------------------
def _check_P(P: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(P, dtype=np.float64)
    if a.shape != (3, 4) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected a finite 3x4 projection matrix, got shape {a.shape}")
    return a


def _project(P: FloatArray, X: FloatArray) -> FloatArray:
    h = X @ P[:, :3].T + P[:, 3]
    return np.asarray(h[..., :2] / h[..., 2:3], dtype=np.float64)


def triangulate(
    P_left: ArrayLike,
    P_right: ArrayLike,
    uv_left: ArrayLike,
    uv_right: ArrayLike,
    refine: bool = True,
) -> FloatArray:
    """3-D point(s) from a pixel correspondence, in the frame of the ``P`` matrices.

    Linear DLT (rows normalised, smallest right singular vector), then, with ``refine``,
    three Gauss-Newton steps on the reprojection error in both images (the maximum-
    likelihood point under isotropic pixel noise).

    Parameters
    ----------
    P_left, P_right : array_like
        3x4 projection matrices (ROS ``CameraInfo.p``: the left optical frame).
    uv_left, uv_right : array_like
        ``(2,)`` or ``(N, 2)`` pixel coordinates.
    refine : bool
        Gauss-Newton refinement after the DLT.

    Returns
    -------
    ndarray
        ``(3,)`` or ``(N, 3)``.

    Raises
    ------
    ValueError
        Bad shapes or non-finite values.
    """
    Pl, Pr = _check_P(P_left, "P_left"), _check_P(P_right, "P_right")
    ul = np.asarray(uv_left, dtype=np.float64)
    ur = np.asarray(uv_right, dtype=np.float64)
    single = ul.ndim == 1
    for name, a in (("uv_left", ul), ("uv_right", ur)):
        if a.shape[-1:] != (2,) or a.ndim not in (1, 2) or not np.all(np.isfinite(a)):
            raise ValueError(
                f"{name}: expected finite pixel coordinates (2,) or (N, 2), got {a.shape}"
            )
    if ul.shape != ur.shape:
        raise ValueError(f"uv_right: expected the shape of uv_left {ul.shape}, got {ur.shape}")
    ul2, ur2 = ul.reshape(-1, 2), ur.reshape(-1, 2)
    out = np.empty((ul2.shape[0], 3))
    for i in range(ul2.shape[0]):
        (u1, v1), (u2, v2) = ul2[i], ur2[i]
        A = np.stack(
            [u1 * Pl[2] - Pl[0], v1 * Pl[2] - Pl[1], u2 * Pr[2] - Pr[0], v2 * Pr[2] - Pr[1]]
        )
        A /= np.linalg.norm(A, axis=1, keepdims=True)
        _, _, Vt = np.linalg.svd(A)
        X = Vt[-1, :3] / Vt[-1, 3]
        if refine:
            obs = np.array([u1, v1, u2, v2])
            for _ in range(3):
                res, Jac = _reproj(Pl, Pr, X, obs)
                step, *_ = np.linalg.lstsq(Jac, -res, rcond=None)
                X = X + step
        out[i] = X
    return out[0] if single else out


def _reproj(
    Pl: FloatArray, Pr: FloatArray, X: FloatArray, obs: FloatArray
) -> tuple[FloatArray, FloatArray]:
    res = np.empty(4)
    Jac = np.empty((4, 3))
    for k, P in enumerate((Pl, Pr)):
        h = P[:, :3] @ X + P[:, 3]
        res[2 * k] = h[0] / h[2] - obs[2 * k]
        res[2 * k + 1] = h[1] / h[2] - obs[2 * k + 1]
        Jac[2 * k] = (P[0, :3] * h[2] - P[2, :3] * h[0]) / h[2] ** 2
        Jac[2 * k + 1] = (P[1, :3] * h[2] - P[2, :3] * h[1]) / h[2] ** 2
    return res, Jac


def to_world(points: ArrayLike, T_world_left: ArrayLike) -> FloatArray:
    """Map points ``(..., 3)`` from the left optical frame to the world with ``T_world_left``."""
    T = np.asarray(T_world_left, dtype=np.float64)
    if T.shape != (4, 4) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError(f"T_world_left: expected a 4x4 homogeneous transform, got {T.shape}")
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"points: expected shape (..., 3), got {p.shape}")
    return np.asarray(p @ T[:3, :3].T + T[:3, 3], dtype=np.float64)


# -- ballistic fit ------------------------------------------------------------------------
@dataclass(frozen=True)
class BallisticFit:
    """``p(t) = p0 + v0 (t - t0) + g (t - t0)^2 / 2`` fitted to observed points.

    Attributes
    ----------
    p0, v0, gravity : ndarray (3,)
        Position at ``t0`` [m], velocity at ``t0`` [m/s], the known gravity [m/s^2].
    t0 : float
        Reference time [s] (the first observation).
    inliers : ndarray of bool (N,)
        Points kept by the outlier rejection.
    residuals : ndarray (N,)
        Distance [m] of every point (inliers and outliers) to the final fit.
    rms : float
        RMS residual of the inliers [m].
    """

    p0: FloatArray
    v0: FloatArray
    t0: float
    gravity: FloatArray
    inliers: NDArray[np.bool_]
    residuals: FloatArray
    rms: float

    def position(self, t: ArrayLike) -> FloatArray:
        """Fitted position(s) at time(s) ``t``: ``(3,)`` or ``(N, 3)``."""
        tau = np.asarray(t, dtype=np.float64)[..., None] - self.t0
        return np.asarray(self.p0 + self.v0 * tau + 0.5 * self.gravity * tau**2)

    def velocity(self, t: ArrayLike) -> FloatArray:
        """Fitted velocity at time(s) ``t``."""
        tau = np.asarray(t, dtype=np.float64)[..., None] - self.t0
        return np.asarray(self.v0 + self.gravity * tau)


def _lsq(tau: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
    A = np.column_stack([np.ones_like(tau), tau])
    sol, *_ = np.linalg.lstsq(A, y, rcond=None)
    return sol[0], sol[1]


def fit_ballistic(
    times: ArrayLike,
    points: ArrayLike,
    gravity: Sequence[float] = (0.0, 0.0, -9.81),
    outlier_threshold: float = 0.03,
    outlier_sigma: float = 4.0,
    min_points: int = 4,
) -> BallisticFit:
    """Least-squares ballistic path with known gravity and one round of outlier rejection.

    With gravity known, ``p(t) - g (t - t0)^2 / 2 = p0 + v0 (t - t0)`` is linear in
    ``(p0, v0)``: one 2-parameter line fit per axis. After the first fit, points whose
    residual exceeds ``max(outlier_threshold, outlier_sigma * 1.4826 * median residual)``
    are dropped and the fit is repeated once (if at least ``min_points`` remain).

    Parameters
    ----------
    times : array_like (N,)
        Observation times [s].
    points : array_like (N, 3)
        Observed positions [m] (world frame, the frame of ``gravity``).
    gravity : sequence of 3 floats
        Gravity in the frame of ``points``.
    outlier_threshold : float
        Floor of the rejection threshold [m] (so noise-free data loses nothing).
    outlier_sigma : float
        Threshold in robust standard deviations of the residuals.
    min_points : int
        Fewest points for a fit (>= 2).

    Returns
    -------
    BallisticFit

    Raises
    ------
    ValueError
        Mismatched shapes, non-finite values, or fewer than ``min_points`` points, or
        fewer than two distinct times.
    """
    t = np.asarray(times, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    g = np.asarray(gravity, dtype=np.float64)
    if t.ndim != 1 or p.shape != (t.shape[0], 3):
        raise ValueError(
            f"points: expected shape ({t.shape[0] if t.ndim == 1 else 'N'}, 3) "
            f"matching times {t.shape}, got {p.shape}"
        )
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ValueError(f"gravity: expected a finite 3-vector, got {list(np.ravel(gravity))}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
        raise ValueError("times, points: expected finite values, got NaN or inf")
    n_min = max(2, int(min_points))
    if t.shape[0] < n_min or np.ptp(t) <= 0:
        raise ValueError(
            f"times: expected at least {n_min} observations at distinct times, got {t.shape[0]}"
        )
    t0 = float(t[0])
    tau = t - t0
    y = p - 0.5 * g * tau[:, None] ** 2
    keep = np.ones(t.shape[0], dtype=bool)
    p0, v0 = _lsq(tau, y)
    r = np.linalg.norm(y - p0 - v0 * tau[:, None], axis=1)
    thr = max(outlier_threshold, outlier_sigma * 1.4826 * float(np.median(r)))
    candidate = r <= thr
    if candidate.sum() >= n_min and not candidate.all() and np.ptp(tau[candidate]) > 0:
        keep = candidate
        p0, v0 = _lsq(tau[keep], y[keep])
        r = np.linalg.norm(y - p0 - v0 * tau[:, None], axis=1)
    rms = float(np.sqrt(np.mean(r[keep] ** 2)))
    return BallisticFit(np.asarray(p0), np.asarray(v0), t0, g.copy(), keep, r, rms)


def ballistic_start(
    times: ArrayLike,
    points: ArrayLike,
    gravity: Sequence[float] = (0.0, 0.0, -9.81),
    tolerance: float = 0.03,
    min_points: int = 4,
) -> int:
    """Index of the first observation of the free flight that ends the sequence.

    Grows the flight backwards from its last ``min_points`` observations: an earlier one
    joins while it lies within ``tolerance`` [m] of the path fitted to those after it. One
    observation off the path (a bad detection) is stepped over when the one before it is on
    it again; two in a row end the flight (the ball was still in the hand). With fewer than
    ``min_points`` observations: 0.
    """
    t = np.asarray(times, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    n = t.shape[0]
    start = n - min_points
    if start <= 0:
        return 0
    i = start - 1
    while i >= 0:
        f = fit_ballistic(t[start:], p[start:], gravity, tolerance, np.inf, min_points)
        if np.linalg.norm(f.position(t[i]) - p[i]) <= tolerance:
            start = i
        elif i == 0 or np.linalg.norm(f.position(t[i - 1]) - p[i - 1]) > tolerance:
            break
        else:  # one stray observation: continue before it, leave it out
            start, i = i - 1, i - 1
            p = np.delete(p, i + 1, axis=0)
            t = np.delete(t, i + 1)
        i -= 1
    return start


def plane_crossing(
    fit: BallisticFit, height: float = 1.0, descending: bool = True
) -> tuple[float, float, float] | None:
    """Where and when the fitted path crosses the plane ``z = height``.

    Parameters
    ----------
    fit : BallisticFit
    height : float
        Plane height [m] (1.0 m in the paper's text; Fig. 9's caption says 0.5 m).
    descending : bool
        The crossing on the way down (``z' < 0``), else the one on the way up.

    Returns
    -------
    (x, y, t) or None
        ``None`` if the path never crosses the plane in that direction.
    """
    a = 0.5 * float(fit.gravity[2])
    b = float(fit.v0[2])
    c = float(fit.p0[2]) - height
    if a == 0.0:
        if b == 0.0 or (b < 0) != descending:
            return None
        taus = [-c / b]
    else:
        disc = b * b - 4 * a * c
        if disc < 0:
            return None
        sq = np.sqrt(disc)
        # numerically stable roots
        q = -0.5 * (b + np.copysign(sq, b))
        roots = [q / a, c / q] if q != 0 else [0.0]
        taus = [r for r in roots if ((b + 2 * a * r) < 0) == descending and (b + 2 * a * r) != 0]
        if not taus:
            return None
    tau = float(taus[0])
    pos = fit.p0 + fit.v0 * tau + 0.5 * fit.gravity * tau**2
    return float(pos[0]), float(pos[1]), fit.t0 + tau


# -- the tracker ----------------------------------------------------------------------------
class BallTracker:
    """Accumulates a throw from stereo pairs and reports its plane crossing.

    Parameters
    ----------
    P_left, P_right : array_like, optional
        3x4 projection matrices (ROS ``CameraInfo.p`` of a rectified pair). May be set
        later with :meth:`set_calibration` (e.g. when the first CameraInfo arrives).
    T_world_left : array_like, optional
        4x4 pose of the left optical frame in the world (default: identity, i.e. points
        are reported in the left optical frame).
    hsv_low, hsv_high, min_area, encoding
        Detection parameters (:func:`detect_ball`).
    plane_height : float
        Default height of the crossing plane [m], 1.0.
    min_points : int
        Fewest triangulated points for a fit.
    outlier_threshold, outlier_sigma
        Outlier rejection of the fit (:func:`fit_ballistic`).
    max_epipolar_error : float
        [px] largest ``|v_left - v_right|`` accepted as the same ball (rectified pair).
    points_below : int
        After this many observations below the plane on the way down the throw is
        complete: later points (bounces, the basket) are not stored.
    refine : bool
        Gauss-Newton refinement of the triangulation.
    gravity : sequence of 3 floats
        Gravity in the world frame.
    flight_tolerance : float
        [m] An observation this far off the path fitted to the later ones is not part of
        the free flight (the ball was still in the hand, :func:`ballistic_start`).
    """

    def __init__(
        self,
        P_left: ArrayLike | None = None,
        P_right: ArrayLike | None = None,
        T_world_left: ArrayLike | None = None,
        *,
        hsv_low: Sequence[float] = DEFAULT_HSV_LOW,
        hsv_high: Sequence[float] = DEFAULT_HSV_HIGH,
        min_area: int = 20,
        encoding: str = "rgb8",
        plane_height: float = 1.0,
        min_points: int = 6,
        outlier_threshold: float = 0.03,
        outlier_sigma: float = 4.0,
        max_epipolar_error: float = 2.0,
        points_below: int = 3,
        refine: bool = True,
        gravity: Sequence[float] = (0.0, 0.0, -9.81),
        flight_tolerance: float = 0.03,
    ) -> None:
        self.hsv_low = tuple(float(x) for x in _check_hsv(hsv_low, "hsv_low"))
        self.hsv_high = tuple(float(x) for x in _check_hsv(hsv_high, "hsv_high"))
        if encoding not in _ENCODINGS:
            raise ValueError(f"encoding: expected one of {list(_ENCODINGS)}, got {encoding!r}")
        if int(min_area) < 1:
            raise ValueError(f"min_area: expected an integer >= 1, got {min_area!r}")
        if int(min_points) < 3:
            raise ValueError(f"min_points: expected an integer >= 3, got {min_points!r}")
        self.min_area = int(min_area)
        self.encoding = encoding
        self.plane_height = float(plane_height)
        self.min_points = int(min_points)
        self.outlier_threshold = float(outlier_threshold)
        self.outlier_sigma = float(outlier_sigma)
        self.max_epipolar_error = float(max_epipolar_error)
        self.points_below = int(points_below)
        self.refine = bool(refine)
        self.gravity = tuple(float(x) for x in gravity)
        if not (math.isfinite(flight_tolerance) and flight_tolerance > 0):
            raise ValueError(
                f"flight_tolerance: expected a distance > 0 [m], got {flight_tolerance!r}"
            )
        self.flight_tolerance = float(flight_tolerance)
        self.P_left: FloatArray | None = None
        self.P_right: FloatArray | None = None
        self.T_world_left: FloatArray = np.eye(4)
        if P_left is not None or P_right is not None:
            if P_left is None or P_right is None:
                raise ValueError("P_left, P_right: expected both or neither, got one")
            self.set_calibration(P_left, P_right, T_world_left)
        self.reset()

    @classmethod
    def from_params(cls, params: dict[str, Any], **kwargs: Any) -> BallTracker:
        """Build from a flat parameter dict (``tracker_node.yaml``); unknown keys ignored."""
        names = {
            "hsv_low", "hsv_high", "min_area", "encoding", "plane_height", "min_points",
            "outlier_threshold", "outlier_sigma", "max_epipolar_error", "points_below",
            "refine", "gravity", "flight_tolerance",
        }  # fmt: skip
        return cls(**kwargs, **{k: v for k, v in params.items() if k in names})

    def set_calibration(
        self, P_left: ArrayLike, P_right: ArrayLike, T_world_left: ArrayLike | None = None
    ) -> None:
        """Set the projection matrices and (optionally) the left camera's world pose."""
        self.P_left = _check_P(P_left, "P_left")
        self.P_right = _check_P(P_right, "P_right")
        if T_world_left is not None:
            T = np.asarray(T_world_left, dtype=np.float64)
            to_world(np.zeros(3), T)  # validates
            self.T_world_left = T

    def reset(self) -> None:
        """Forget the current throw (call before the next one)."""
        self.times: list[float] = []
        self.points: list[FloatArray] = []
        self._n_below = 0
        self._max_z = -np.inf

    @property
    def complete(self) -> bool:
        """True once ``points_below`` observations below the plane followed the apex."""
        return self._n_below >= self.points_below

    def observe(self, t: float, uv_left: ArrayLike, uv_right: ArrayLike) -> FloatArray | None:
        """Add one correspondence (pixels); returns the world point or ``None`` if rejected."""
        if self.P_left is None or self.P_right is None:
            raise RuntimeError("BallTracker: no calibration yet (set_calibration)")
        ul = np.asarray(uv_left, dtype=np.float64)
        ur = np.asarray(uv_right, dtype=np.float64)
        if abs(ul[1] - ur[1]) > self.max_epipolar_error:
            return None
        X = triangulate(self.P_left, self.P_right, ul, ur, refine=self.refine)
        if not X[2] > 0:  # behind the camera
            return None
        xyz = to_world(X, self.T_world_left)
        if self.complete:
            return xyz
        if self.times and t <= self.times[-1]:
            raise ValueError(f"t: expected increasing times after {self.times[-1]}, got {t}")
        self.times.append(float(t))
        self.points.append(xyz)
        z = float(xyz[2])
        if z > self.plane_height:
            self._max_z = max(self._max_z, z)
        elif self._max_z > self.plane_height:
            self._n_below += 1
        return xyz

    def add(self, t: float, left: NDArray[np.uint8], right: NDArray[np.uint8]) -> FloatArray | None:
        """Detect the ball in a stereo pair taken at ``t`` [s]; the world point or ``None``.

        Raises
        ------
        ValueError
            Images of the wrong dtype/shape (or of different sizes), or a time that does
            not increase.
        """
        _check_image(left, self.encoding, "left")
        _check_image(right, self.encoding, "right")
        if left.shape != right.shape:
            raise ValueError(f"right: expected the size of left {left.shape}, got {right.shape}")
        kw: dict[str, Any] = dict(
            hsv_low=self.hsv_low, hsv_high=self.hsv_high, min_area=self.min_area,
            encoding=self.encoding,
        )  # fmt: skip
        ul = detect_ball(left, **kw)
        if ul is None:
            return None
        ur = detect_ball(right, **kw)
        if ur is None:
            return None
        return self.observe(t, ul, ur)

    def fit(self) -> BallisticFit | None:
        """Ballistic fit of the current throw's free flight (:func:`ballistic_start`: the
        ball carried by the hand before the release is not on the path), ``None`` with
        fewer than ``min_points`` points."""
        if len(self.times) < self.min_points:
            return None
        t, p = np.asarray(self.times), np.array(self.points)
        s = ballistic_start(t, p, self.gravity, self.flight_tolerance, self.min_points)
        return fit_ballistic(
            t[s:], p[s:], self.gravity, self.outlier_threshold, self.outlier_sigma,
            self.min_points,
        )  # fmt: skip

    def crossing(
        self, height: float | None = None, extrapolate: bool = False
    ) -> tuple[float, float, float] | None:
        """``(x, y, t)`` where the current throw crosses ``z = height`` on the way down.

        Returned once the ball has been seen above the plane and then at or below it
        (descended through it); with ``extrapolate`` also earlier, from the fit, as soon
        as there are ``min_points`` points and the fitted path comes down through the
        plane (a prediction). ``None`` otherwise.
        """
        h = self.plane_height if height is None else float(height)
        if not self.times:
            return None
        z = np.array([p[2] for p in self.points])
        above = np.flatnonzero(z > h)
        descended = above.size > 0 and bool(np.any(z[above[0] :] <= h))
        if not (descended or extrapolate):
            return None
        f = self.fit()
        if f is None:
            return None
        return plane_crossing(f, h, descending=True)
