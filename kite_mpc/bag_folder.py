# Copyright 2026 kite_mpc developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
rosbag2 folders and the recovery of a killed bag.

A ``bag_file`` without the ``.mcap`` suffix is a *rosbag2 folder*, as ``ros2 bag record -o
NAME`` writes it: ``NAME/NAME_0.mcap`` and, at close, ``NAME/metadata.yaml`` (version 9:
the topics with their type, offered QoS and type hash, message counts, start and
duration; :func:`write_metadata`). A bag killed before its close (no summary, and in a
folder no metadata.yaml) still reads with the package's reader; :func:`recover` gives it
what other readers (rosbags, ``ros2 bag info``) need: a copy of its complete chunks with
the summary, and the folder's metadata.yaml::

    python3 -m kite_mpc.bag_folder recover killed.mcap fixed.mcap
    python3 -m kite_mpc.bag_folder recover killed_folder
"""

import os
import struct
import sys

import yaml

#: the storage file of a folder: NAME/NAME_0.mcap
SPLIT = '_0.mcap'


def is_folder_path(path):
    """Return whether ``path`` names a rosbag2 folder (a directory, or no .mcap suffix)."""
    path = str(path)
    return os.path.isdir(path) or not path.endswith('.mcap')


def storage_file(path):
    """Return the MCAP file of a bag: ``path`` itself, or the folder's first ``.mcap``."""
    path = str(path)
    if not os.path.isdir(path):
        return path
    files = sorted(f for f in os.listdir(path) if f.endswith('.mcap'))
    return os.path.join(path, files[0]) if files else os.path.join(
        path, os.path.basename(os.path.normpath(path)) + SPLIT)


def write_metadata(folder, mcap_name, topics, counts, start_ns, end_ns):
    """
    Write ``folder/metadata.yaml`` as rosbag2 0.26 does (version 9).

    ``topics``: topic -> (type, offered QoS YAML text, type hash); ``counts``: topic ->
    messages; ``start_ns``/``end_ns``: the first and last log time.
    """
    total = int(sum(counts.values()))
    start = int(start_ns) if total else 0
    duration = max(0, int(end_ns) - start) if total else 0
    entries = []
    for topic, (type_name, qos, digest) in topics.items():
        entries.append({'topic_metadata': {
            'name': topic, 'type': type_name, 'serialization_format': 'cdr',
            'offered_qos_profiles': yaml.safe_load(qos) or [],
            'type_description_hash': digest}, 'message_count': int(counts.get(topic, 0))})
    info = {'version': 9, 'storage_identifier': 'mcap', 'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start}, 'message_count': total,
            'topics_with_message_count': entries, 'compression_format': '',
            'compression_mode': '', 'relative_file_paths': [mcap_name],
            'files': [{'path': mcap_name, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': total}],
            'custom_data': None, 'ros_distro': 'jazzy'}
    tmp = os.path.join(folder, 'metadata.yaml.tmp')
    with open(tmp, 'w') as handle:
        yaml.safe_dump({'rosbag2_bagfile_information': info}, handle, sort_keys=False)
    os.replace(tmp, os.path.join(folder, 'metadata.yaml'))


def stream_records(handle, on_cut=None, fatal=()):
    """
    Yield the top-level records of an open MCAP file in order, until its end or a cut.

    A file cut short (SIGKILL, full disk) ends at its last complete record, after
    ``on_cut(exception)`` (None: quietly); the exception types in ``fatal`` propagate.
    One walk for :func:`kite_mpc.bag.read_messages` and :func:`recover`.
    """
    from mcap.exceptions import EndOfFile, McapError
    from mcap.stream_reader import StreamReader
    records = StreamReader(handle, validate_crcs=False, emit_chunks=True).records
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except fatal:
            raise
        except (EndOfFile, struct.error, McapError, ValueError, EOFError) as exc:
            if on_cut is not None:
                on_cut(exc)
            return
        yield record


def _records(path):
    """Yield the complete records of an MCAP file (chunks opened) until its end or a cut."""
    from mcap.records import Chunk
    from mcap.stream_reader import breakup_chunk
    with open(path, 'rb') as handle:
        for record in stream_records(handle):
            yield from (breakup_chunk(record) if isinstance(record, Chunk) else (record,))


def recover(path_in, path_out=None):
    """
    Rewrite a bag cut short (killed recording) with its summary; return the messages kept.

    A file: the complete chunks of ``path_in`` into ``path_out`` (required), the schemas,
    channels and metadata records as written, then the summary. A folder: its storage
    file recovered in place (through a temporary copy) and its metadata.yaml written.
    """
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.writer import CompressionType, Writer
    folder = os.path.isdir(str(path_in))
    source = storage_file(path_in)
    target = path_out if not folder else source + '.recovered'
    if target is None:
        raise ValueError('recover: name the file to write (path_out)')
    schemas, names, channels, ids = {}, {}, {}, {}
    counts, first, last = {}, None, 0
    with open(target, 'wb') as handle:
        writer = Writer(handle, compression=CompressionType.NONE, enable_crcs=False)
        writer.start(profile='ros2', library='kite_mpc recover')
        for r in _records(source):
            if isinstance(r, Schema):
                schemas[r.id] = writer.register_schema(r.name, r.encoding, r.data)
                names[r.id] = r.name
            elif isinstance(r, Channel) and r.schema_id in schemas:
                ids[r.id] = writer.register_channel(r.topic, r.message_encoding,
                                                    schemas[r.schema_id], dict(r.metadata))
                channels[r.id] = r
            elif isinstance(r, Metadata):
                writer.add_metadata(r.name, dict(r.metadata))
            elif isinstance(r, Message) and r.channel_id in ids:
                writer.add_message(ids[r.channel_id], r.log_time, r.data, r.publish_time,
                                   r.sequence)
                topic = channels[r.channel_id].topic
                counts[topic] = counts.get(topic, 0) + 1
                first = r.log_time if first is None else min(first, r.log_time)
                last = max(last, r.log_time)
        writer.finish()
    if folder:
        os.replace(target, source)
        topics = {c.topic: (names[c.schema_id], c.metadata.get('offered_qos_profiles', ''),
                            c.metadata.get('topic_type_hash', '')) for c in channels.values()}
        write_metadata(str(path_in), os.path.basename(source), topics, counts, first or 0,
                       last)
    return int(sum(counts.values()))


def main(argv=None):
    """``python3 -m kite_mpc.bag_folder recover IN [OUT]``; return the exit code."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (2, 3) or argv[0] != 'recover' or \
            (len(argv) == 2 and not os.path.isdir(argv[1])):
        print('usage: python3 -m kite_mpc.bag_folder recover IN.mcap OUT.mcap | FOLDER',
              file=sys.stderr)
        return 2
    kept = recover(*argv[1:])
    print(f'recover: {kept} messages')
    return 0


if __name__ == '__main__':
    sys.exit(main())
