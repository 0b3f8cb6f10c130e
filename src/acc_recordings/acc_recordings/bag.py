"""rosbag2-compatible MCAP recordings (no ROS import): schemas, QoS metadata, bag directories.

A recording is a bag directory, the way ``ros2 bag record -s mcap`` leaves it::

    DIR/
      metadata.yaml        rosbag2_bagfile_information, version 9, storage_identifier mcap
      DIR_0.mcap           profile ros2, ros2msg schemas, cdr messages, zstd chunks, indexes

Conventions (those of rosbag2's MCAP storage, so ``ros2 bag``, Foxglove, PlotJuggler and
rosbags open the file without this project):

* one schema per type, named ``pkg/msg/Type``, encoding ``ros2msg``; its text is the root
  ``.msg`` verbatim, then each dependency as a blank line, 80 ``=``, ``MSG: pkg/Type`` and its
  text (depth first, each once), see :func:`message_definition`;
* channels with message encoding ``cdr`` and metadata ``offered_qos_profiles`` (YAML list of the
  publishers' QoS as discovered) and ``topic_type_hash``;
* log time = receive time, publish time = the message's own stamp where it has one [ns];
* a ``rosbag2`` metadata record carrying the same YAML as ``metadata.yaml``.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterable, Sequence

import yaml
from mcap.writer import CompressionType, IndexType, Writer

from acc_common.config import ConfigError

METADATA_VERSION = 9
ROS_DISTRO = 'kilted'
SEPARATOR = '=' * 80
#: rmw's "infinite" duration, as rosbag2 writes it.
INFINITE = {'sec': 9223372036, 'nsec': 854775807}
_PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
               'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')


class RecordingError(ConfigError):
    """A recording cannot be written (path, permissions, full disk); the message names the path."""


# -- message definitions ----------------------------------------------------------------------
def share_dirs() -> list[Path]:
    """Where ``share/<pkg>/msg/*.msg`` live: AMENT_PREFIX_PATH prefixes, then this interpreter."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / 'share' for p in dict.fromkeys(prefixes)]


def find_msg_file(package: str, name: str, dirs: Sequence[Path] | None = None) -> Path:
    for share in dirs or share_dirs():
        candidate = share / package / 'msg' / f'{name}.msg'
        if candidate.is_file():
            return candidate
    raise RecordingError(f'no definition {package}/msg/{name}.msg in {list(dirs or share_dirs())}')


def _dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for match in _FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in _PRIMITIVES:
            continue
        deps.add(name if '/' in name else f'{package}/{name}')
    return sorted(deps)


def message_definition(type_name: str, read: Callable[[str, str], str] | None = None) -> str:
    """Full ``ros2msg`` text of ``pkg/msg/Type`` with its dependencies, as rosbag2 writes it."""
    read = read or (lambda pkg, name: find_msg_file(pkg, name).read_text(encoding='utf-8'))
    seen: set[str] = set()

    def expand(resource: str) -> str:
        parts = resource.split('/')
        package, name = parts[0], parts[-1]
        text = read(package, name)
        out = text
        for dep in _dependencies(text, package):
            if dep not in seen:
                seen.add(dep)
                out += f'\n{SEPARATOR}\nMSG: {dep}\n' + expand(dep)
        return out

    return expand(type_name)


# -- QoS ------------------------------------------------------------------------------------
def _duration(d: Any) -> dict[str, int]:
    ns = int(getattr(d, 'nanoseconds', d))
    if ns >= 9223372036854775807:
        return dict(INFINITE)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def _policy(value: Any) -> str:
    """rmw's policy string (``keep_last``, ``reliable``, ``volatile``, ``automatic``, ...)."""
    return getattr(value, 'name', str(value)).lower()


def qos_dict(qos: Any) -> dict[str, Any]:
    """One offered QoS profile (an rclpy QoSProfile) in rosbag2's version-9 YAML form."""
    return {
        'history': _policy(qos.history),
        'depth': int(qos.depth),
        'reliability': _policy(qos.reliability),
        'durability': _policy(qos.durability),
        'deadline': _duration(qos.deadline),
        'lifespan': _duration(qos.lifespan),
        'liveliness': _policy(qos.liveliness),
        'liveliness_lease_duration': _duration(qos.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def dump_qos(profiles: Sequence[dict]) -> str:
    """The ``offered_qos_profiles`` channel metadata string (YAML list)."""
    return yaml.safe_dump(list(profiles), sort_keys=False, default_flow_style=False) if \
        profiles else ''


# -- stamps in serialized messages --------------------------------------------------------------
def header_stamp_ns(data: bytes) -> int:
    """Stamp of a CDR message that starts with ``std_msgs/Header`` (or a ``Time``) [ns]."""
    sec, nanosec = struct.unpack_from('<iI', data, 4)
    return sec * 1_000_000_000 + nanosec


def labelled_array_stamp_ns(data: bytes) -> int:
    """``stamp_s`` (first element) of a CDR ``std_msgs/Float64MultiArray`` [ns]."""
    offset = 4
    (n_dims,) = struct.unpack_from('<I', data, offset)
    offset += 4
    for _ in range(n_dims):
        (length,) = struct.unpack_from('<I', data, offset)
        offset += 4 + length
        offset = 4 + ((offset - 4 + 3) & ~3)
        offset += 8  # size, stride
    offset += 4  # data_offset
    (count,) = struct.unpack_from('<I', data, offset)
    offset += 4
    if count == 0:
        raise ValueError('empty array')
    offset = 4 + ((offset - 4 + 7) & ~7)
    (stamp_s,) = struct.unpack_from('<d', data, offset)
    return round(stamp_s * 1e9)


#: How to find the stamp of a type's serialized messages (publish time of the record).
STAMP_READERS: dict[str, Callable[[bytes], int]] = {
    'rosgraph_msgs/msg/Clock': header_stamp_ns,
    'std_msgs/msg/Float64MultiArray': labelled_array_stamp_ns,
}
HEADER_TYPES = {'geometry_msgs/msg/PoseStamped', 'geometry_msgs/msg/TwistStamped',
                'geometry_msgs/msg/AccelStamped', 'geometry_msgs/msg/WrenchStamped',
                'diagnostic_msgs/msg/DiagnosticArray', 'sensor_msgs/msg/JointState',
                'rcl_interfaces/msg/ParameterEvent'}


def stamp_reader(type_name: str) -> Callable[[bytes], int] | None:
    if type_name in STAMP_READERS:
        return STAMP_READERS[type_name]
    if type_name in HEADER_TYPES or type_name.endswith('Stamped'):
        return header_stamp_ns
    return None


# -- writer -----------------------------------------------------------------------------------
@dataclass
class TopicRecord:
    name: str
    type_name: str
    channel_id: int
    qos: list = field(default_factory=list)
    type_hash: str = ''
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    stamp_of: Callable[[bytes], int] | None = None  #: reads a message's stamp (recorder)


def check_writable(bag_dir: Path, min_free_bytes: int = 64 * 1024 * 1024) -> None:
    """Fail now, naming the path, if a recording cannot be written there."""
    bag_dir = Path(bag_dir)
    if bag_dir.exists() and any(bag_dir.glob('*.mcap')):
        raise RecordingError(f'{bag_dir} already holds a recording; choose another directory')
    try:
        bag_dir.mkdir(parents=True, exist_ok=True)
        probe = bag_dir / '.write-probe'
        probe.write_bytes(b'0')
        probe.unlink()
    except OSError as err:
        raise RecordingError(f'cannot write the recording to {bag_dir}: {err.strerror}') from err
    free = shutil.disk_usage(bag_dir).free
    if free < min_free_bytes:
        raise RecordingError(f'only {free / 2**20:.1f} MiB free at {bag_dir}; the recording needs '
                             f'at least {min_free_bytes / 2**20:.0f} MiB')


class BagWriter:
    """Write one rosbag2 bag directory with a single MCAP file.

    Every write error (including a full disk) raises :class:`RecordingError` naming the path at
    the moment it happens; :meth:`close` finalizes the file (summary, indexes, statistics) and
    writes ``metadata.yaml``.
    """

    def __init__(self, bag_dir: Path, chunk_size: int = 1024 * 1024,
                 compression: str = 'zstd', check: bool = True,
                 opener: Callable[[Path], BinaryIO] = lambda p: open(p, 'wb')) -> None:
        self.bag_dir = Path(bag_dir)
        if check:
            check_writable(self.bag_dir)
        else:
            self.bag_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.bag_dir / f'{self.bag_dir.name}_0.mcap'
        kinds = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                 'none': CompressionType.NONE}
        if compression not in kinds:
            raise RecordingError(f'unknown compression {compression!r}; one of {list(kinds)}')
        try:
            self._stream: BinaryIO = opener(self.path)
        except OSError as err:
            raise RecordingError(f'cannot create {self.path}: {err.strerror}') from err
        self._writer = Writer(self._stream, chunk_size=chunk_size,
                              compression=kinds[compression], index_types=IndexType.ALL)
        self._guard(lambda: self._writer.start(profile='ros2', library='acc_stack rosbag2 mcap'))
        self._schemas: dict[str, int] = {}
        self.topics: dict[str, TopicRecord] = {}
        self.closed = False

    def _guard(self, action: Callable[[], Any]) -> Any:
        try:
            return action()
        except OSError as err:
            reason = 'disk full' if err.errno == errno.ENOSPC else err.strerror
            raise RecordingError(f'writing {self.path} failed: {reason}') from err

    def add_topic(self, name: str, type_name: str, qos_profiles: Sequence[dict] = (),
                  type_hash: str = '', definition: str | None = None) -> TopicRecord:
        """Register a channel (and its type's schema, once)."""
        if name in self.topics:
            return self.topics[name]
        if type_name not in self._schemas:
            text = definition if definition is not None else message_definition(type_name)
            self._schemas[type_name] = self._guard(lambda: self._writer.register_schema(
                name=type_name, encoding='ros2msg', data=text.encode('utf-8')))
        metadata = {'offered_qos_profiles': dump_qos(qos_profiles), 'topic_type_hash': type_hash}
        channel = self._guard(lambda: self._writer.register_channel(
            topic=name, message_encoding='cdr', schema_id=self._schemas[type_name],
            metadata=metadata))
        record = TopicRecord(name, type_name, channel, list(qos_profiles), type_hash)
        self.topics[name] = record
        return record

    def write(self, topic: TopicRecord, log_time_ns: int, publish_time_ns: int,
              data: bytes) -> None:
        """Append one serialized message."""
        topic.count += 1
        seq = topic.count
        self._guard(lambda: self._writer.add_message(topic.channel_id, log_time_ns, data,
                                                     publish_time_ns, seq))
        if topic.first_ns is None or log_time_ns < topic.first_ns:
            topic.first_ns = log_time_ns
        if topic.last_ns is None or log_time_ns > topic.last_ns:
            topic.last_ns = log_time_ns

    def add_metadata(self, name: str, values: dict[str, str]) -> None:
        """Write an MCAP metadata record (e.g. the parameters the drive ran with)."""
        self._guard(lambda: self._writer.add_metadata(name, values))

    def metadata(self) -> dict[str, Any]:
        """``rosbag2_bagfile_information`` of what was written so far."""
        return bag_metadata(self.path.name, self.topics.values())

    def close(self) -> dict[str, Any]:
        """Finalize the MCAP file and write ``metadata.yaml``; returns the metadata."""
        if self.closed:
            return self.metadata()
        info = self.metadata()
        serialized = yaml.safe_dump(info, sort_keys=False)
        self._guard(lambda: self._writer.add_metadata('rosbag2', {
            'serialized_metadata': serialized, 'ROS_DISTRO': ROS_DISTRO}))
        self._guard(self._writer.finish)
        self._guard(self._stream.close)
        write_metadata_yaml(self.bag_dir, info)
        self.closed = True
        return info


def bag_metadata(file_name: str, topics: Iterable[TopicRecord]) -> dict[str, Any]:
    topics = list(topics)
    firsts = [t.first_ns for t in topics if t.first_ns is not None]
    lasts = [t.last_ns for t in topics if t.last_ns is not None]
    start = min(firsts) if firsts else 0
    duration = (max(lasts) - start) if lasts else 0
    count = sum(t.count for t in topics)
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': t.name, 'type': t.type_name,
                                'serialization_format': 'cdr',
                                'offered_qos_profiles': list(t.qos),
                                'type_description_hash': t.type_hash},
             'message_count': t.count} for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}],
        'custom_data': None,
        'ros_distro': ROS_DISTRO,
    }


def write_metadata_yaml(bag_dir: Path, info: dict[str, Any]) -> None:
    text = yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False)
    try:
        (Path(bag_dir) / 'metadata.yaml').write_text(text, encoding='utf-8')
    except OSError as err:
        raise RecordingError(f'writing {bag_dir}/metadata.yaml failed: {err.strerror}') from err
