"""The trial record: one PGPE trial as a standard ``std_msgs/msg/Float64MultiArray``.

Custom messages cannot be generated on these machines, so a trial travels (topic
``/rpgpe/trials``) and is recorded (one per episode bag) as a ``Float64MultiArray`` whose
``layout.dim`` entries name *consecutive sections* of ``data`` (they are not the nested
dimensions of a tensor)::

    layout.dim = [("iteration", 1), ("trial", 1), ("valid", 1), ("return", 1),
                  ("mean", D), ("std", D), ("w", D), (extra_1, n_1), ...]
    data       = [ i , n , v , R , eta_1..eta_D , sigma_1..sigma_D , w_1..w_D , extras... ]
    stride     = size of the section, data_offset = 0

``mean`` (eta) and ``std`` (sigma) are the hyper-parameters rho = (eta, sigma) of the
Gaussian the trial's policy parameters ``w`` (theta) were drawn from, ``return`` is the
trial's return R(h). A trial that saw bad input has ``valid = 0`` and its return may then
be NaN. Optional extra sections must be named in :data:`EXTRA_SECTIONS`.

Every value is a float64, so encoding is bit-exact; the integers ``iteration`` and
``trial`` are exact up to 2**53.

The module imports no rclpy: :meth:`TrialRecord.to_msg` builds the rosbags typestore
message (for bags), :meth:`TrialRecord.to_ros_msg` the rclpy one (imported lazily), and
:meth:`TrialRecord.from_msg` reads either, by duck typing.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

TRIAL_TOPIC = "/rpgpe/trials"
"""Topic of the trial records (learner -> recorder, and inside every episode bag)."""

TRIAL_MSGTYPE = "std_msgs/msg/Float64MultiArray"
"""ROS 2 type name of a trial record."""

CORE_SECTIONS: tuple[str, ...] = ("iteration", "trial", "valid", "return", "mean", "std", "w")
"""The sections every record has, in this order."""

EXTRA_SECTIONS: frozenset[str] = frozenset(
    {"seed", "return_components", "n_steps", "success", "crossing"}
)
"""Names allowed for optional extra sections (extend here when a new one is needed)."""

_LABEL_RE = re.compile(r"^[a-z][a-z0-9_]*$")
_MAX_EXACT_INT = 2**53


def _vector(name: str, value: ArrayLike) -> FloatArray:
    arr = np.array(value, dtype=np.float64, copy=True)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class TrialRecord:
    """One PGPE trial: which one, whether it counts, its return, rho and theta.

    Attributes:
        iteration: learner iteration (0-based).
        trial: index of the trial within its iteration (0-based).
        valid: False if the trial saw bad input (it must then be ignored by the learner).
        ret: the return R(h); finite whenever ``valid``.
        mean: eta, mean of the parameter distribution, shape (D,).
        std: sigma, standard deviation of the parameter distribution, shape (D,), >= 0.
        w: theta, the policy parameters drawn for this trial, shape (D,).
        extras: optional named 1-D float64 sections (names from :data:`EXTRA_SECTIONS`).

    Raises:
        ValueError: on construction, if any field is out of its domain (see attributes).
    """

    iteration: int
    trial: int
    valid: bool
    ret: float
    mean: FloatArray
    std: FloatArray
    w: FloatArray
    extras: dict[str, FloatArray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("iteration", "trial"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise ValueError(f"{name}: expected an int, got {value!r}")
            if not 0 <= int(value) < _MAX_EXACT_INT:
                raise ValueError(f"{name}: expected 0 <= {name} < 2**53, got {value}")
            object.__setattr__(self, name, int(value))
        if not isinstance(self.valid, bool | np.bool_):
            raise ValueError(f"valid: expected a bool, got {self.valid!r}")
        object.__setattr__(self, "valid", bool(self.valid))
        object.__setattr__(self, "ret", float(self.ret))
        if self.valid and not np.isfinite(self.ret):
            raise ValueError(f"ret: expected a finite return for a valid trial, got {self.ret}")
        vectors = {n: _vector(n, getattr(self, n)) for n in ("mean", "std", "w")}
        dim = vectors["mean"].shape[0]
        if dim == 0:
            raise ValueError("mean: expected D >= 1 parameters, got 0")
        for name, arr in vectors.items():
            if arr.shape != (dim,):
                raise ValueError(f"{name}: expected shape ({dim},) like mean, got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}: expected finite values, got {arr.tolist()}")
            object.__setattr__(self, name, arr)
        if np.any(vectors["std"] < 0.0):
            raise ValueError(f"std: expected values >= 0, got {vectors['std'].tolist()}")
        if not isinstance(self.extras, Mapping):
            raise ValueError(f"extras: expected a mapping, got {type(self.extras).__name__}")
        extras: dict[str, FloatArray] = {}
        for label, value in self.extras.items():
            _check_extra_label(label)
            extras[label] = _vector(f"extras[{label!r}]", value)
        object.__setattr__(self, "extras", extras)

    @property
    def dim(self) -> int:
        """D, the number of policy parameters."""
        return int(self.mean.shape[0])

    def __eq__(self, other: object) -> bool:
        """Bit-exact equality (NaN payloads included), so round trips can be asserted."""
        if not isinstance(other, TrialRecord):
            return NotImplemented
        return self.sections() == other.sections() and _bits(self.data()) == _bits(other.data())

    __hash__ = None  # type: ignore[assignment]

    def sections(self) -> list[tuple[str, int]]:
        """The ``(label, size)`` sections of the encoded record, in order."""
        dim = self.dim
        core = [("iteration", 1), ("trial", 1), ("valid", 1), ("return", 1)]
        core += [("mean", dim), ("std", dim), ("w", dim)]
        return core + [(label, int(v.shape[0])) for label, v in self.extras.items()]

    def data(self) -> FloatArray:
        """The encoded ``data`` vector (all sections concatenated)."""
        head = np.array(
            [self.iteration, self.trial, 1.0 if self.valid else 0.0, self.ret], dtype=np.float64
        )
        return np.concatenate([head, self.mean, self.std, self.w, *self.extras.values()])

    def to_msg(self) -> Any:
        """The record as a rosbags typestore ``std_msgs/msg/Float64MultiArray`` (for bags)."""
        from rosbags.typesys import Stores, get_typestore

        types = get_typestore(Stores.ROS2_JAZZY).types
        dim_cls = types["std_msgs/msg/MultiArrayDimension"]
        layout_cls = types["std_msgs/msg/MultiArrayLayout"]
        dims = [dim_cls(label=label, size=size, stride=size) for label, size in self.sections()]
        return types[TRIAL_MSGTYPE](layout=layout_cls(dim=dims, data_offset=0), data=self.data())

    def to_ros_msg(self) -> Any:
        """The record as an rclpy ``std_msgs.msg.Float64MultiArray`` (imports std_msgs)."""
        from std_msgs.msg import Float64MultiArray, MultiArrayDimension

        msg = Float64MultiArray()
        msg.layout.dim = [
            MultiArrayDimension(label=label, size=size, stride=size)
            for label, size in self.sections()
        ]
        msg.layout.data_offset = 0
        msg.data = self.data().tolist()
        return msg

    @classmethod
    def from_msg(cls, msg: Any) -> TrialRecord:
        """Decode a ``Float64MultiArray`` (rclpy message or rosbags typestore object).

        Raises:
            ValueError: the layout is not that of a trial record (missing, unknown,
                duplicate or misordered sections, sizes that do not add up to the data
                length, non-zero data_offset), or a value is out of its domain
                (non-integral iteration/trial, valid not 0/1, non-finite rho or theta,
                non-finite return of a valid trial).
        """
        try:
            dims = [(str(d.label), int(d.size)) for d in msg.layout.dim]
            offset = int(msg.layout.data_offset)
            data = np.asarray(msg.data, dtype=np.float64)
        except (AttributeError, TypeError) as exc:
            raise ValueError(
                "trial record: expected a std_msgs/msg/Float64MultiArray, got "
                f"{getattr(msg, '__msgtype__', type(msg).__name__)}"
            ) from exc
        if offset != 0:
            raise ValueError(f"trial record: expected layout.data_offset 0, got {offset}")
        labels = [label for label, _ in dims]
        n_core = len(CORE_SECTIONS)
        if tuple(labels[:n_core]) != CORE_SECTIONS:
            raise ValueError(
                f"trial record: expected sections to start with {list(CORE_SECTIONS)}, got {labels}"
            )
        sizes = dict(dims[:n_core])
        for label in ("iteration", "trial", "valid", "return"):
            if sizes[label] != 1:
                raise ValueError(f"trial record: expected size 1 for {label!r}, got {sizes[label]}")
        dim = sizes["mean"]
        if sizes["std"] != dim or sizes["w"] != dim:
            raise ValueError(
                f"trial record: expected mean, std, w of equal size, got "
                f"{dim}, {sizes['std']}, {sizes['w']}"
            )
        extras_dims = dims[n_core:]
        seen: set[str] = set()
        for label, size in extras_dims:
            _check_extra_label(label)
            if label in seen:
                raise ValueError(f"trial record: section {label!r} appears twice")
            seen.add(label)
            if size < 0:
                raise ValueError(f"trial record: expected size >= 0 for {label!r}, got {size}")
        total = sum(size for _, size in dims)
        if total != data.shape[0] or data.ndim != 1:
            raise ValueError(
                f"trial record: expected {total} data values (sum of section sizes), "
                f"got {data.shape[0] if data.ndim == 1 else data.shape}"
            )
        head = data[:4]
        for index, label in enumerate(("iteration", "trial")):
            value = head[index]
            if not (np.isfinite(value) and value == np.floor(value) and value >= 0):
                raise ValueError(
                    f"trial record: expected a non-negative integer {label}, got {value}"
                )
        if head[2] not in (0.0, 1.0):
            raise ValueError(f"trial record: expected valid 0 or 1, got {head[2]}")
        pos = 4
        vectors = []
        for _ in range(3):
            vectors.append(data[pos : pos + dim])
            pos += dim
        extras: dict[str, FloatArray] = {}
        for label, size in extras_dims:
            extras[label] = data[pos : pos + size]
            pos += size
        return cls(
            iteration=int(head[0]),
            trial=int(head[1]),
            valid=bool(head[2] == 1.0),
            ret=float(head[3]),
            mean=vectors[0],
            std=vectors[1],
            w=vectors[2],
            extras=extras,
        )


def _check_extra_label(label: str) -> None:
    if not isinstance(label, str) or not _LABEL_RE.match(label):
        raise ValueError(f"trial record: expected a lower_snake_case section label, got {label!r}")
    if label in CORE_SECTIONS:
        raise ValueError(f"trial record: section {label!r} is a core section, not an extra")
    if label not in EXTRA_SECTIONS:
        raise ValueError(
            f"trial record: expected an extra section in {sorted(EXTRA_SECTIONS)}, got {label!r}"
        )


def _bits(arr: FloatArray) -> bytes:
    return np.ascontiguousarray(arr, dtype=np.float64).tobytes()
