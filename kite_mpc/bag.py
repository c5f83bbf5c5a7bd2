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
MCAP bags as rosbag2 writes them, without rclpy: schemas, writer, a reader that survives a kill.

Layout (matched to rosbag2 0.26, ROS 2 Jazzy, ``rosbag2_storage_mcap/src/mcap_storage.cpp``
and ``rosbag2_cpp/.../local_message_definition_source.cpp``):

* profile ``ros2``; one Schema per message type, named ``pkg/msg/Type``, encoding
  ``ros2msg``, its data the *complete* message definition: the type's ``.msg`` text, then
  for every type it uses (depth first, each once, in sorted order per file) a line of 80
  ``=``, a line ``MSG: pkg/Type`` and that type's text -- generated here from the installed
  ``share/<pkg>/msg/*.msg`` files exactly as rosbag2 does (:func:`message_definition`);
* one Channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (the
  YAML rosbag2 0.26 writes, metadata version 9) and ``topic_type_hash`` (RIHS01, from the
  installed ``.json`` type description);
* Message records: log_time = the receive time, publish_time = the header stamp (the
  receive time for a message without a header), sequence 0;
* chunked, uncompressed, no chunk CRC (rosbag2's defaults); a chunk is closed and the file
  flushed at least every ``flush_period`` (0.5 s) of wall time, so a process killed with
  SIGKILL leaves a bag whose complete chunks all read back (:func:`read_messages` stops at
  the cut). ``close()`` writes the summary (statistics, chunk indexes) that
  ``ros2 bag info`` needs; a killed bag gets it back from :func:`kite_mpc.bag_folder.recover`
  (or ``mcap recover``);
* a path without ``.mcap``: a rosbag2 folder (``NAME/NAME_0.mcap`` + ``metadata.yaml``,
  :mod:`kite_mpc.bag_folder`).
"""

from dataclasses import dataclass
import functools
import json
import os
import re
import struct
import sys
import time
from typing import Dict, Iterable, Iterator, Optional

#: the package's topics (relative names, as the nodes publish them) and their types
TOPICS = {
    'kite_state': 'sensor_msgs/msg/JointState',
    'kite_state_true': 'sensor_msgs/msg/JointState',
    'kite_state_estimate': 'sensor_msgs/msg/JointState',
    'guidance': 'sensor_msgs/msg/JointState',
    'roll_cmd': 'std_msgs/msg/Float64',
    'mpc_prediction': 'nav_msgs/msg/Path',
    'mpc_decision': 'diagnostic_msgs/msg/DiagnosticArray',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    'reference_path': 'nav_msgs/msg/Path',
}
#: rosbag2 version whose MCAP layout this module writes
ROSBAG2_VERSION = '0.26 (ROS 2 Jazzy)'
#: [s] longest wall time between two flushes (a closed chunk on disk)
FLUSH_PERIOD = 0.5
#: [B] chunk size rosbag2 uses by default (mcap C++ writer's default)
CHUNK_SIZE = 768 * 1024
#: rosbag2's Duration of "infinite" (RMW_DURATION_INFINITE) in its QoS YAML
_INFINITE = (9223372036, 854775807)
_DELIMITER = '=' * 80 + '\n'
#: the first bytes of every MCAP file
MCAP_MAGIC = b'\x89MCAP0\r\n'
# field types of a .msg file, as rosbag2's MSG_FIELD_TYPE_REGEX matches them
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
               'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'}


class BagError(ValueError):
    """A bag that cannot be written or read (the message says which and why)."""


# --------------------------------------------------------------------------- schemas

def _share_dirs(package):
    """Return the candidate share/<package> folders (ament index first, then prefixes)."""
    found = []
    try:
        from ament_index_python.packages import get_package_share_directory
        found.append(get_package_share_directory(package))
    except Exception:  # noqa: BLE001 - not in the ament index: look in the prefixes
        pass
    prefixes = os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) + [sys.prefix]
    found += [os.path.join(p, 'share', package) for p in prefixes if p]
    return found


def _interface_file(type_name, extension):
    """Return the installed share/<pkg>/msg/<Type><extension> of ``pkg/msg/Type``."""
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise BagError(f'message type {type_name!r} is not pkg/msg/Type')
    package, folder, name = parts
    for share in _share_dirs(package):
        candidate = os.path.join(share, folder, name + extension)
        if os.path.isfile(candidate):
            return candidate
    raise BagError(f'no {name}{extension} of {package} installed (looked in the ament index '
                   f'and {sys.prefix}/share): cannot write the schema of {type_name}')


def _dependencies(text, package):
    """Return the message types a .msg text uses, sorted, as rosbag2 names them."""
    deps = set()
    for match in _FIELD_TYPE.finditer(text):
        kind = match.group(1)
        if kind in _PRIMITIVES:
            continue
        deps.add(kind if '/' in kind else f'{package}/{kind}')
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def _msg_text(type_name):
    with open(_interface_file(type_name, '.msg'), encoding='utf-8') as handle:
        return handle.read()


@functools.lru_cache(maxsize=None)
def message_definition(type_name):
    """
    Return the complete ros2msg definition of ``pkg/msg/Type`` as rosbag2 0.26 writes it.

    The type's .msg text; then, depth first, each type it depends on not seen before
    (rosbag2 keeps a std::set per file: sorted), each after a newline, a line of 80 '='
    and a line ``MSG: pkg/Type``.
    """
    seen = set()

    def append(name):
        text = _msg_text(name)
        out = text
        for dep in _dependencies(text, name.split('/')[0]):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + _DELIMITER + f'MSG: {dep}\n' + append(dep)
        return out
    return append(type_name)


@functools.lru_cache(maxsize=None)
def type_hash(type_name):
    """Return the RIHS01 type hash of ``pkg/msg/Type`` from its installed .json ('' if none)."""
    try:
        with open(_interface_file(type_name, '.json'), encoding='utf-8') as handle:
            hashes = json.load(handle).get('type_hashes', [])
    except (BagError, OSError, ValueError):
        return ''
    full = type_name if type_name.count('/') == 2 else type_name.replace('/', '/msg/', 1)
    return next((h['hash_string'] for h in hashes if h.get('type_name') == full), '')


def qos_yaml(reliability='reliable', durability='volatile', history='keep_last', depth=10):
    """Return ``offered_qos_profiles`` of one publisher as rosbag2 0.26 serialises it."""
    inf = f'\n    sec: {_INFINITE[0]}\n    nsec: {_INFINITE[1]}'
    return (f'- history: {history}\n  depth: {int(depth)}\n  reliability: {reliability}\n'
            f'  durability: {durability}\n  deadline:{inf}\n  lifespan:{inf}\n'
            f'  liveliness: automatic\n  liveliness_lease_duration:{inf}\n'
            '  avoid_ros_namespace_conventions: false')


# --------------------------------------------------------------------------- writing

def header_stamp_ns(cdr):
    """Return the header stamp [ns] of a CDR message that starts with std_msgs/Header."""
    if len(cdr) < 12:
        return None
    order = '<' if cdr[1] & 1 else '>'
    sec, nsec = struct.unpack_from(order + 'iI', cdr, 4)
    return sec * 1_000_000_000 + nsec


def _has_header(type_name):
    """Return whether the type's first field is a std_msgs/Header (its stamp: publish_time)."""
    for line in _msg_text(type_name).split('\n'):
        line = line.strip()
        if line and not line.startswith('#'):
            return line.split()[0] in ('std_msgs/Header', 'Header')
    return False


class BagWriter:
    """
    Write an MCAP bag with the ROS 2 profile, flushed at least every ``flush_period``.

    ``add_topic`` registers a channel (and its type's schema once); ``write_cdr`` takes a
    serialised message (an rclpy raw subscription's bytes), ``write`` a dict or object
    with the message's fields (encoded with mcap-ros2-support's CDR encoder). Not
    thread-safe: one thread writes (the recorder node's executor).
    """

    def __init__(self, path, flush_period=FLUSH_PERIOD, chunk_size=CHUNK_SIZE,
                 metadata: Optional[Dict[str, Dict[str, str]]] = None):
        from mcap.writer import CompressionType, Writer
        import mcap
        from kite_mpc import bag_folder
        # a path without .mcap: a rosbag2 folder, NAME/NAME_0.mcap + metadata.yaml
        self.folder = str(path) if bag_folder.is_folder_path(path) else None
        try:
            if self.folder is not None:
                os.makedirs(self.folder, exist_ok=True)
                path = os.path.join(self.folder, os.path.basename(
                    os.path.normpath(self.folder)) + bag_folder.SPLIT)
            self._file = open(path, 'wb')
        except OSError as exc:
            raise BagError(f'cannot write the bag {path!r}: {exc}') from exc
        self.path = str(path)
        self.counts: Dict[str, int] = {}
        self._times = [None, 0]            # first and last log time [ns]
        self._writer = Writer(self._file, chunk_size=int(chunk_size),
                              compression=CompressionType.NONE, enable_crcs=False)
        self._writer.start(profile='ros2', library=f'kite_mpc; python mcap {mcap.__version__}')
        self._flush_period = float(flush_period)
        self._last_flush = time.monotonic()
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._header: Dict[str, bool] = {}
        self._types: Dict[str, str] = {}
        self._qos: Dict[str, str] = {}
        self._encoders = {}
        self.count = 0
        for name, values in (metadata or {}).items():
            self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})

    def add_topic(self, topic, type_name, qos=None):
        """Register ``topic`` of ``type_name`` (offered QoS YAML ``qos``); return its id."""
        if topic in self._channels:
            return self._channels[topic]
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                type_name, 'ros2msg', message_definition(type_name).encode())
            self._header[type_name] = _has_header(type_name)
        self._qos[topic] = qos if qos is not None else qos_yaml()
        channel = self._writer.register_channel(
            topic, 'cdr', self._schemas[type_name],
            {'offered_qos_profiles': self._qos[topic], 'topic_type_hash': type_hash(type_name)})
        self._channels[topic] = channel
        self._header[topic] = self._header[type_name]
        self._types[topic] = type_name
        return channel

    def write_cdr(self, topic, data, log_time_ns, publish_time_ns=None):
        """Write one serialised message; publish_time defaults to its header stamp."""
        if publish_time_ns is None:
            stamp = header_stamp_ns(data) if self._header[topic] else None
            publish_time_ns = log_time_ns if stamp is None else stamp
        self._writer.add_message(self._channels[topic], int(log_time_ns), bytes(data),
                                 int(publish_time_ns))
        self.count += 1
        self.counts[topic] = self.counts.get(topic, 0) + 1
        first = self._times[0]
        self._times = [int(log_time_ns) if first is None else min(first, int(log_time_ns)),
                       max(self._times[1], int(log_time_ns))]
        if time.monotonic() - self._last_flush >= self._flush_period:
            self.flush()

    def write(self, topic, message, log_time_ns, publish_time_ns=None):
        """Write a message given as a dict (or object) of its fields."""
        type_name = self._types[topic]
        encoder = self._encoders.get(type_name)
        if encoder is None:
            # the encoder mcap_ros2.writer.Writer uses, built from the same schema text
            from mcap_ros2._dynamic import serialize_dynamic
            encoder = serialize_dynamic(type_name, message_definition(type_name))[type_name]
            self._encoders[type_name] = encoder
        self.write_cdr(topic, encoder(message), log_time_ns, publish_time_ns)

    def flush(self):
        """Close the chunk under way and flush the file (no fsync)."""
        self._writer.flush()
        self._last_flush = time.monotonic()

    def flush_due(self):
        """Flush if the last flush is older than flush_period (for a timer)."""
        if time.monotonic() - self._last_flush >= self._flush_period:
            self.flush()

    def close(self):
        """Write the summary (and a folder's metadata.yaml), close the file (idempotent)."""
        if self._file is not None:
            self._writer.finish()
            self._file.close()
            self._file = None
            if self.folder is not None:
                from kite_mpc import bag_folder
                topics = {t: (self._types[t], self._qos[t], type_hash(self._types[t]))
                          for t in self._channels}
                bag_folder.write_metadata(self.folder, os.path.basename(self.path), topics,
                                          self.counts, self._times[0] or 0, self._times[1])


# --------------------------------------------------------------------------- helpers for dicts

def stamp_dict(ns):
    """Return builtin_interfaces/Time fields of ``ns`` [ns]."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {'sec': sec, 'nanosec': nsec}


def joint_state_dict(stamp_ns, names, position, velocity=(), effort=(), frame='ground'):
    """Return a sensor_msgs/JointState as a dict."""
    return {'header': {'stamp': stamp_dict(stamp_ns), 'frame_id': frame},
            'name': list(names), 'position': [float(x) for x in position],
            'velocity': [float(x) for x in velocity], 'effort': [float(x) for x in effort]}


def diagnostic_dict(stamp_ns, name, level, message, values):
    """Return a diagnostic_msgs/DiagnosticArray of one status as a dict."""
    return {'header': {'stamp': stamp_dict(stamp_ns), 'frame_id': ''},
            'status': [{'level': int(level), 'name': name, 'message': message,
                        'hardware_id': '',
                        'values': [{'key': str(k), 'value': str(v)} for k, v in values.items()]}]}


# --------------------------------------------------------------------------- reading

@dataclass(frozen=True)
class BagMessage:
    """One decoded message of a bag."""

    topic: str          # [-] channel topic as recorded (e.g. '/kite1/kite_state')
    log_time: int       # [ns] receive time
    publish_time: int   # [ns] header stamp (or send time)
    message: object     # [-] decoded message (attributes as the ROS message's fields)


@dataclass
class ReadResult:
    """What :func:`read_messages` found besides the messages."""

    truncated: bool = False      # the file ends without its footer (a killed recorder)
    topics: Dict[str, str] = None  # topic -> type of every channel seen
    metadata: Dict[str, Dict[str, str]] = None  # metadata records by name


class _Fields:
    """A decoded message: its fields as attributes (what mcap_ros2's decoder gives too)."""

    def __init__(self, **fields):
        self.__dict__.update(fields)

    def __repr__(self):
        return '(' + ', '.join(f'{k}={v!r}' for k, v in self.__dict__.items()) + ')'


def _string(data, pos, order):
    """Return (the CDR string at ``pos`` (4-aligned first), the position after it)."""
    pos = (pos + 3) & ~3
    n = struct.unpack_from(order + 'I', data, pos)[0]
    pos += 4
    return data[pos:pos + max(n - 1, 0)].decode('utf-8', 'replace'), pos + n


def _count(data, pos, order):
    """Return (the sequence length at ``pos`` (4-aligned first), the position after it)."""
    pos = (pos + 3) & ~3
    return struct.unpack_from(order + 'I', data, pos)[0], pos + 4


def _sequence(data, pos, order, element):
    """Return (the sequence at ``pos`` of ``element(data, pos, order)`` items, the end)."""
    count, pos = _count(data, pos, order)
    out = []
    for _ in range(count):
        item, pos = element(data, pos, order)
        out.append(item)
    return out, pos


def _strings(data, pos, order):
    return _sequence(data, pos, order, _string)


def _doubles(data, pos, order):
    count, pos = _count(data, pos, order)
    if count:
        pos += (-(pos - 4)) % 8           # 8-aligned after the encapsulation header
    return list(struct.unpack_from(f'{order}{count}d', data, pos)), pos + 8 * count


def _header(data, order):
    sec, nsec = struct.unpack_from(order + 'iI', data, 4)
    frame, pos = _string(data, 12, order)
    return _Fields(stamp=_Fields(sec=sec, nanosec=nsec), frame_id=frame), pos


def _order(data):
    return '<' if data[1] & 1 else '>'


def _joint_state(data):
    order = _order(data)
    header, pos = _header(data, order)
    name, pos = _strings(data, pos, order)
    position, pos = _doubles(data, pos, order)
    velocity, pos = _doubles(data, pos, order)
    effort, pos = _doubles(data, pos, order)
    return _Fields(header=header, name=name, position=position, velocity=velocity,
                   effort=effort)


def _float64(data):
    return _Fields(data=struct.unpack_from(_order(data) + 'd', data, 4)[0])


def _key_value(data, pos, order):
    key, pos = _string(data, pos, order)
    value, pos = _string(data, pos, order)
    return _Fields(key=key, value=value), pos


def _status(data, pos, order):
    level = data[pos]
    name, pos = _string(data, pos + 1, order)
    message, pos = _string(data, pos, order)
    hardware, pos = _string(data, pos, order)
    values, pos = _sequence(data, pos, order, _key_value)
    return _Fields(level=level, name=name, message=message, hardware_id=hardware,
                   values=values), pos


def _diagnostic_array(data):
    order = _order(data)
    header, pos = _header(data, order)
    status, _ = _sequence(data, pos, order, _status)
    return _Fields(header=header, status=status)


#: decoders of the types read in bulk (the same fields as mcap_ros2's, 5-10x faster);
#: used only when the bag's schema is the installed definition
FAST_DECODERS = {'sensor_msgs/msg/JointState': _joint_state,
                 'std_msgs/msg/Float64': _float64,
                 'diagnostic_msgs/msg/DiagnosticArray': _diagnostic_array}


def _decoder(factory, channel, schema):
    """Return the decoder of a channel: the fast one for the package's types, else mcap_ros2."""
    fast = FAST_DECODERS.get(schema.name)
    if fast is not None and channel.message_encoding == 'cdr':
        try:
            if schema.data.decode() == message_definition(schema.name):
                return fast
        except (BagError, UnicodeDecodeError):
            pass
    return factory.decoder_for(channel.message_encoding, schema)


_SCHEMA, _CHANNEL, _MESSAGE = 0x03, 0x04, 0x05   # MCAP opcodes


def _chunk_records(chunk, wanted_channels):
    """
    Yield the records of an uncompressed chunk: the wanted messages as tuples.

    (channel_id, log_time, publish_time, data) for a Message on ``wanted_channels`` (read
    in place, the others skipped unread), the parsed record for a Schema or a Channel.
    """
    from io import BytesIO
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Schema
    data = chunk.data
    pos, end = 0, len(data)
    unpack = struct.unpack_from
    while pos + 9 <= end:
        opcode, length = unpack('<BQ', data, pos)
        body = pos + 9
        if opcode == _MESSAGE and body + 22 <= end:
            channel = unpack('<H', data, body)[0]
            if channel in wanted_channels:
                log_time, publish_time = unpack('<QQ', data, body + 6)
                yield channel, log_time, publish_time, data[body + 22:body + length]
        elif opcode in (_SCHEMA, _CHANNEL):
            kind = Schema if opcode == _SCHEMA else Channel
            yield kind.read(ReadDataStream(BytesIO(data[body:body + length])))
        pos = body + length


def topic_matches(recorded, wanted):
    """Return whether a recorded topic name is the package's ``wanted`` (any namespace)."""
    if wanted.startswith('/'):
        return recorded == wanted
    return recorded == wanted or recorded.endswith('/' + wanted)


def read_messages(path, topics: Optional[Iterable[str]] = None,
                  result: Optional[ReadResult] = None) -> Iterator[BagMessage]:
    """
    Yield the messages of an MCAP bag in file order, decoded (only ``topics``, if given).

    Reads the file as a stream, so a bag cut short (SIGKILL, full disk) yields every
    complete chunk and sets ``result.truncated``; channels named ``ns/.../topic`` match
    ``topic`` (:func:`topic_matches`). Raises BagError for a file that is not MCAP.
    """
    from mcap.exceptions import InvalidMagic
    from mcap.records import Channel, Chunk, Message, Metadata, Schema
    from mcap.stream_reader import breakup_chunk
    from mcap_ros2.decoder import DecoderFactory
    result = result if result is not None else ReadResult()
    result.topics, result.metadata = {}, {}
    wanted = list(topics) if topics is not None else None
    from kite_mpc.bag_folder import storage_file, stream_records
    try:
        handle = open(storage_file(path), 'rb')
    except OSError as exc:
        raise BagError(f'cannot read {path!r}: {exc}') from exc
    factory = DecoderFactory()
    schemas, channels, decoders = {}, {}, {}

    def message(channel_id, log_time, publish_time, data):
        return BagMessage(channels[channel_id], log_time, publish_time,
                          decoders[channel_id](data))
    with handle:
        if handle.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise BagError(f'{path}: not an MCAP file (no MCAP magic at its start)')
        handle.seek(0)

        def cut(_):   # a cut file: every complete chunk, then truncated
            result.truncated = True
        try:
            for record in stream_records(handle, cut, fatal=(InvalidMagic,)):
                if isinstance(record, Chunk):
                    # uncompressed (rosbag2's default): messages read in place, unwanted skipped
                    inner = _chunk_records(record, decoders) if record.compression == '' \
                        else breakup_chunk(record)
                else:
                    inner = (record,)
                for record in inner:
                    if isinstance(record, tuple):
                        yield message(*record)
                    elif isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        keep = wanted is None or any(topic_matches(record.topic, w)
                                                     for w in wanted)
                        schema = schemas.get(record.schema_id)
                        result.topics[record.topic] = schema.name if schema else ''
                        if keep and schema is not None:
                            decode = _decoder(factory, record, schema)
                            if decode is not None:
                                channels[record.id] = record.topic
                                decoders[record.id] = decode
                    elif isinstance(record, Metadata):
                        result.metadata[record.name] = dict(record.metadata)
                    elif isinstance(record, Message) and record.channel_id in decoders:
                        yield message(record.channel_id, record.log_time, record.publish_time,
                                      record.data)
        except InvalidMagic as exc:
            raise BagError(f'{path}: not an MCAP file ({exc})') from exc
