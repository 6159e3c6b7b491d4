"""Deterministic policies linear in their parameters (Sugimoto et al. 2016, eq. 2, 3, 8, Table 2).

Both policies are batched over ``B`` parameter vectors (one per trial) and evaluate each row
with elementwise products and reductions along the last axis only, so a batch gives results
bit-identical (``np.array_equal``) to a loop over single rows.

Parameter layouts (flattened, row-major)::

    FeedbackPolicy     params[b] = W~_fb  of shape (J, M, dz + 1)   dim = J M (dz + 1)
                       W~_fb[j, m] = [a_jm (dz values), b_jm]
    FeedforwardPolicy  params[b] = W_ff   of shape (J, M)           dim = J M
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["FeedbackPolicy", "FeedforwardPolicy", "normalised_gaussian_basis"]


_MAX_SQ_DIST = 1e300
_MAX_SCALED = 1e150  # |z - c| / width beyond which the squared distance would overflow


def normalised_gaussian_basis(sq_dist: NDArray) -> NDArray:
    """``phi_m = g_m / sum_m' g_m'`` with ``g_m = exp(-sq_dist_m / 2)`` (Table 2).

    The maximum exponent is subtracted before ``exp``, so ``phi`` stays finite and sums to
    one however far the input is from every centre (distances beyond ``1e300`` saturate).

    Parameters
    ----------
    sq_dist : array (B, M)
        Squared Mahalanobis distances ``(z - c_m)^T Sigma_m^-1 (z - c_m)``.
    """
    # ufunc reductions directly (the same as np.max/np.sum, without their Python overhead,
    # which dominates at the sizes of a control step)
    expo = -0.5 * np.minimum(sq_dist, _MAX_SQ_DIST)
    expo = expo - np.maximum.reduce(expo, axis=-1, keepdims=True)
    g = np.exp(expo)
    return g / np.add.reduce(g, axis=-1, keepdims=True)


def _batch_params(name: str, params: ArrayLike, dim: int) -> NDArray:
    p = np.asarray(params, dtype=float)
    if p.ndim != 2 or p.shape[1] != dim:
        raise ValueError(f"{name}: expected shape (B, {dim}), got {p.shape}")
    return p


def _linear_outputs(params: NDArray, features: NDArray, n_outputs: int) -> NDArray:
    """``u[b, j] = sum_k params[b, j, k] features[b, k]``, per row (no BLAS over the batch)."""
    B, F = features.shape
    w = params.reshape(B, n_outputs, F)
    return np.add.reduce(w * features[:, None, :], axis=-1)


class FeedbackPolicy:
    """Locally linear feedback policy ``u = W_fb phi_fb(z)``, ``W_fb = W~_fb Z~`` (eq. 2, 8).

    ``u_j(z) = sum_m phi_m(z) (a_jm . (z - c_m) + b_jm)`` with normalised Gaussian basis
    functions ``phi_m`` (Table 2, 1) of diagonal covariance ``Sigma = diag(widths^2)``.

    Parameters
    ----------
    centers : array_like (M, dz)
        ``c_m``.
    widths : array_like (dz,)
        Standard deviations of the diagonal ``Sigma`` (the same for every basis function).
    n_outputs : int
        ``J``, e.g. the number of controlled joints.
    periodic : sequence of bool (dz,), optional
        Dimensions that are angles: their difference ``z_d - c_md`` is wrapped to
        ``[-pi, pi)`` both in the basis functions and in the local linear term.  The basis
        functions are then continuous across the ``+-pi`` wrap of the angle; the local linear
        term of centre ``m`` still jumps by ``2 pi a_jm`` at its antipode ``c_m + pi``, where
        ``phi_m`` is small (for the cart-pole grid ``phi_m < 1e-3`` there).  Without wrapping
        the basis itself would jump at ``psi = +-pi``, the hanging start of the swing-up.
    """

    def __init__(
        self,
        centers: ArrayLike,
        widths: ArrayLike,
        n_outputs: int,
        *,
        periodic: Sequence[bool] | None = None,
    ) -> None:
        c = np.array(centers, dtype=float)
        if c.ndim != 2 or c.shape[0] < 1 or c.shape[1] < 1 or not np.all(np.isfinite(c)):
            raise ValueError(f"centers: expected a finite (M, dz) array, got shape {c.shape}")
        w = np.array(widths, dtype=float)
        if w.shape != (c.shape[1],) or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ValueError(
                f"widths: expected {c.shape[1]} finite values > 0, got {np.asarray(widths)!r}"
            )
        if isinstance(n_outputs, bool) or not isinstance(n_outputs, int) or n_outputs < 1:
            raise ValueError(f"n_outputs: expected an integer >= 1, got {n_outputs!r}")
        if periodic is None:
            per = np.zeros(c.shape[1], dtype=bool)
        else:
            per = np.array(periodic, dtype=bool)
            if per.shape != (c.shape[1],):
                raise ValueError(
                    f"periodic: expected {c.shape[1]} booleans, got {np.asarray(periodic)!r}"
                )
        self.centers = c
        self.widths = w
        self.n_outputs = n_outputs
        self.periodic = per
        self._periodic_idx = [int(k) for k in np.flatnonzero(per)]

    @classmethod
    def cartpole(cls, n_outputs: int = 5) -> FeedbackPolicy:
        """The paper's cart-pole policy: ``z = [psi, psidot, etadot]``, 4 x 3 x 1 centres.

        ``psi in {0, pi/4, pi/2, 3pi/4}``, ``psidot in {-2pi, 0, 2pi}``, ``etadot in {0}``
        (M = 12).  Widths are the grid spacings, ``pi/4`` rad and ``2 pi`` rad/s; the single
        ``etadot`` centre gets 1 m/s, which cancels in the normalisation (every centre has
        the same ``etadot``), so ``etadot`` only enters through the local linear terms.
        ``psi`` is periodic.  dim = 5 x 12 x 4 = 240 for the five joints.
        """
        psi = np.array([0.0, 0.25, 0.5, 0.75]) * math.pi
        psidot = np.array([-2.0, 0.0, 2.0]) * math.pi
        grid = np.array([[a, b, 0.0] for a in psi for b in psidot])
        return cls(
            grid,
            [math.pi / 4, 2.0 * math.pi, 1.0],
            n_outputs,
            periodic=[True, False, False],
        )

    @property
    def n_basis(self) -> int:
        """``M``."""
        return int(self.centers.shape[0])

    @property
    def state_dim(self) -> int:
        """``dz``."""
        return int(self.centers.shape[1])

    @property
    def n_features(self) -> int:
        """``M (dz + 1)``."""
        return self.n_basis * (self.state_dim + 1)

    @property
    def dim(self) -> int:
        """Number of parameters ``J M (dz + 1)``."""
        return self.n_outputs * self.n_features

    def _states(self, z: ArrayLike) -> NDArray:
        zz = np.asarray(z, dtype=float)
        if zz.ndim != 2 or zz.shape[1] != self.state_dim:
            raise ValueError(f"z: expected shape (B, {self.state_dim}), got {zz.shape}")
        if not np.all(np.isfinite(zz)):
            raise ValueError("z: expected finite values, got non-finite entries")
        return zz

    def basis(self, z: ArrayLike) -> NDArray:
        """``phi_m(z)`` (Table 2, 1), shape (B, M); rows sum to one."""
        return self._basis_and_offsets(self._states(z))[0]

    def _basis_and_offsets(self, z: NDArray) -> tuple[NDArray, NDArray]:
        d = z[:, None, :] - self.centers[None, :, :]  # (B, M, dz)
        for k in self._periodic_idx:  # wrap angle differences to [-pi, pi), in place
            dk = d[:, :, k]
            np.add(dk, math.pi, out=dk)
            np.mod(dk, 2.0 * math.pi, out=dk)
            np.subtract(dk, math.pi, out=dk)
        scaled = np.minimum(np.maximum(d / self.widths, -_MAX_SCALED), _MAX_SCALED)
        phi = normalised_gaussian_basis(np.add.reduce(scaled * scaled, axis=-1))
        return phi, d

    def features(self, z: ArrayLike) -> NDArray:
        """``phi_m(z) z~_m`` with ``z~_m = [(z - c_m)^T, 1]^T`` (eq. 8), shape (B, M (dz+1)).

        ``u_j = params_j . features`` for each output ``j``.
        """
        phi, d = self._basis_and_offsets(self._states(z))
        B, M, dz = d.shape
        out = np.empty((B, M, dz + 1))  # phi_m * [(z - c_m), 1]
        np.multiply(phi[:, :, None], d, out=out[:, :, :dz])
        out[:, :, dz] = phi
        return out.reshape(B, self.n_features)

    def bind(self, params: ArrayLike) -> Callable[[NDArray], NDArray]:
        """``u(z)`` for fixed parameters (B, dim): the per-step fast path of a trial.

        Validates ``params`` once; each call then evaluates exactly what ``self(params, z)``
        does (same operations, bit-identical results) for ``z`` of shape (B, dz).
        """
        p = _batch_params("params", params, self.dim)
        B = p.shape[0]
        w = np.ascontiguousarray(p).reshape(B, self.n_outputs, self.n_features)

        def evaluate(z: NDArray) -> NDArray:
            f = self.features(z)
            if f.shape[0] != B:
                raise ValueError(f"z: expected {B} rows to match params, got {f.shape[0]}")
            return np.add.reduce(w * f[:, None, :], axis=-1)

        return evaluate

    def __call__(self, params: ArrayLike, z: ArrayLike) -> NDArray:
        """Actions ``u`` (B, J) for parameters (B, dim) and feedback states ``z`` (B, dz)."""
        f = self.features(z)
        p = _batch_params("params", params, self.dim)
        if p.shape[0] != f.shape[0]:
            raise ValueError(
                f"params: expected {f.shape[0]} rows to match z, got {p.shape[0]} rows"
            )
        return _linear_outputs(p, f, self.n_outputs)


class FeedforwardPolicy:
    """Feedforward policy ``u(t) = W_ff phi_ff(t)`` (eq. 3, Table 2, 2).

    ``phi_m(t)`` are normalised Gaussians in time with centres ``c_m`` at regular intervals
    from 0 to ``duration`` (both ends included; one basis function sits at ``duration/2``).
    Table 2 prints ``exp[+(t - c)^2 / 2 sigma^2]``; the sign is a typo, we use ``exp[-...]``.

    Parameters
    ----------
    n_basis : int
        ``M``.
    duration : float
        Trial length ``T`` in seconds.
    n_outputs : int
        ``J``.
    width : float, optional
        ``sigma`` in seconds; default: the centre spacing ``duration / (M - 1)``
        (``duration`` for ``M = 1``).
    """

    def __init__(
        self, n_basis: int, duration: float, n_outputs: int, *, width: float | None = None
    ) -> None:
        if isinstance(n_basis, bool) or not isinstance(n_basis, int) or n_basis < 1:
            raise ValueError(f"n_basis: expected an integer >= 1, got {n_basis!r}")
        if not (isinstance(duration, int | float) and math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration: expected a finite number > 0, got {duration!r}")
        if isinstance(n_outputs, bool) or not isinstance(n_outputs, int) or n_outputs < 1:
            raise ValueError(f"n_outputs: expected an integer >= 1, got {n_outputs!r}")
        if n_basis == 1:
            self.centers = np.array([0.5 * duration])
            spacing = float(duration)
        else:
            self.centers = np.linspace(0.0, float(duration), n_basis)
            spacing = float(duration) / (n_basis - 1)
        if width is None:
            width = spacing
        if not (isinstance(width, int | float) and math.isfinite(width) and width > 0):
            raise ValueError(f"width: expected a finite number > 0, got {width!r}")
        self.n_basis = n_basis
        self.duration = float(duration)
        self.n_outputs = n_outputs
        self.width = float(width)

    @property
    def dim(self) -> int:
        """Number of parameters ``J M``."""
        return self.n_outputs * self.n_basis

    @property
    def n_features(self) -> int:
        """``M``."""
        return self.n_basis

    def features(self, t: ArrayLike, batch: int | None = None) -> NDArray:
        """``phi_m(t)``, shape (B, M); ``t`` scalar (broadcast to ``batch`` rows) or (B,)."""
        tt = np.asarray(t, dtype=float)
        if tt.ndim == 0:
            tt = np.full(1 if batch is None else batch, float(tt))
        if tt.ndim != 1:
            raise ValueError(f"t: expected a scalar or shape (B,), got {tt.shape}")
        if not np.all(np.isfinite(tt)):
            raise ValueError(f"t: expected finite times, got {tt.tolist()}")
        scaled = np.clip(
            (tt[:, None] - self.centers[None, :]) / self.width, -_MAX_SCALED, _MAX_SCALED
        )
        return normalised_gaussian_basis(scaled * scaled)

    def __call__(self, params: ArrayLike, t: ArrayLike) -> NDArray:
        """Actions (B, J) for parameters (B, J M) at time ``t`` (scalar or (B,))."""
        p = _batch_params("params", params, self.dim)
        f = self.features(t, batch=p.shape[0])
        if f.shape[0] != p.shape[0]:
            raise ValueError(f"t: expected {p.shape[0]} times to match params, got {f.shape[0]}")
        return _linear_outputs(p, f, self.n_outputs)
