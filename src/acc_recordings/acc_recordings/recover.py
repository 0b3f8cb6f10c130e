"""``acc-bag-recover``: turn the MCAP file of a killed recorder into a finalized recording.

A recorder stopped by SIGKILL leaves a file without summary, indexes or footer; every chunk it
had completed is whole.  This command reads the file record by record up to the first
incomplete one, keeps the schemas, channels and messages of the complete chunks, and writes them
into a new bag directory (finalized MCAP plus metadata.yaml).  A chunk that is damaged (it does
not decompress, or fails its CRC) is skipped and counted, and the chunks after it are kept.  It
prints how many messages it got back, per topic.  A file that is not MCAP at all is refused in
one line (exit 2).

Usage: ``acc-bag-recover BROKEN.mcap OUT_DIR``
"""

from __future__ import annotations

import argparse
import io
import struct
import sys
from pathlib import Path

import yaml
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from acc_recordings.bag import BagWriter, RecordingError


MAGIC = b'\x89MCAP0\r\n'
_KEPT = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK)


def _records(data: bytes):
    """``(opcode, record bytes)`` of the data section's top-level records, up to the first that
    is incomplete (a kill) or the end of the data; the last item is ``(None, reason)``."""
    pos = len(MAGIC)
    while pos + 9 <= len(data):
        opcode = data[pos]
        (length,) = struct.unpack_from('<Q', data, pos + 1)
        end = pos + 9 + length
        if end > len(data):
            yield None, 'an incomplete record at the end'
            return
        if opcode == Opcode.DATA_END:
            yield None, ''
            return
        yield opcode, data[pos:end]
        pos = end
    yield None, 'an incomplete record at the end' if pos < len(data) else 'no end of data'


def _inner_records(record: bytes) -> list:
    """The records of one top-level record (a chunk's, CRC checked); the stream reader ends a
    stream with EndOfFile, which is the end here once the record is read whole."""
    buffer = io.BytesIO(record)
    out = []
    try:
        for item in StreamReader(buffer, skip_magic=True, validate_crcs=True).records:
            out.append(item)
    except EndOfFile:
        if buffer.tell() != len(record):
            raise
    return out


def recover(broken: Path, out_dir: Path) -> dict[str, int]:
    """Copy the intact part of ``broken`` into the bag directory ``out_dir``.

    Returns the number of messages recovered per topic, and under ``_complete_input`` whether
    the input had its end of data, under ``_corrupt_chunks`` how many chunks were skipped.
    """
    data = broken.read_bytes()
    if not data.startswith(MAGIC):
        raise RecordingError(f'{broken} is not an MCAP file (no MCAP magic at its start)')
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    writer = BagWriter(out_dir)
    topics: dict = {}
    corrupt = 0
    end = ''
    for opcode, record in _records(data):
        if opcode is None:
            end = record
            break
        if opcode not in _KEPT:
            continue
        try:  # the whole record first: a damaged chunk gives nothing, not half of itself
            inner = _inner_records(record)
        except Exception:  # noqa: BLE001 - zstd, lz4, CRC and record errors of a bad chunk
            corrupt += 1
            continue
        for item in inner:
            if isinstance(item, Schema):
                schemas[item.id] = item
            elif isinstance(item, Channel):
                channels[item.id] = item
            elif isinstance(item, Message) and item.channel_id in channels:
                channel = channels[item.channel_id]
                topic = topics.get(channel.id)
                if topic is None:
                    schema = schemas[channel.schema_id]
                    qos = yaml.safe_load(channel.metadata.get('offered_qos_profiles') or
                                         '[]') or []
                    topic = topics[channel.id] = writer.add_topic(
                        channel.topic, schema.name, qos,
                        channel.metadata.get('topic_type_hash', ''),
                        definition=schema.data.decode('utf-8'))
                writer.write(topic, item.log_time, item.publish_time, item.data)
    writer.close()
    counts = {t.name: t.count for t in writer.topics.values()}
    counts['_complete_input'] = int(not end)
    counts['_corrupt_chunks'] = corrupt
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='acc-bag-recover', description=__doc__.splitlines()[0])
    parser.add_argument('broken', type=Path, help='MCAP file of the killed recorder')
    parser.add_argument('out', type=Path, help='bag directory to create')
    args = parser.parse_args(argv)
    if not args.broken.is_file():
        print(f'acc-bag-recover: no file {args.broken}', file=sys.stderr)
        return 2
    try:
        counts = recover(args.broken, args.out)
    except (RecordingError, OSError) as err:
        print(f'acc-bag-recover: {err}', file=sys.stderr)
        return 2
    complete = counts.pop('_complete_input')
    corrupt = counts.pop('_corrupt_chunks')
    total = sum(counts.values())
    print(f'recovered {total} messages on {len(counts)} topics into {args.out}'
          + ('' if complete else ' (the input ended in an incomplete record, as expected after '
             'a kill)')
          + (f'; {corrupt} damaged chunk{"s" if corrupt != 1 else ""} skipped' if corrupt
             else ''))
    for topic, count in sorted(counts.items()):
        print(f'  {topic:28s} {count}')
    return 0 if total else 1


if __name__ == '__main__':
    sys.exit(main())
