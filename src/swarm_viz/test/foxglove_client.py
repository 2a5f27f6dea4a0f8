"""A Foxglove WebSocket client for the tests: subscribes by topic, decodes what arrives.

It speaks the protocol as foxglove-sdk serves it (subprotocol ``foxglove.sdk.v1``, the
``foxglove.websocket.v1`` messages under the SDK's name): reads ``serverInfo`` and
``advertise``, sends ``subscribe``, receives binary Message Data frames (opcode 1, uint32
subscription id, uint64 receive time, payload). JSON payloads are parsed; protobuf payloads
are decoded with the FileDescriptorSet the server advertises (a small decoder of the
protobuf wire format below, independent of the SDK's encoder).
"""

from __future__ import annotations

import base64
import collections
import json
import struct
import threading
import time

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = 'foxglove.sdk.v1'
_MESSAGE_DATA = 1

# descriptor.proto field types
_DOUBLE, _FLOAT, _INT64, _UINT64, _INT32, _FIXED64, _FIXED32, _BOOL, _STRING = range(1, 10)
_MESSAGE, _BYTES, _UINT32, _ENUM, _SFIXED32, _SFIXED64, _SINT32, _SINT64 = range(11, 19)
_REPEATED = 3
_VARINT_TYPES = {_INT64, _UINT64, _INT32, _BOOL, _UINT32, _ENUM, _SINT32, _SINT64}
_FIXED = {_DOUBLE: '<d', _FLOAT: '<f', _FIXED64: '<Q', _FIXED32: '<I', _SFIXED32: '<i',
          _SFIXED64: '<q'}


def _varint(data, position):
    value = shift = 0
    while True:
        byte = data[position]
        position += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, position
        shift += 7


def wire_fields(data):
    """Yield (field number, wire type, raw value) of a protobuf message."""
    position = 0
    while position < len(data):
        key, position = _varint(data, position)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, position = _varint(data, position)
        elif wire == 1:
            value, position = data[position:position + 8], position + 8
        elif wire == 2:
            length, position = _varint(data, position)
            value, position = data[position:position + length], position + length
        elif wire == 5:
            value, position = data[position:position + 4], position + 4
        else:
            raise ValueError(f'wire type {wire} of field {number} is not supported')
        yield number, wire, value


def _varint_value(kind, value):
    if kind in (_SINT32, _SINT64):
        return (value >> 1) ^ -(value & 1)
    if kind == _BOOL:
        return bool(value)
    if kind in (_INT32, _INT64, _ENUM) and value >= 1 << 63:
        return value - (1 << 64)
    return value


class ProtobufSchema:
    """Decoder of the messages of one FileDescriptorSet (as a server advertises it)."""

    def __init__(self, descriptor_set):
        self.messages = {}
        for number, _, file_bytes in wire_fields(descriptor_set):
            if number == 1:
                self._add_file(file_bytes)

    def _add_file(self, data):
        package, types = '', []
        for number, _, value in wire_fields(data):
            if number == 2:
                package = value.decode()
            elif number == 4:
                types.append(value)
        for message in types:
            self._add_message(f'.{package}' if package else '', message)

    def _add_message(self, scope, data):
        name, fields, nested = '', {}, []
        for number, _, value in wire_fields(data):
            if number == 1:
                name = value.decode()
            elif number == 2:
                field = {1: '', 3: 0, 4: 1, 5: 0, 6: ''}
                for f_number, _, f_value in wire_fields(value):
                    if f_number in (1, 6):
                        field[f_number] = f_value.decode()
                    elif f_number in (3, 4, 5):
                        field[f_number] = f_value
                fields[field[3]] = (field[1], field[5], field[4] == _REPEATED, field[6])
            elif number == 3:
                nested.append(value)
        full = f'{scope}.{name}'
        self.messages[full] = fields
        for message in nested:
            self._add_message(full, message)

    def decode(self, name, data):
        """Return message ``name`` (e.g. ``foxglove.SceneUpdate``) as a dict, defaults filled."""
        fields = self.messages[name if name.startswith('.') else f'.{name}']
        out = {}
        for field_name, kind, repeated, _ in fields.values():
            if repeated:
                out[field_name] = []
            elif kind == _MESSAGE:
                out[field_name] = None
            else:
                out[field_name] = ('' if kind == _STRING else b'' if kind == _BYTES
                                   else False if kind == _BOOL else 0)
        for number, wire, value in wire_fields(data):
            if number not in fields:
                continue
            field_name, kind, repeated, type_name = fields[number]
            if repeated and wire == 2 and kind not in (_STRING, _BYTES, _MESSAGE):
                out[field_name].extend(self._packed(kind, value))
                continue
            item = self._value(kind, type_name, wire, value)
            if repeated:
                out[field_name].append(item)
            else:
                out[field_name] = item
        return out

    def _value(self, kind, type_name, wire, value):
        if kind == _MESSAGE:
            return self.decode(type_name, value)
        if kind == _STRING:
            return value.decode()
        if kind == _BYTES:
            return bytes(value)
        if kind in _FIXED:
            return struct.unpack(_FIXED[kind], value)[0]
        return _varint_value(kind, value)

    def _packed(self, kind, data):
        if kind in _FIXED:
            size = struct.calcsize(_FIXED[kind])
            return [struct.unpack_from(_FIXED[kind], data, i)[0]
                    for i in range(0, len(data), size)]
        values, position = [], 0
        while position < len(data):
            value, position = _varint(data, position)
            values.append(_varint_value(kind, value))
        return values


class FoxgloveClient:
    """Connects, keeps the advertised channels, decodes every message of its subscriptions."""

    def __init__(self, url, open_timeout_s=10.0):
        self._ws = connect(url, subprotocols=[SUBPROTOCOL], proxy=None,
                           open_timeout=open_timeout_s, max_size=None, compression=None,
                           legacy=True)  # a connection, not a context manager
        self.subprotocol = self._ws.subprotocol
        self._lock = threading.Lock()
        self.server_info = None
        self.channels = {}
        self._subscriptions = {}
        self._decoders = {}
        self._messages = collections.defaultdict(list)
        self.error = None
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self):
        try:
            for frame in self._ws:
                if isinstance(frame, str):
                    self._control(json.loads(frame))
                elif frame[0] == _MESSAGE_DATA:
                    subscription, receive_ns = struct.unpack_from('<IQ', frame, 1)
                    with self._lock:
                        channel = self._subscriptions[subscription]
                        decode = self._decoders[channel['id']]
                    message = decode(frame[13:])
                    with self._lock:
                        self._messages[channel['topic']].append((receive_ns, message))
        except ConnectionClosed:
            pass
        except Exception as error:  # handed to the test by messages() and wait_for_channels()
            self.error = error

    def _control(self, message):
        with self._lock:
            if message['op'] == 'serverInfo':
                self.server_info = message
            elif message['op'] == 'advertise':
                for channel in message['channels']:
                    self.channels[channel['topic']] = channel
                    self._decoders[channel['id']] = _decoder(channel)
            elif message['op'] == 'unadvertise':
                gone = set(message['channelIds'])
                self.channels = {t: c for t, c in self.channels.items() if c['id'] not in gone}

    def wait_for_channels(self, topics, timeout_s):
        """Wait until every topic of ``topics`` is advertised; return their channels."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                missing = [t for t in topics if t not in self.channels]
                if not missing:
                    return {t: self.channels[t] for t in topics}
            if self.error is not None or time.monotonic() > deadline:
                raise TimeoutError(f'channels not advertised within {timeout_s} s: {missing} '
                                   f'(have {sorted(self.channels)}; error {self.error!r})')
            time.sleep(0.01)

    def subscribe(self, topics, timeout_s=10.0):
        """Subscribe to ``topics`` once they are advertised."""
        channels = self.wait_for_channels(topics, timeout_s)
        with self._lock:
            first = len(self._subscriptions)
            subscriptions = []
            for offset, topic in enumerate(topics):
                self._subscriptions[first + offset] = channels[topic]
                subscriptions.append({'id': first + offset, 'channelId': channels[topic]['id']})
        self._ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subscriptions}))

    def messages(self, topic):
        """Return the decoded messages received on ``topic`` so far (receive time, message)."""
        if self.error is not None:
            raise self.error
        with self._lock:
            return list(self._messages[topic])

    def close(self):
        """Close the connection and wait for the reader."""
        self._ws.close()
        self._thread.join(timeout=10)


def _decoder(channel):
    if channel['encoding'] == 'json':
        return lambda payload: json.loads(bytes(payload))
    if channel['encoding'] == 'protobuf':
        schema = ProtobufSchema(base64.b64decode(channel['schema']))
        return lambda payload: schema.decode(channel['schemaName'], payload)
    raise ValueError(f'channel {channel["topic"]}: encoding {channel["encoding"]} unknown')


class Scene:
    """The entities of one scene topic after applying its updates in order."""

    def __init__(self):
        self.entities = {}
        self.updates = 0

    def apply(self, update):
        """Apply one decoded SceneUpdate: deletions first, then entities (replacing by id)."""
        for deletion in update['deletions']:
            if deletion['type'] == 1:
                self.entities.clear()
            else:
                self.entities.pop(deletion['id'], None)
        for entity in update['entities']:
            self.entities[entity['id']] = entity
        self.updates += 1


def scene_of(client, topic):
    """Return the Scene made of every update received on ``topic`` so far."""
    scene = Scene()
    for _, update in client.messages(topic):
        scene.apply(update)
    return scene


_SCHEMAS = {}


def decoded(message):
    """Decode a foxglove-sdk message object (SceneEntity, SceneUpdate, ...) with its schema."""
    schema = message.get_schema()
    if schema.name not in _SCHEMAS:
        _SCHEMAS[schema.name] = ProtobufSchema(schema.data)
    return _SCHEMAS[schema.name].decode(schema.name, message.encode())
