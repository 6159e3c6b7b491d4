"""Virtual cart-pole of the real-virtual hybrid swing-up task (Sugimoto et al. 2016).

The robot waves a PS Move controller; its *pitch* angular velocity is turned into the force
on a simulated cart (:func:`force_from_gyro`). This module is the ROS-free core: the
dynamics (batched over ``B`` carts), the reward of eq. 9 and the success criterion.

Model
-----
A cart of mass ``M`` on a horizontal track carries a **uniform rod** (not a point mass) of
mass ``m`` and length ``L`` on a frictional hinge. With ``l = L/2`` (pivot to centre of
mass) and ``J = m L^2 / 3`` (the rod's inertia about the pivot), the pole's centre of mass
is at ``(eta + l sin psi, l cos psi)``: ``psi = 0`` upright, ``psi = +-pi`` hanging,
``psi > 0`` leaning towards ``+eta``. Lagrange's equations with viscous friction are::

    (M + m) eta_dd + m l cos(psi) psi_dd = F + m l sin(psi) psi_d^2 - b_c eta_d
    m l cos(psi) eta_dd + J psi_dd       = m g l sin(psi) - b_p psi_d

solved per cart by Cramer's rule, in plain Python floats cart by cart (for the small
batches used here that is several times faster than NumPy on ``(B,)`` arrays, and a batch is
bit-identical to a loop of single carts by construction). Integration: one classical RK4
step per 2 ms control period with the force held constant over the period (zero-order
hold); the step error is ~(omega dt)^5 ~ 1e-12 relative, far below anything the reward
can see.

Track ends
----------
The track is ``[-track_half_length, +track_half_length]`` with a **hard, perfectly
inelastic stop** at each end: after an RK4 step that leaves the track (moving outwards),
the cart is put back on the end and its velocity is set to zero by an impulse. An impulse
on the cart coordinate conserves the pole's generalized momentum
``p_psi = m l cos(psi) eta_d + J psi_d``, so the pole receives
``psi_d += m l cos(psi) eta_d / J`` (it keeps swinging as a real pole on a cart hitting a
buffer would). A cart pushed against the stop stays there (the same projection every
step). No stiff spring is used, so the RK4 step stays accurate.

Energy
------
:meth:`CartPole.energy` is ``T + V`` with ``V = m g l cos(psi)``: ``-m g l`` hanging at rest,
``+m g l`` upright at rest.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = [
    "CartPole",
    "CartPoleParams",
    "force_from_gyro",
    "pole_reward",
    "step_arrays",
    "success",
    "wrap_angle",
]


@dataclass(frozen=True)
class CartPoleParams:
    """Physical and interface constants of the virtual cart-pole (SI units).

    Attributes
    ----------
    cart_mass : float
        ``M`` [kg]. 1.0 kg: the classic benchmark value.
    pole_mass : float
        ``m`` [kg] of the uniform rod. 0.1 kg: the classic benchmark value.
    pole_length : float
        ``L`` [m], full length of the uniform rod (centre of mass at ``L/2``). 1.0 m gives a
        small-angle period of ``2 pi sqrt(2L/(3g)) = 1.64 s`` and a peak angular velocity
        of ``sqrt(6 g / L) = 7.7 rad/s`` when the rod swings through the bottom with just
        enough energy to reach the top: of the order of the +-2 pi rad/s basis centres of
        the paper's policy.
    gravity : float
        ``g`` [m/s^2].
    cart_friction : float
        ``b_c`` [N s/m], viscous friction of the cart on the track. 0.1: the cart loses
        ~10 %/s of its speed when unforced (time constant ``(M+m)/b_c = 11 s``).
    pole_friction : float
        ``b_p`` [N m s/rad], viscous friction of the hinge. 0.002: a hanging pole loses
        ~half its swing amplitude in ~20 s (``2 J / b_p = 33 s`` energy time constant).
    track_half_length : float
        [m]. The track is ``[-6, 6]`` m, the span of the cart position in the paper's
        Fig. 7; hard inelastic stops at both ends (module docstring).
    dt : float
        [s] control period (2 ms, 500 Hz, docs/CONVENTIONS.md); one RK4 step per period.
    force_limit : float
        [N] saturation of the cart force. 20 N accelerates the cart at up to
        ``20 / 1.1 = 18 m/s^2 = 1.85 g``. A swing-up needs the pole energy ``2 m g l``
        within ~1.5 s of the 2 s trial: with 20 N a push-pull of the cart does it in one
        swing (the controller of tests/test_cartpole.py is within 0.3 rad of upright from
        1.1 s on, the cart staying within 2.7 m of the centre); with 10 N (``a < g``) it
        takes several pumping swings and does not fit into a 2 s trial.
    gyro_gain : float
        [N s/rad] ``F = gyro_gain * omega_pitch``. 4.0: the force saturates at 5 rad/s of
        pitch rate. With 2.0 (saturation at 10 rad/s) the robot's arm cannot deliver the
        swing-up: the force integrates the arm's rotation, which the joint ranges bound, and
        the resolved-rate controller of tests/test_cartpole_feasibility.py falls short
        (worst |psi| 1.4 rad over the last 0.5 s); with 3.0 or 4.0 it is up at 1.14 s.
    gyro_axis : int
        Index (0, 1, 2 = x, y, z of the PS Move IMU frame) of the gyro component that is
        the pitch rate. 1: the PS Move's pitch axis is its y axis (across the controller).
    """

    cart_mass: float = 1.0
    pole_mass: float = 0.1
    pole_length: float = 1.0
    gravity: float = 9.81
    cart_friction: float = 0.1
    pole_friction: float = 0.002
    track_half_length: float = 6.0
    dt: float = 0.002
    force_limit: float = 20.0
    gyro_gain: float = 4.0
    gyro_axis: int = 1

    def __post_init__(self) -> None:
        for name in ("cart_mass", "pole_mass", "pole_length", "gravity", "dt"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a finite positive number, got {value!r}")
        for name in ("cart_friction", "pole_friction", "force_limit", "gyro_gain"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
        if not (self.track_half_length > 0):  # +inf allowed: no track ends
            raise ValueError(
                f"track_half_length: expected a positive number, got {self.track_half_length!r}"
            )
        if self.gyro_axis not in (0, 1, 2):
            raise ValueError(f"gyro_axis: expected 0, 1 or 2, got {self.gyro_axis!r}")

    @property
    def half_length(self) -> float:
        """Pivot to centre of mass ``l = L/2`` [m]."""
        return 0.5 * self.pole_length

    @property
    def pole_inertia(self) -> float:
        """Rod inertia about the pivot ``J = m L^2 / 3`` [kg m^2]."""
        return self.pole_mass * self.pole_length**2 / 3.0

    def small_angle_period(self) -> float:
        """Period [s] of small swings about hanging, cart free, no friction.

        With a free cart the horizontal momentum is conserved; linearising about
        ``psi = pi`` gives ``omega^2 = m g l (M + m) / (J (M + m) - (m l)^2)``.
        """
        M, m, g = self.cart_mass, self.pole_mass, self.gravity
        l, J = self.half_length, self.pole_inertia
        omega2 = m * g * l * (M + m) / (J * (M + m) - (m * l) ** 2)
        return float(2.0 * np.pi / np.sqrt(omega2))

    @classmethod
    def from_dict(cls, params: dict[str, Any]) -> CartPoleParams:
        """Build from a flat dict (e.g. ``ros__parameters``); unknown keys are ignored."""
        names = set(cls.__dataclass_fields__)
        kwargs = {k: v for k, v in params.items() if k in names}
        if "gyro_axis" in kwargs:
            kwargs["gyro_axis"] = int(kwargs["gyro_axis"])
        for k in names - {"gyro_axis"}:
            if k in kwargs:
                kwargs[k] = float(kwargs[k])
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """Flat dict with the same keys as ``config/bridge_node.yaml``."""
        return asdict(self)


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles to ``(-pi, pi]`` (elementwise; ``-pi`` maps to ``+pi``)."""
    a = np.asarray(angle, dtype=np.float64)
    out = (a > np.pi) | (a <= -np.pi)
    if not np.any(out):
        return a.copy()  # in range: returned unchanged (bit for bit)
    w = np.where(out, np.pi - np.mod(np.pi - a, 2.0 * np.pi), a)
    return np.asarray(w, dtype=np.float64)


def force_from_gyro(omega_pitch: ArrayLike, gain: float = 4.0, limit: float = 20.0) -> FloatArray:
    """Cart force from the PS Move pitch angular velocity: ``clip(gain * omega, -limit, limit)``.

    Parameters
    ----------
    omega_pitch : array_like
        Pitch angular velocity [rad/s], any shape.
    gain : float
        [N s/rad], default 4.0 (saturation at 5 rad/s; see :class:`CartPoleParams`).
    limit : float
        [N] saturation, default 20.0.

    Returns
    -------
    ndarray
        Force [N], same shape as ``omega_pitch``.

    Raises
    ------
    ValueError
        If ``omega_pitch`` is not finite, or ``gain``/``limit`` are negative or not finite.
    """
    w = np.asarray(omega_pitch, dtype=np.float64)
    if not np.all(np.isfinite(w)):
        raise ValueError(f"omega_pitch: expected finite angular velocities, got {w!r}")
    if not (np.isfinite(gain) and gain >= 0):
        raise ValueError(f"gain: expected a finite number >= 0, got {gain!r}")
    if not (np.isfinite(limit) and limit >= 0):
        raise ValueError(f"limit: expected a finite number >= 0, got {limit!r}")
    return np.asarray(np.clip(gain * w, -limit, limit), dtype=np.float64)


def pole_reward(psi: ArrayLike, alpha: float = 0.5) -> FloatArray:
    """State reward of eq. 9: ``q = exp(-alpha psi^2)`` (``psi`` is wrapped first).

    Parameters
    ----------
    psi : array_like
        Pole angle [rad], 0 upright.
    alpha : float
        Width, 0.5 in the paper.

    Returns
    -------
    ndarray
        ``q`` in ``(0, 1]``, same shape as ``psi``; ``exp(-alpha pi^2) = 0.0072`` hanging.
    """
    p = wrap_angle(psi)
    return np.asarray(np.exp(-alpha * p * p), dtype=np.float64)


def success(
    psi_history: ArrayLike,
    dt: float = 0.002,
    window: float = 0.5,
    tolerance: float = 0.3,
) -> tuple[BoolArray, FloatArray]:
    """Success of a trial: the pole within ``tolerance`` of upright over the last ``window``.

    Parameters
    ----------
    psi_history : array_like
        Pole angles ``(T,)`` or ``(T, B)`` (time first), one sample per control period.
    dt : float
        Sampling period [s].
    window : float
        Length [s] of the final window, 0.5 s.
    tolerance : float
        [rad], 0.3.

    Returns
    -------
    ok : ndarray of bool
        ``()`` or ``(B,)``: every sample of the window has ``|wrap(psi)| <= tolerance``.
    worst : ndarray of float
        ``()`` or ``(B,)``: the largest ``|wrap(psi)|`` in the window (the component behind
        ``ok``).

    Raises
    ------
    ValueError
        If the history is shorter than the window or not 1-D/2-D.
    """
    h = np.asarray(psi_history, dtype=np.float64)
    if h.ndim not in (1, 2):
        raise ValueError(f"psi_history: expected shape (T,) or (T, B), got {h.shape}")
    n = round(window / dt)
    if n < 1 or h.shape[0] < n:
        raise ValueError(
            f"psi_history: expected at least {n} samples ({window} s at dt={dt}), got {h.shape[0]}"
        )
    worst = np.max(np.abs(wrap_angle(h[-n:])), axis=0)
    return np.asarray(worst <= tolerance), np.asarray(worst, dtype=np.float64)


class CartPole:
    """``B`` independent virtual cart-poles stepped at the control rate.

    State ``(B, 4)`` = ``[eta, eta_dot, psi, psi_dot]`` (m, m/s, rad, rad/s); ``psi`` is kept
    wrapped to ``(-pi, pi]``. All arithmetic is elementwise on contiguous ``(B,)`` arrays, so
    cart ``i`` of a batch is bit-identical to a single cart run alone.

    Parameters
    ----------
    params : CartPoleParams, optional
        Constants; default :class:`CartPoleParams()`.
    batch : int
        Number of carts ``B`` (>= 1).
    **overrides
        Keyword overrides of ``params`` fields (same names as ``config/bridge_node.yaml``),
        e.g. ``CartPole(batch=4, pole_friction=0.0)``.
    """

    def __init__(self, params: CartPoleParams | None = None, batch: int = 1, **overrides: Any):
        base = params if params is not None else CartPoleParams()
        if overrides:
            merged = base.to_dict()
            unknown = set(overrides) - set(merged)
            if unknown:
                raise ValueError(
                    f"overrides: expected names of CartPoleParams fields, got {sorted(unknown)}"
                )
            merged.update(overrides)
            base = CartPoleParams.from_dict(merged)
        self.params = base
        m, l = base.pole_mass, base.half_length
        self._consts = (
            m * l,
            m * base.gravity * l,
            base.pole_inertia,
            base.cart_mass + m,
            base.cart_friction,
            base.pole_friction,
        )
        self.state: FloatArray = np.zeros((0, 4))
        self.at_stop: BoolArray = np.zeros(0, dtype=bool)
        self.reset(batch)

    @property
    def batch(self) -> int:
        """Number of carts ``B``."""
        return int(self.state.shape[0])

    def reset(self, batch: int | None = None, state: ArrayLike | None = None) -> FloatArray:
        """Reset to hanging at rest in the track centre (or to ``state``).

        Parameters
        ----------
        batch : int, optional
            New batch size; default: keep the current one.
        state : array_like, optional
            ``(B, 4)`` initial states (``psi`` is wrapped). Overrides ``batch``.

        Returns
        -------
        ndarray
            A copy of the new state ``(B, 4)``.
        """
        if state is not None:
            s = np.array(state, dtype=np.float64)
            if s.ndim != 2 or s.shape[1] != 4 or s.shape[0] < 1:
                raise ValueError(f"state: expected shape (B, 4) with B >= 1, got {s.shape}")
            if not np.all(np.isfinite(s)):
                raise ValueError("state: expected finite values, got NaN or inf")
            s[:, 2] = wrap_angle(s[:, 2])
            self.state = np.ascontiguousarray(s)
        else:
            b = self.batch if batch is None else batch
            if not isinstance(b, int | np.integer) or b < 1:
                raise ValueError(f"batch: expected an integer >= 1, got {b!r}")
            self.state = np.zeros((int(b), 4))
            self.state[:, 2] = np.pi
        self.at_stop = np.zeros(self.batch, dtype=bool)
        return self.state.copy()

    # -- dynamics ----------------------------------------------------------------------
    def _check_force(self, force: ArrayLike) -> FloatArray:
        f = np.asarray(force, dtype=np.float64)
        if f.shape != (self.batch,):
            raise ValueError(f"force: expected shape ({self.batch},), got {f.shape}")
        if not np.all(np.isfinite(f)):
            raise ValueError(f"force: expected finite values, got {f.tolist()}")
        return np.ascontiguousarray(f)

    def step(self, force: ArrayLike) -> FloatArray:
        """Advance every cart by one control period ``dt`` under ``force`` (held constant).

        ``force`` is clipped to ``+-force_limit`` (the actuator limit) before use. One
        classical RK4 step, then the track stops (module docstring).

        Parameters
        ----------
        force : array_like
            ``(B,)`` cart forces [N].

        Returns
        -------
        ndarray
            A copy of the new state ``(B, 4)``.

        Raises
        ------
        ValueError
            ``force`` with the wrong shape or NaN/inf values (the state is left unchanged).
        """
        p = self.params
        forces = self._check_force(force).tolist()
        lim_f = p.force_limit
        h = p.dt
        hh = 0.5 * h
        sixth = h / 6.0
        lim = p.track_half_length
        ml, mgl, J, a11, bc, bp = self._consts
        sin, cos = math.sin, math.cos
        two_pi = 2.0 * math.pi
        rows = self.state.tolist()
        at_stop = []
        for row, f in zip(rows, forces, strict=True):
            f = min(max(f, -lim_f), lim_f)
            x0, v0, q0, w0 = row
            # four evaluations of the equations of motion (Cramer's rule), classical RK4
            s, c = sin(q0), ml * cos(q0)
            r1, r2 = f + ml * s * w0 * w0 - bc * v0, mgl * s - bp * w0
            d = 1.0 / (a11 * J - c * c)
            a1, b1 = (J * r1 - c * r2) * d, (a11 * r2 - c * r1) * d
            v1, w1, q1 = v0 + hh * a1, w0 + hh * b1, q0 + hh * w0
            s, c = sin(q1), ml * cos(q1)
            r1, r2 = f + ml * s * w1 * w1 - bc * v1, mgl * s - bp * w1
            d = 1.0 / (a11 * J - c * c)
            a2, b2 = (J * r1 - c * r2) * d, (a11 * r2 - c * r1) * d
            v2, w2, q2 = v0 + hh * a2, w0 + hh * b2, q0 + hh * w1
            s, c = sin(q2), ml * cos(q2)
            r1, r2 = f + ml * s * w2 * w2 - bc * v2, mgl * s - bp * w2
            d = 1.0 / (a11 * J - c * c)
            a3, b3 = (J * r1 - c * r2) * d, (a11 * r2 - c * r1) * d
            v3, w3, q3 = v0 + h * a3, w0 + h * b3, q0 + h * w2
            s, c = sin(q3), ml * cos(q3)
            r1, r2 = f + ml * s * w3 * w3 - bc * v3, mgl * s - bp * w3
            d = 1.0 / (a11 * J - c * c)
            a4, b4 = (J * r1 - c * r2) * d, (a11 * r2 - c * r1) * d
            x = x0 + sixth * (v0 + 2.0 * (v1 + v2) + v3)
            v = v0 + sixth * (a1 + 2.0 * (a2 + a3) + a4)
            q = q0 + sixth * (w0 + 2.0 * (w1 + w2) + w3)
            w = w0 + sixth * (b1 + 2.0 * (b2 + b3) + b4)
            # hard inelastic stops: project back, kill the outward velocity with an impulse
            # that conserves the pole's generalized momentum
            over = abs(x) >= lim
            if over:
                if x * v > 0.0:
                    w = w + ml * cos(q) * v / J
                    v = 0.0
                x = math.copysign(lim, x)
            at_stop.append(over)
            row[0], row[1], row[2], row[3] = x, v, math.pi - (math.pi - q) % two_pi, w
        new = np.array(rows, dtype=np.float64).reshape(-1, 4)
        self.at_stop = np.array(at_stop, dtype=bool)
        self.state = new
        return new.copy()

    # -- read-outs ----------------------------------------------------------------------
    def energy(self) -> FloatArray:
        """Total mechanical energy ``T + V`` [J] per cart, ``(B,)``; ``V = m g l cos(psi)``."""
        p = self.params
        M, m, g = p.cart_mass, p.pole_mass, p.gravity
        l, J = p.half_length, p.pole_inertia
        v = np.ascontiguousarray(self.state[:, 1])
        q = np.ascontiguousarray(self.state[:, 2])
        w = np.ascontiguousarray(self.state[:, 3])
        kin = 0.5 * (M + m) * v * v + m * l * np.cos(q) * v * w + 0.5 * J * w * w
        return np.asarray(kin + m * g * l * np.cos(q), dtype=np.float64)

    def observation(self) -> FloatArray:
        """Feedback state of the policy ``z = (psi, psi_dot, eta_dot)``, shape ``(B, 3)``."""
        return np.ascontiguousarray(self.state[:, [2, 3, 1]])

    def reward(self, alpha: float = 0.5) -> FloatArray:
        """Eq. 9 for the current state, ``(B,)``."""
        return pole_reward(self.state[:, 2], alpha)


def step_arrays(params: CartPoleParams, state: FloatArray, force: FloatArray) -> FloatArray:
    """:meth:`CartPole.step` on NumPy arrays: ``state`` (B, 4) and ``force`` (B,) to the
    state one control period later (the same equations, RK4 step and track stops).

    For the many virtual cart-poles of a learned model's rollouts (``rpgpe_learner.learning.
    model``), where a whole batch in one array beats a loop over carts; it agrees with
    :meth:`CartPole.step` to rounding (``tests/test_model.py``), not bit for bit, and it
    does not check its input (the caller's arrays are its own).
    """
    p = params
    m, l = p.pole_mass, p.half_length
    ml, mgl, J = m * l, m * p.gravity * l, p.pole_inertia
    a11, bc, bp = p.cart_mass + m, p.cart_friction, p.pole_friction
    f = np.clip(force, -p.force_limit, p.force_limit)
    h = p.dt

    def acc(v: FloatArray, q: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray]:
        s, c = np.sin(q), ml * np.cos(q)
        r1, r2 = f + ml * s * w * w - bc * v, mgl * s - bp * w
        d = 1.0 / (a11 * J - c * c)
        return (J * r1 - c * r2) * d, (a11 * r2 - c * r1) * d

    x0, v0, q0, w0 = state[:, 0], state[:, 1], state[:, 2], state[:, 3]
    a1, b1 = acc(v0, q0, w0)
    v1, w1, q1 = v0 + 0.5 * h * a1, w0 + 0.5 * h * b1, q0 + 0.5 * h * w0
    a2, b2 = acc(v1, q1, w1)
    v2, w2, q2 = v0 + 0.5 * h * a2, w0 + 0.5 * h * b2, q0 + 0.5 * h * w1
    a3, b3 = acc(v2, q2, w2)
    v3, w3, q3 = v0 + h * a3, w0 + h * b3, q0 + h * w2
    a4, b4 = acc(v3, q3, w3)
    x = x0 + h / 6.0 * (v0 + 2.0 * (v1 + v2) + v3)
    v = v0 + h / 6.0 * (a1 + 2.0 * (a2 + a3) + a4)
    q = q0 + h / 6.0 * (w0 + 2.0 * (w1 + w2) + w3)
    w = w0 + h / 6.0 * (b1 + 2.0 * (b2 + b3) + b4)
    lim = p.track_half_length
    over = np.abs(x) >= lim
    outwards = over & (x * v > 0.0)
    w = np.where(outwards, w + ml * np.cos(q) * v / J, w)
    v = np.where(outwards, 0.0, v)
    x = np.where(over, np.copysign(lim, x), x)
    return np.stack([x, v, np.pi - np.mod(np.pi - q, 2.0 * np.pi), w], axis=1)
