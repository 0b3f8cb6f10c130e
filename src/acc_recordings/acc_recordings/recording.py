"""Read a recording back into numpy columns, fast, without ROS (mcap + numpy only).

The graph's messages have a fixed layout per topic (same frame ids, same labels), so every
message of a channel has the same length and its fields sit at the same offsets.  The reader
uses the MCAP summary (chunk indexes) and the message indexes to gather each channel's message
bodies straight out of the decompressed chunks into an ``(n, length)`` byte matrix, then views
the float64 fields at their offsets: no per-message Python.  A channel whose messages differ in
length (e.g. /diagnostics) is skipped by the fast path (see :func:`read_recording`).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from mcap.reader import make_reader

try:
    import zstandard
except ImportError:  # pragma: no cover - pinned in requirements.lock
    zstandard = None  # type: ignore[assignment]
try:
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover
    lz4_frame = None

_MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8  # opcode, length, channel, sequence, log, publish


class RecordingReadError(RuntimeError):
    """The file is not a readable, finalized MCAP recording (the message says why)."""


@dataclass
class Channel:
    """One topic of a recording: times and the named float64 columns of its messages."""

    topic: str
    type_name: str
    log_ns: np.ndarray
    publish_ns: np.ndarray
    columns: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.log_ns)


def mcap_path(path: str | Path) -> Path:
    """The .mcap file of a bag directory (its metadata.yaml names it) or the file itself."""
    path = Path(path)
    if path.is_dir():
        meta = path / 'metadata.yaml'
        if meta.is_file():
            import yaml
            try:
                info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
                return path / info['relative_file_paths'][0]
            except (yaml.YAMLError, KeyError, IndexError, TypeError, UnicodeDecodeError) as err:
                first = (str(err).splitlines() or [''])[0]
                raise RecordingReadError(f'{meta}: not a rosbag2 metadata file '
                                         f'({type(err).__name__}: {first})') from err
        files = sorted(path.glob('*.mcap'))
        if not files:
            raise RecordingReadError(f'{path} holds no .mcap file')
        return files[0]
    if not path.is_file():
        raise RecordingReadError(f'no recording at {path}')
    return path


def _align(offset: int, size: int) -> int:
    """CDR alignment, relative to the payload after the 4-byte encapsulation header."""
    return 4 + ((offset - 4 + size - 1) & ~(size - 1))


def _after_header(body: bytes) -> int:
    (length,) = struct.unpack_from('<I', body, 12)
    return 16 + length  # encapsulation 4, stamp 8, frame_id length 4 + bytes (with NUL)


def _labelled_layout(body: bytes) -> tuple[list[str], int]:
    offset = 4
    (n_dims,) = struct.unpack_from('<I', body, offset)
    offset += 4
    names: list[str] = []
    for i in range(n_dims):
        (length,) = struct.unpack_from('<I', body, offset)
        label = body[offset + 4:offset + 4 + length - 1].decode()
        if i == 0:
            names = label.split(',')
        offset = _align(offset + 4 + length, 4) + 8
    offset += 4
    (count,) = struct.unpack_from('<I', body, offset)
    offset = _align(offset + 4, 8)
    if count != len(names):
        names = [f'data_{i}' for i in range(count)]
    return names, offset


def field_offsets(type_name: str, body: bytes) -> dict[str, int] | None:
    """Byte offsets of the float64 fields worth reading, from one message body."""
    if type_name == 'std_msgs/msg/Float64MultiArray':
        names, start = _labelled_layout(body)
        return {name: start + 8 * i for i, name in enumerate(names)}
    if type_name in ('geometry_msgs/msg/PoseStamped', 'geometry_msgs/msg/TwistStamped',
                     'geometry_msgs/msg/AccelStamped', 'geometry_msgs/msg/WrenchStamped'):
        a = _align(_after_header(body), 8)
        if type_name == 'geometry_msgs/msg/PoseStamped':
            names = ['x', 'y', 'z', 'qx', 'qy', 'qz', 'qw']
        elif type_name == 'geometry_msgs/msg/WrenchStamped':
            names = ['force_x', 'force_y', 'force_z', 'torque_x', 'torque_y', 'torque_z']
        else:
            names = ['linear_x', 'linear_y', 'linear_z', 'angular_x', 'angular_y', 'angular_z']
        return {name: a + 8 * i for i, name in enumerate(names)}
    if type_name == 'rosgraph_msgs/msg/Clock':
        return {}
    return None


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression in ('', 'none'):
        return data
    if compression == 'zstd':
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == 'lz4':
        return lz4_frame.decompress(data)
    raise RecordingReadError(f'unsupported chunk compression {compression!r}')


class CorruptChunk(RecordingReadError):
    """One chunk of a recording does not decompress or fails its CRC."""


def _read_chunk_records(handle, index) -> bytes:
    """The uncompressed records of a chunk, checked against the chunk's CRC."""
    handle.seek(index.chunk_start_offset)
    raw = handle.read(index.chunk_length)
    # Chunk record: opcode u8, length u64, start u64, end u64, uncompressed size u64, crc u32,
    # compression string (u32 length + bytes), records (u64 length + bytes).
    try:
        offset = 1 + 8 + 8 + 8 + 8
        (crc,) = struct.unpack_from('<I', raw, offset)
        offset += 4
        (clen,) = struct.unpack_from('<I', raw, offset)
        offset += 4 + clen
        (rlen,) = struct.unpack_from('<Q', raw, offset)
        offset += 8
        records = _decompress(index.compression, raw[offset:offset + rlen],
                              index.uncompressed_size)
    except (struct.error, ValueError, RuntimeError, zstandard.ZstdError) as err:  # lz4: Runtime
        raise CorruptChunk(f'chunk at byte {index.chunk_start_offset}: {err}') from err
    if len(records) != index.uncompressed_size or (crc and zlib.crc32(records) != crc):
        raise CorruptChunk(f'chunk at byte {index.chunk_start_offset}: CRC or size mismatch')
    return records


def _message_offsets(handle, index) -> dict[int, np.ndarray]:
    out = {}
    for channel_id, position in index.message_index_offsets.items():
        handle.seek(position)
        head = handle.read(1 + 8 + 2 + 4)
        (_, _, _, nbytes) = struct.unpack('<BQHI', head)
        pairs = np.frombuffer(handle.read(nbytes), dtype='<u8').reshape(-1, 2)
        out[channel_id] = pairs[:, 1].astype(np.int64)
    return out


def read_recording(path: str | Path, topics: set[str] | None = None,
                   columns: dict[str, Sequence[str]] | None = None,
                   problems: list[str] | None = None) -> dict[str, Channel]:
    """All (or ``topics``) channels of a recording, fixed-layout ones with numpy columns.

    ``columns`` limits, per topic, which fields are extracted (all by default): only those
    8-byte windows are gathered, so a long recording reads at the speed of its decompression.
    A message whose length differs from its channel's first one (another layout: a wrong label,
    another length) is skipped, and a chunk that does not decompress or fails its CRC is
    skipped whole; each is said in ``problems`` (when given), and the rest is read.
    """
    file = mcap_path(path)
    if file.is_file() and file.stat().st_size == 0:
        raise RecordingReadError(f'{file} is empty')
    with open(file, 'rb') as handle:
        try:
            summary = make_reader(handle).get_summary()
        except Exception as err:  # noqa: BLE001 - the mcap library raises several kinds
            raise RecordingReadError(f'{file}: cannot read the MCAP summary ({err}); a file '
                                     'from a killed recorder needs acc-bag-recover') from err
        if summary is None or not summary.chunk_indexes:
            raise RecordingReadError(f'{file} has no summary or no chunk index: not finalized '
                                     '(recover it with acc-bag-recover)')
        channels = {cid: ch for cid, ch in summary.channels.items()
                    if topics is None or ch.topic in topics}
        types = {cid: summary.schemas[ch.schema_id].name for cid, ch in channels.items()}
        times: dict[int, list[np.ndarray]] = {cid: [] for cid in channels}
        fields: dict[int, dict[str, int] | None] = {}
        lengths: dict[int, int] = {}
        values: dict[int, dict[str, list[np.ndarray]]] = {cid: {} for cid in channels}
        skipped: dict[str, int] = {}
        corrupt = 0
        for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            if not any(cid in channels for cid in index.message_index_offsets):
                continue
            try:
                records = np.frombuffer(_read_chunk_records(handle, index), dtype=np.uint8)
                message_offsets = _message_offsets(handle, index)
            except (CorruptChunk, struct.error, ValueError) as err:
                corrupt += 1
                if problems is not None:
                    problems.append(f'{file}: {err}; its messages skipped')
                continue
            for cid, offsets in message_offsets.items():
                if cid not in channels or len(offsets) == 0:
                    continue
                if cid in lengths:  # only messages of the channel's layout
                    sizes = _gather(records, offsets + 1, 8).view('<u8')[:, 0]
                    good = sizes == lengths[cid]
                    if not good.all():
                        topic = channels[cid].topic
                        skipped[topic] = skipped.get(topic, 0) + int(np.count_nonzero(~good))
                        offsets = offsets[good]
                times[cid].append(_gather(records, offsets + 15, 16))  # log, publish
                if cid not in fields:  # layout from the channel's first message
                    length = int(_gather(records, offsets[:1] + 1, 8).view('<u8')[0, 0])
                    body = records[offsets[0] + _MESSAGE_HEADER:
                                   offsets[0] + _MESSAGE_HEADER + length - 22].tobytes()
                    found = field_offsets(types[cid], body) or {}
                    wanted = columns.get(channels[cid].topic) if columns else None
                    fields[cid] = {k: v for k, v in found.items()
                                   if wanted is None or k in wanted}
                    lengths[cid] = length
                chosen = fields[cid]
                if chosen is None:
                    continue
                for name, off in chosen.items():
                    values[cid].setdefault(name, []).append(
                        _gather(records, offsets + _MESSAGE_HEADER + off, 8).view('<f8')[:, 0])
    if problems is not None:
        problems += [f'{file}: {topic}: {n} messages of another layout than the first skipped'
                     for topic, n in sorted(skipped.items())]
    if corrupt and corrupt == len(summary.chunk_indexes):
        raise RecordingReadError(f'{file}: every chunk is corrupt')
    out: dict[str, Channel] = {}
    for cid, ch in channels.items():
        if not times[cid]:
            continue
        head = np.concatenate(times[cid])
        log_ns = head[:, 0:8].copy().view('<u8')[:, 0].astype(np.int64)
        pub_ns = head[:, 8:16].copy().view('<u8')[:, 0].astype(np.int64)
        order = np.argsort(log_ns, kind='stable')
        channel = Channel(ch.topic, types[cid], log_ns[order], pub_ns[order])
        if fields.get(cid):
            for name, parts in values[cid].items():
                channel.columns[name] = np.concatenate(parts)[order]
        out[ch.topic] = channel
    return out


def _gather(buffer: np.ndarray, starts: np.ndarray, width: int) -> np.ndarray:
    """Rows ``buffer[s:s + width]`` for every start, as an ``(n, width)`` uint8 matrix."""
    index = starts[:, None] + np.arange(width)[None, :]
    return buffer[index]


def recorded_parameters(path: str | Path) -> dict[str, dict[str, Any]]:
    """Parameters of each node as the recorder fetched them during the drive."""
    import yaml
    with open(mcap_path(path), 'rb') as handle:
        for record in make_reader(handle).iter_metadata():
            if record.name == 'acc_stack/parameters':
                return {node: yaml.safe_load(text) for node, text in record.metadata.items()}
    return {}


def recorded_scenario(path: str | Path) -> dict[str, str] | None:
    """The scenario the drive ran (``name``, ``yaml``, ``duration_s``), if acc-run stored it."""
    with open(mcap_path(path), 'rb') as handle:
        for record in make_reader(handle).iter_metadata():
            if record.name == 'acc_stack/scenario':
                return dict(record.metadata)
    return None


def diagnostics_by_node(path: str | Path, topic: str = '/diagnostics') -> dict[str, int]:
    """How many /diagnostics messages of each node a recording holds.

    Each node of the graph names its statuses after itself, so a message counts once for every
    distinct status name in it.  Decodes the messages (a few hundred per drive).
    """
    from collections import Counter

    from mcap_ros2.decoder import DecoderFactory
    counts: Counter = Counter()
    with open(mcap_path(path), 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=[topic]):
            counts.update({status.name for status in msg.status})
    return dict(counts)


def simulator_timing(path: str | Path, topic: str = '/diagnostics') -> dict[str, float]:
    """The simulator's timing figures as its last status on /diagnostics in the recording
    says them: the latency from a sample's publication to its command (``latency_*``, wall
    time) and, in real time, the deadline misses (``late_commands``: samples stepped without
    their own command) and the longest stall; empty for a recording without them."""
    from mcap_ros2.decoder import DecoderFactory
    keys = ('latency_samples', 'latency_p50_ms', 'latency_p99_ms', 'latency_max_ms',
            'late_commands', 'longest_stall_s', 'commands_applied')
    found: dict[str, float] = {}
    with open(mcap_path(path), 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=[topic]):
            for status in msg.status:
                if status.name.rstrip('/').split('/')[-1] != 'vehicle_sim':
                    continue
                values = {kv.key: kv.value for kv in status.values}
                if 'latency_samples' in values:  # the last status of the drive
                    found = {}
                    for key in keys:
                        try:
                            found[key] = float(values[key])
                        except (KeyError, ValueError):
                            pass
    return found


def check_mcap(path: str | Path) -> Path:
    """The .mcap file of ``path`` if it is a finalized MCAP recording; else
    :class:`RecordingReadError` saying why, in one line."""
    file = mcap_path(path)
    if file.stat().st_size == 0:
        raise RecordingReadError(f'{file} is empty')
    with open(file, 'rb') as handle:
        try:
            summary = make_reader(handle).get_summary()
        except Exception as err:  # noqa: BLE001 - the mcap library raises several kinds
            why = str(err) or type(err).__name__
            raise RecordingReadError(f'{file}: not a readable MCAP recording ({why}); a file '
                                     'from a killed recorder needs acc-bag-recover') from err
    if summary is None:
        raise RecordingReadError(f'{file} is not finalized (recover it with acc-bag-recover)')
    return file
