"""rosbag2 (v9, MCAP storage) bag files written a block of messages at a time.

:class:`McapBag` writes the same records, in the same order, as rosbags' MCAP writer
(header, schemas and channels at the start of the first chunk, zstd chunks of about 1 MiB,
message indexes, the ``rosbag2`` metadata record, the summary section and its offsets), and
in addition the CRC-32 of every chunk's records, of the data section and of the summary,
which rosbags leaves at 0; ``mcap``'s reader verifies them (``validate_crcs=True``).

The point is speed: a block of messages of one topic (for example 1000 joint states of one
trial) becomes one numpy array of message records, so an episode costs a few array copies
and one zstd call per chunk instead of a Python call per message (rosbags: about 60 us per
message with serialization, on this project's 2-core machine). :class:`FixedLayout`
builds the CDR bytes of many messages of one fixed shape (same names, same array lengths)
from a template serialized by rosbags, by overwriting only the fields that change.

Schemas, channels (with their ``offered_qos_profiles``) and ``metadata.yaml`` are taken from
rosbags itself: :func:`bag_template` lets rosbags' own writer create an empty bag with the
same topics once per process and topic set, and every bag reuses what it wrote.
"""

from __future__ import annotations

import itertools
import os
import struct
import tempfile
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import yaml
import zstandard
from numpy.typing import NDArray

__all__ = [
    "BagTemplate",
    "CorruptBagError",
    "FixedLayout",
    "McapBag",
    "bag_template",
    "verify_crcs",
]

MAGIC = b"\x89MCAP0\r\n"
#: uncompressed bytes per chunk (rosbags closes a chunk after 1 MiB too)
CHUNK_BYTES = 1 << 20
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
_OP_METADATA, _OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F
#: opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_HEADER = np.dtype(
    [
        ("op", "u1"),
        ("len", "<u8"),
        ("channel", "<u2"),
        ("seq", "<u4"),
        ("log", "<u8"),
        ("pub", "<u8"),
    ]
)
_MESSAGE_HEADER_SIZE = _MESSAGE_HEADER.itemsize  # 31
_LIBRARY = "rpgpe_learner mcap_writer (rosbags-compatible)"


def _string(s: str | bytes) -> bytes:
    b = s.encode() if isinstance(s, str) else s
    return struct.pack("<I", len(b)) + b


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


@dataclass(frozen=True)
class BagTemplate:
    """What rosbags writes for a topic set: schema and channel records, metadata."""

    topics: tuple[tuple[str, str], ...]
    schema_records: bytes  # every schema record, in rosbags' order
    channel_records: bytes  # every channel record
    channel_ids: dict[str, int]  # topic -> channel id
    schema_ids: tuple[int, ...]
    metadata: dict[str, Any]  # metadata.yaml of the empty bag, parsed


@lru_cache(maxsize=32)
def _template(topics: tuple[tuple[str, str], ...], qos: tuple[Any, ...]) -> BagTemplate:
    from mcap.reader import make_reader
    from rosbags.rosbag2 import StoragePlugin, Writer

    from rpgpe_learner.experience.messages import TYPESTORE

    with tempfile.TemporaryDirectory(prefix="rpgpe-bag-template-") as tmp:
        path = Path(tmp) / "t"
        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        for (topic, msgtype), offered in zip(topics, qos, strict=True):
            writer.add_connection(
                topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=[offered]
            )
        writer.close()
        metadata = yaml.safe_load((path / "metadata.yaml").read_text())
        with (path / "t.mcap").open("rb") as stream:
            summary = make_reader(stream).get_summary()
    assert summary is not None
    schemas = b"".join(
        _record(
            _OP_SCHEMA,
            struct.pack("<H", s.id) + _string(s.name) + _string(s.encoding) + _string(s.data),
        )
        for s in summary.schemas.values()
    )
    channels = []
    for c in summary.channels.values():
        meta = b"".join(_string(k) + _string(v) for k, v in c.metadata.items())
        channels.append(
            _record(
                _OP_CHANNEL,
                struct.pack("<HH", c.id, c.schema_id)
                + _string(c.topic)
                + _string(c.message_encoding)
                + _string(meta),
            )
        )
    info = metadata["rosbag2_bagfile_information"]
    info["ros_distro"] = "jazzy"  # rosbags writes its own name there
    return BagTemplate(
        topics=topics,
        schema_records=schemas,
        channel_records=b"".join(channels),
        channel_ids={c.topic: c.id for c in summary.channels.values()},
        schema_ids=tuple(summary.schemas),
        metadata=metadata,
    )


def bag_template(topics: Mapping[str, str], qos: Mapping[str, Any]) -> BagTemplate:
    """The (cached) template of a bag with ``topics`` (name -> type), in this order, each
    with its offered QoS (a ``rosbags.interfaces.Qos``)."""
    return _template(tuple(topics.items()), tuple(qos[t] for t in topics))


class FixedLayout:
    """CDR bytes of many messages that differ from one template only in fixed-size fields.

    ``template`` is a CDR message (encapsulation header included) whose variable fields hold
    marker values; ``markers`` maps each field's name to its marker bytes, which must occur
    exactly once in the template. :meth:`rows` copies the template ``n`` times and writes
    the fields' new bytes at the markers' offsets.
    """

    def __init__(self, template: bytes, markers: Mapping[str, bytes]) -> None:
        self.template = np.frombuffer(bytes(template), dtype=np.uint8)
        self.size = self.template.size
        self.fields: dict[str, tuple[int, int]] = {}
        raw = bytes(template)
        for name, marker in markers.items():
            at = raw.find(marker)
            if at < 0 or raw.find(marker, at + 1) >= 0:
                raise ValueError(f"{name}: expected its marker exactly once in the template")
            self.fields[name] = (at, len(marker))

    def rows(self, n: int, **values: NDArray[Any]) -> NDArray[np.uint8]:
        """(n, size) uint8: row i is the template with field ``f`` set to ``values[f][i]``
        (an array of n rows whose row bytes have the marker's length)."""
        out = np.empty((n, self.size), dtype=np.uint8)
        out[:] = self.template
        for name, arr in values.items():
            at, width = self.fields[name]
            b = np.ascontiguousarray(arr).view(np.uint8).reshape(n, -1)
            if b.shape[1] != width:
                raise ValueError(f"{name}: expected {width} bytes per row, got {b.shape[1]}")
            out[:, at : at + width] = b
        return out


def stamps(t_ns: NDArray[np.int64]) -> NDArray[np.uint8]:
    """(n, 8) ``builtin_interfaces/Time`` bytes (int32 sec, uint32 nanosec) of ``t_ns``."""
    sec, nsec = np.divmod(np.asarray(t_ns, dtype=np.int64), 1_000_000_000)
    out = np.empty(sec.shape[0], dtype=[("sec", "<i4"), ("nsec", "<u4")])
    out["sec"], out["nsec"] = sec, nsec
    return out.view(np.uint8).reshape(-1, 8)


class McapBag:
    """One rosbag2 v9 bag directory (``metadata.yaml`` and ``<name>.mcap``) being written.

    Messages are added as blocks (:meth:`add_rows`: one topic, ``n`` messages of the same
    size) or one by one (:meth:`add`); :meth:`flush` writes what is pending as chunks (in
    log-time order within each chunk), and :meth:`close` writes the rest, the summary and
    ``metadata.yaml``. Messages must not be added out of order across flushes if a reader
    is to see one time-ordered stream per chunk; within what is pending, any order is fine.
    """

    def __init__(
        self, path: Path, template: BagTemplate, custom_data: Mapping[str, str] | None = None
    ) -> None:
        self.path = path
        self.template = template
        #: ``custom_data`` of ``metadata.yaml`` (rosbag2: string -> string), None: none
        self.custom_data = dict(custom_data) if custom_data else None
        self.mcap_path = path / f"{path.name}.mcap"
        path.mkdir()
        self._file: BinaryIO = self.mcap_path.open("xb")
        self._crc = 0  # running CRC-32 of the data section
        self._pos = 0
        self._write(MAGIC + _record(_OP_HEADER, _string("ros2") + _string(_LIBRARY)))
        self._prefix = template.schema_records + template.channel_records  # first chunk
        self._pending: list[tuple[int, NDArray[np.int64], NDArray[np.uint8]]] = []
        self.pending_bytes = 0
        self._chunk_indexes: list[bytes] = []
        self.counts: dict[int, int] = dict.fromkeys(template.channel_ids.values(), 0)
        self.start = 2**63 - 1
        self.end = 0
        self._compressor = zstandard.ZstdCompressor(level=3)

    def _write(self, b: bytes | memoryview) -> None:
        self._file.write(b)
        self._crc = zlib.crc32(b, self._crc)
        self._pos += len(b)

    def add_rows(self, topic: str, log_time_ns: NDArray[Any], rows: NDArray[np.uint8]) -> None:
        """Add ``len(rows)`` messages on ``topic``: row i (CDR bytes) logged at time i."""
        cid = self.template.channel_ids[topic]
        t = np.asarray(log_time_ns, dtype=np.int64).reshape(-1)
        if rows.ndim != 2 or rows.shape[0] != t.size:
            raise ValueError(f"rows: expected ({t.size}, size) bytes, got shape {rows.shape}")
        if t.size:
            self._pending.append((cid, t, rows))
            self.pending_bytes += rows.size + _MESSAGE_HEADER_SIZE * t.size

    def add(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Add one message (its CDR bytes)."""
        row = np.frombuffer(data, dtype=np.uint8).reshape(1, -1)
        self.add_rows(topic, np.array([log_time_ns], dtype=np.int64), row)

    def flush(self) -> None:
        """Write every pending message as chunks of about :data:`CHUNK_BYTES`."""
        if not self._pending:
            return
        pending, self._pending, self.pending_bytes = self._pending, [], 0
        times = np.concatenate([t for _, t, _ in pending])
        block = np.concatenate(
            [np.full(t.size, b, dtype=np.int64) for b, (_, t, _) in enumerate(pending)]
        )
        sizes = np.array([_MESSAGE_HEADER_SIZE + r.shape[1] for _, _, r in pending])
        order = np.argsort(times, kind="stable")
        rec_size = sizes[block[order]]
        ends = np.cumsum(rec_size)
        # chunk boundaries: a new chunk whenever ~CHUNK_BYTES of records are full
        starts_at = np.concatenate([[0], ends[:-1]])
        chunk_of = starts_at // CHUNK_BYTES
        bounds = np.flatnonzero(np.diff(chunk_of)) + 1
        edges = [0, *bounds.tolist(), order.size]
        buf = np.empty(int(ends[-1]), dtype=np.uint8)
        # every message record at its position in the time-ordered stream
        pos_sorted = starts_at
        pos = np.empty(order.size, dtype=np.int64)
        pos[order] = pos_sorted
        offset = 0
        for cid, t, rows in pending:
            n = t.size
            head = np.empty(n, dtype=_MESSAGE_HEADER)
            head["op"] = _OP_MESSAGE
            head["len"] = 2 + 4 + 8 + 8 + rows.shape[1]
            head["channel"] = cid
            head["seq"] = 0
            head["log"] = t
            head["pub"] = t
            rec = np.empty((n, _MESSAGE_HEADER_SIZE + rows.shape[1]), dtype=np.uint8)
            rec[:, :_MESSAGE_HEADER_SIZE] = head.view(np.uint8).reshape(n, -1)
            rec[:, _MESSAGE_HEADER_SIZE:] = rows
            p = pos[offset : offset + n]
            gaps = np.diff(p)
            if n == 1 or (gaps.min() == gaps.max() and gaps[0] >= rec.shape[1]):
                # evenly interleaved (one message per control step): a strided copy
                step = int(gaps[0]) if n > 1 else rec.shape[1]
                view = np.lib.stride_tricks.as_strided(
                    buf[int(p[0]) :], shape=rec.shape, strides=(step, 1), writeable=True
                )
                view[:] = rec
            else:
                buf[p[:, None] + np.arange(rec.shape[1])] = rec
            self.counts[cid] += n
            offset += n
        cid_sorted = np.concatenate([np.full(t.size, c, dtype=np.int64) for c, t, _ in pending])[
            order
        ]
        t_sorted = times[order]
        for a, z in itertools.pairwise(edges):
            self._chunk(
                buf[pos_sorted[a] : ends[z - 1]],
                pos_sorted[a:z] - pos_sorted[a],
                t_sorted[a:z],
                cid_sorted[a:z],
            )

    def _chunk(
        self,
        records: NDArray[np.uint8],
        offsets: NDArray[np.int64],
        t: NDArray[np.int64],
        cids: NDArray[np.int64],
    ) -> None:
        prefix, self._prefix = self._prefix, b""
        data = prefix + records.tobytes() if prefix else records.tobytes()
        offsets = offsets + len(prefix)
        t0, t1 = int(t.min()), int(t.max())
        self.start, self.end = min(self.start, t0), max(self.end, t1)
        compressed = self._compressor.compress(data)
        body = (
            struct.pack("<QQQI", t0, t1, len(data), zlib.crc32(data))
            + _string("zstd")
            + struct.pack("<Q", len(compressed))
        )
        chunk_start = self._pos
        self._write(struct.pack("<BQ", _OP_CHUNK, len(body) + len(compressed)) + body)
        self._write(compressed)
        chunk_end = self._pos
        index_offsets = []
        for cid in sorted(set(cids.tolist())):
            sel = cids == cid
            pairs = np.empty((int(sel.sum()), 2), dtype="<u8")
            pairs[:, 0], pairs[:, 1] = t[sel], offsets[sel]
            index_offsets.append(struct.pack("<HQ", cid, self._pos))
            self._write(
                _record(_OP_MESSAGE_INDEX, struct.pack("<HI", cid, pairs.nbytes) + pairs.tobytes())
            )
        offsets_blob = b"".join(index_offsets)
        self._chunk_indexes.append(
            _record(
                _OP_CHUNK_INDEX,
                struct.pack("<QQQQ", t0, t1, chunk_start, chunk_end - chunk_start)
                + _string(offsets_blob)
                + struct.pack("<Q", self._pos - chunk_end)
                + _string("zstd")
                + struct.pack("<QQ", len(compressed), len(data)),
            )
        )

    def metadata_yaml(self) -> str:
        """The bag's ``metadata.yaml`` (rosbags' template with this bag's counts and times)."""
        meta = _deepcopy(self.template.metadata)
        info = meta["rosbag2_bagfile_information"]
        total = sum(self.counts.values())
        start = self.start if total else 0
        duration = max(0, self.end - self.start) if total else 0
        info["message_count"] = total
        if self.custom_data:
            info["custom_data"] = dict(self.custom_data)
        info["duration"] = {"nanoseconds": duration}
        info["starting_time"] = {"nanoseconds_since_epoch": start}
        name = self.mcap_path.name
        info["relative_file_paths"] = [name]
        info["files"] = [
            {
                "duration": {"nanoseconds": duration},
                "message_count": total,
                "path": name,
                "starting_time": {"nanoseconds_since_epoch": start},
            }
        ]
        for entry in info["topics_with_message_count"]:
            cid = self.template.channel_ids[entry["topic_metadata"]["name"]]
            entry["message_count"] = self.counts[cid]
        return yaml.dump(meta, Dumper=_Dumper, sort_keys=True, default_flow_style=False)

    def close(self, *, fsync: bool = True) -> None:
        """Write the pending messages, the summary and ``metadata.yaml``; close the file."""
        self.flush()
        if self._prefix:  # no message at all: schemas and channels still go in a chunk
            self._chunk_empty()
        text = self.metadata_yaml()
        metadata_start = self._pos
        sub = _string("serialized_metadata") + _string(text)
        self._write(_record(_OP_METADATA, _string("rosbag2") + _string(sub)))
        metadata_end = self._pos
        self._file.write(_record(_OP_DATA_END, struct.pack("<I", self._crc)))
        self._pos += 1 + 8 + 4
        summary = bytearray()
        base = self._pos
        schema_start = base
        summary += self.template.schema_records
        channel_start = base + len(summary)
        summary += self.template.channel_records
        chunk_start = base + len(summary)
        summary += b"".join(self._chunk_indexes)
        metadata_index_start = base + len(summary)
        summary += _record(
            _OP_METADATA_INDEX,
            struct.pack("<QQ", metadata_start, metadata_end - metadata_start) + _string("rosbag2"),
        )
        statistics_start = base + len(summary)
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(self.counts.items()))
        total = sum(self.counts.values())
        summary += _record(
            _OP_STATISTICS,
            struct.pack(
                "<QHIIII",
                total,
                len(self.template.schema_ids),
                len(self.counts),
                0,
                1,
                len(self._chunk_indexes),
            )
            + struct.pack("<QQ", self.start if total else 0, self.end if total else 0)
            + _string(counts),
        )
        summary_offset_start = base + len(summary)
        groups = [
            (_OP_SCHEMA, schema_start, channel_start),
            (_OP_CHANNEL, channel_start, chunk_start),
            (_OP_CHUNK_INDEX, chunk_start, metadata_index_start),
            (_OP_METADATA_INDEX, metadata_index_start, statistics_start),
            (_OP_STATISTICS, statistics_start, summary_offset_start),
        ]
        for op, a, z in groups:
            if z != a:
                summary += _record(_OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, a, z - a))
        footer = struct.pack("<BQQQ", _OP_FOOTER, 8 + 8 + 4, schema_start, summary_offset_start)
        crc = zlib.crc32(footer, zlib.crc32(summary))
        self._file.write(bytes(summary) + footer + struct.pack("<I", crc) + MAGIC)
        self._file.close()
        (self.path / "metadata.yaml").write_text(text)
        if fsync:
            for p in (self.mcap_path, self.path / "metadata.yaml"):
                fsync_path(p)

    def _chunk_empty(self) -> None:
        empty = np.zeros(0, dtype=np.int64)
        self._chunk(np.zeros(0, dtype=np.uint8), empty, np.zeros(1, dtype=np.int64), empty)
        self.start, self.end = 2**63 - 1, 0  # no message: the chunk's times mean nothing

    def abort(self) -> None:
        """Close the file without a summary (the caller removes the directory)."""
        self._file.close()


class CorruptBagError(ValueError):
    """An MCAP file whose bytes disagree with the CRC-32 recorded in it."""


def verify_crcs(mcap_path: Path) -> bool:
    """Check the data-section CRC (DataEnd) and the summary CRC (Footer) of an MCAP file.

    One CRC-32 pass over the file (about 1 ms per MB). Returns False where the file records
    no CRCs (0, as rosbags writes them), True where they match.

    Raises:
        CorruptBagError: the file is too short or malformed, or a CRC does not match.
    """
    data = Path(mcap_path).read_bytes()
    footer_size = 1 + 8 + 8 + 8 + 4
    if len(data) < 2 * len(MAGIC) + footer_size + 13 or data[-8:] != MAGIC or data[:8] != MAGIC:
        raise CorruptBagError(
            f"{mcap_path}: expected an MCAP file with a footer, got {len(data)} bytes without one"
        )
    f0 = len(data) - len(MAGIC) - footer_size
    op, length, summary_start, _, summary_crc = struct.unpack_from("<BQQQI", data, f0)
    if op != _OP_FOOTER or length != 20 or summary_start > f0:
        raise CorruptBagError(f"{mcap_path}: expected a footer record before the end magic")
    data_end_at = (summary_start or f0) - 13
    op, length, data_crc = struct.unpack_from("<BQI", data, data_end_at)
    if op != _OP_DATA_END or length != 4:
        raise CorruptBagError(f"{mcap_path}: expected a DataEnd record before the summary")
    if not data_crc and not summary_crc:
        return False
    if data_crc and zlib.crc32(memoryview(data)[:data_end_at]) != data_crc:
        raise CorruptBagError(
            f"{mcap_path}: data section CRC mismatch (the messages or their index are damaged)"
        )
    if summary_crc and summary_start:
        got = zlib.crc32(memoryview(data)[summary_start : f0 + 1 + 8 + 8 + 8])
        if got != summary_crc:
            raise CorruptBagError(f"{mcap_path}: summary CRC mismatch (the index is damaged)")
    return True


#: libyaml's emitter where PyYAML has it (10x faster than the pure-Python one)
_Dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def _deepcopy(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _deepcopy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_deepcopy(v) for v in x]
    return x


def fsync_path(path: Path) -> None:
    """fsync(2) of a file or directory."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
