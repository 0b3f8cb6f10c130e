"""``acc-bag-recover``: turn the MCAP file of a killed recorder into a finalized recording.

A recorder stopped by SIGKILL leaves a file without summary, indexes or footer; every chunk it
had completed is whole.  This command reads the file record by record up to the first
incomplete one, keeps the schemas, channels and messages of the complete chunks, and writes them
into a new bag directory (finalized MCAP plus metadata.yaml).  It prints how many messages it
got back, per topic.

Usage: ``acc-bag-recover BROKEN.mcap OUT_DIR``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from acc_bringup.bag import BagWriter, RecordingError


def recover(broken: Path, out_dir: Path) -> dict[str, int]:
    """Copy the complete part of ``broken`` into the bag directory ``out_dir``.

    Returns the number of messages recovered per topic.
    """
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    writer = BagWriter(out_dir)
    records = {}
    complete = True
    with open(broken, 'rb') as handle:
        reader = StreamReader(handle, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    topic = records.get(channel.id)
                    if topic is None:
                        schema = schemas[channel.schema_id]
                        qos = yaml.safe_load(channel.metadata.get('offered_qos_profiles') or
                                             '[]') or []
                        topic = records[channel.id] = writer.add_topic(
                            channel.topic, schema.name, qos,
                            channel.metadata.get('topic_type_hash', ''),
                            definition=schema.data.decode('utf-8'))
                    writer.write(topic, record.log_time, record.publish_time, record.data)
        except RecordingError:
            raise
        except Exception:  # noqa: BLE001 - truncation shows up as several exception kinds
            complete = False
    writer.close()
    counts = {t.name: t.count for t in writer.topics.values()}
    counts['_complete_input'] = int(complete)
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
    except RecordingError as err:
        print(f'acc-bag-recover: {err}', file=sys.stderr)
        return 2
    complete = counts.pop('_complete_input')
    total = sum(counts.values())
    print(f'recovered {total} messages on {len(counts)} topics into {args.out}'
          + ('' if complete else ' (the input ended in an incomplete record, as expected after '
             'a kill)'))
    for topic, count in sorted(counts.items()):
        print(f'  {topic:28s} {count}')
    return 0 if total else 1


if __name__ == '__main__':
    sys.exit(main())
