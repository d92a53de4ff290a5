"""Wire messages of a distributed run: one protobuf schema, frozen dataclasses, key expressions.

Every participant (the vehicles, the bridge, the interface coordinator) exchanges these messages
over pub/sub once per time step, and the recorder writes the received bytes verbatim to MCAP.
The schema is protobuf (proto3), built here in Python (no ``protoc`` at build or run time):

    // The wire messages of railvbi (docs/protocol.md). Generated from
    // railvbi.distributed.messages; do not edit. The *_CURRENT values are the
    // versions this schema is: Header.schema_version, Join/JoinReply.protocol_version.
    syntax = "proto3";

    package railvbi.v1;

    enum SchemaVersion {
      SCHEMA_VERSION_UNSPECIFIED = 0;
      SCHEMA_VERSION_CURRENT = 3;
    }

    enum ProtocolVersion {
      PROTOCOL_VERSION_UNSPECIFIED = 0;
      PROTOCOL_VERSION_CURRENT = 1;
    }

    message Header {
      string run_id = 1;
      uint64 step = 2;
      uint32 schema_version = 3;
      string sender = 4;
      double sim_time = 5;
      uint32 epoch = 6;
    }

    message Join {
      Header header = 1;
      string role = 2;
      string instance_id = 3;
      string scenario_sha256 = 4;
      int32 requested_slot = 5;
      string software_version = 6;
      uint32 protocol_version = 7;
    }

    message JoinReply {
      Header header = 1;
      string instance_id = 2;
      bool accepted = 3;
      string reason = 4;
      int32 slot = 5;
      string participant = 6;
      uint32 protocol_version = 7;
    }

    message Start {
      Header header = 1;
      repeated string participants = 2;
      uint64 n_steps = 3;
      repeated double r0 = 4;
      repeated double rate = 5;
      repeated double accel = 6;
    }

    message VehicleData {
      Header header = 1;
      int32 slot = 2;
      repeated double d = 3;
      repeated double flexibility = 4;
      repeated double u = 5;
      repeated double a = 6;
      repeated double lam = 7;
      repeated double xi = 8;
      repeated double creep_flexibility = 9;
    }

    message BridgeData {
      Header header = 1;
      repeated double d = 2;
      repeated double flexibility_upper = 3;
      repeated double uz = 4;
      repeated double az = 5;
      repeated uint32 flexibility_contacts = 6;
      repeated double uy = 7;
      repeated double ay = 8;
    }

    message Solution {
      Header header = 1;
      repeated double lam = 2;
      repeated double uf = 3;
      repeated double creep = 4;
    }

    message Control {
      enum Kind {
        STOP = 0;
        ABORT = 1;
        HOLD = 2;
      }
      Header header = 1;
      Kind kind = 2;
      string reason = 3;
      string lost_participant = 4;
    }

    message Dropped {
      Header header = 1;
      string key = 2;
      string kind = 3;
      string reason = 4;
      uint64 size = 5;
      uint64 count = 6;
    }

    message Checkpoint {
      enum Kind {
        SAVE = 0;
        COMPLETE = 1;
        RESTORE = 2;
      }
      Header header = 1;
      Kind kind = 2;
      repeated string participants = 3;
      repeated string sha256 = 4;
      string manifest_sha256 = 5;
    }

    message CheckpointAck {
      enum Kind {
        SAVED = 0;
        RESTORED = 1;
      }
      Header header = 1;
      Kind kind = 2;
      string file = 3;
      uint64 size = 4;
      string sha256 = 5;
    }

(``proto_source()`` renders this listing from the definitions below; a test keeps the two equal,
and equal to the files shipped with the package, ``proto_files()``: the .proto text and its
FileDescriptorSet, from which a participant in any language, or one that does not import
railvbi, builds its messages; docs/protocol.md is the protocol they follow.)

Python side
-----------
One frozen dataclass per message type, with the ``Header`` fields flattened into it:
``VehicleData(run_id, step, sender, sim_time, slot, d, flexibility, u, a, lam, xi,
creep_flexibility)``. The dataclass
fields are the single definition of the schema: each carries its protobuf field number and type,
and the descriptor, the listing above and the codec are derived from them. Repeated doubles are
read-only 1-D float64 numpy arrays (copied on construction), repeated strings are tuples.
``schema_version`` is a keyword-only field defaulting to ``SCHEMA_VERSION``.

    msg = VehicleData("run-1", 7, "vehicle-0", 0.007, slot=0, d=d, flexibility=F.ravel(), ...)
    data = msg.to_bytes()                  # deterministic
    msg2 = VehicleData.from_bytes(data)    # MessageError on bad bytes, wrong type or version
    validate(msg2, run_id="run-1", step=7, lengths={"d": 4})

Two messages are equal when they encode to the same bytes (so ``-0.0 != 0.0`` and NaN equals the
same NaN).

MCAP: schema encoding ``"protobuf"``, schema name ``SCHEMA_NAME`` (e.g. ``"railvbi.v1.VehicleData"``),
schema data ``schema_for(SCHEMA_NAME)`` (a serialized FileDescriptorSet), message encoding
``"protobuf"``. Standard readers (``mcap_protobuf.decoder.DecoderFactory``, Foxglove) decode it
without this module.

Speed: the codec goes through a private twin of the schema in which every ``repeated double`` is
a ``bytes`` field with the same number. A packed ``repeated double`` is on the wire exactly a
length-delimited field holding the little-endian doubles, so ``ndarray.tobytes()`` writes the
same bytes as ``field.extend(array.tolist())`` and ``np.frombuffer`` reads them back, at a small
fraction of the cost (tests check both against the standard class byte for byte). Bytes the twin
cannot represent exactly (an unpacked or split repeated field, which other encoders may legally
write) are decoded with the standard class instead. Measured costs: benchmarks/bench_messages.py.

Keys: ``Keys(run_id)`` builds every key expression (``railvbi/<run_id>/...``);
``schema_name_for_key`` maps a concrete key back to its schema name.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import operator
import re
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Self

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, unknown_fields
from google.protobuf.message import DecodeError
from google.protobuf.message import Message as ProtobufMessage

__all__ = [
    "PACKAGE",
    "PROTOCOL_VERSION",
    "SCHEMA_VERSION",
    "MESSAGE_TYPES",
    "BridgeData",
    "DROP_KINDS",
    "Checkpoint",
    "CheckpointAck",
    "Control",
    "Dropped",
    "Join",
    "JoinReply",
    "Keys",
    "Message",
    "MessageError",
    "Solution",
    "Start",
    "VehicleData",
    "decode",
    "pack_flexibility",
    "handshake_versions",
    "proto_files",
    "proto_source",
    "protobuf_class",
    "schema_for",
    "schema_name_for_key",
    "unpack_flexibility",
    "validate",
    "validate_flexibility",
]

SCHEMA_VERSION = 3
"""The wire layout (the fields of every message); in every ``Header``. v3: ``protocol_version``
in ``Join`` and ``JoinReply``; the ``Checkpoint`` and ``CheckpointAck`` messages;
saturating creep: ``VehicleData.xi`` and ``creep_flexibility``, ``Solution.creep``; then,
compatibly (absent means 0: every v3 message of before reads the same, and means the same),
``Header.epoch`` and ``Control`` HOLD for the recovery of a lost participant."""
PROTOCOL_VERSION = 1
"""The rules of the exchange (keys, the join handshake, the step sequence, validation:
docs/protocol.md); in ``Join`` and ``JoinReply``, a mismatch is refused on both sides."""
PACKAGE = "railvbi.v1"
PROTO_FILE = "railvbi/v1/messages.proto"
PROTO_DIR = "proto"
"""The schema as files, package data beside this module (``proto_files()``): the .proto text
``proto/railvbi/v1/messages.proto`` and its compiled FileDescriptorSet
``proto/railvbi/v1/messages.binpb`` (what ``schema_for`` returns), for participants that do
not import railvbi."""

_F64 = np.dtype("<f8")  # the wire's byte order, whatever the host's
_NO_DOUBLES = np.frombuffer(b"", _F64)  # what an empty repeated double decodes to (read-only)
_NO_UINTS = np.zeros(0, np.int64)  # what an empty repeated uint32 decodes to (read-only)
_NO_UINTS.flags.writeable = False
_NDARRAY = np.ndarray
_I64 = np.dtype(np.int64)


class MessageError(ValueError):
    """A received message is unusable: undecodable, of another type or version, or invalid.

    ``kind`` says which (a ``DROP_KINDS`` word): "undecodable" (bytes, type, version),
    "wrong_run", "wrong_step", "wrong_length" or "non_finite" (from :func:`validate`).
    """

    def __init__(self, message: str, kind: str = "undecodable"):
        super().__init__(message)
        self.kind = kind


# --- schema definition: dataclass fields carry their protobuf number and type ---------------------

# protobuf type spelling -> (FieldDescriptorProto type, label)
_FD = descriptor_pb2.FieldDescriptorProto
_PROTO_TYPES = {
    "string": (_FD.TYPE_STRING, _FD.LABEL_OPTIONAL),
    "bool": (_FD.TYPE_BOOL, _FD.LABEL_OPTIONAL),
    "int32": (_FD.TYPE_INT32, _FD.LABEL_OPTIONAL),
    "uint32": (_FD.TYPE_UINT32, _FD.LABEL_OPTIONAL),
    "uint64": (_FD.TYPE_UINT64, _FD.LABEL_OPTIONAL),
    "double": (_FD.TYPE_DOUBLE, _FD.LABEL_OPTIONAL),
    "repeated string": (_FD.TYPE_STRING, _FD.LABEL_REPEATED),
    "repeated double": (_FD.TYPE_DOUBLE, _FD.LABEL_REPEATED),
    "repeated uint32": (_FD.TYPE_UINT32, _FD.LABEL_REPEATED),
    "Kind": (_FD.TYPE_ENUM, _FD.LABEL_OPTIONAL),  # the message's nested enum `Kind`
}


def _pb(number: int, proto_type: str, *, header: bool = False, **kwargs: Any) -> Any:
    """A dataclass field that is protobuf field `number` of type `proto_type` (of Header if `header`)."""
    return field(metadata={"pb": (number, proto_type, header)}, **kwargs)


@dataclass(frozen=True, eq=False)
class Message:
    """Base of every wire message: the flattened ``Header`` (who sent it, for which run and step).

    run_id : the run this message belongs to (see ``Keys``)
    step : time step index; the message carries data for the state at ``sim_time``
    sender : participant name of the sender ("interface", "bridge", "vehicle-3", or an instance id)
    sim_time : simulated time [s]
    schema_version : ``SCHEMA_VERSION`` of the sender (keyword only)
    epoch : the sender's epoch (keyword only; 0, the default, is not on the wire): a participant
        brought back into a running run after it was lost (docs/guide/checkpoints.md, recovery)
        gets the next epoch in its ``JoinReply`` and sends every message with it; the interface
        refuses messages of an older epoch of that participant. The interface's own messages
        carry the epoch they concern (``JoinReply``, ``Control`` HOLD), else 0
    """

    SCHEMA_NAME: ClassVar[str]
    _FIELDS: ClassVar[tuple[tuple[str, str], ...]]  # (name, protobuf type) of the body fields
    _PB_CLASS: ClassVar[type[ProtobufMessage]]  # the standard class (decoding)
    _WIRE_CLASS: ClassVar[type[ProtobufMessage]]  # the bytes twin (encoding)
    _DOUBLES: ClassVar[tuple[str, ...]]  # names of the repeated double fields
    _PLAN: ClassVar[tuple[tuple[str, int], ...]]  # (name, _CODES of its type) of the body fields
    _REPEATED: ClassVar[frozenset[str]]  # names of all repeated fields
    _NORMALIZERS: ClassVar[tuple[tuple[str, Callable[[Message, Any], Any]], ...]]  # every field
    _KW_DEFAULTS: ClassVar[tuple[tuple[str, Any], ...]]  # keyword-only body fields with a default
    _OPTIONAL: ClassVar[tuple[str, ...]]  # body fields with an empty default (keyword only)
    _CANON: ClassVar[dict[int, tuple[str, int]] | None]  # _decode_canonical's body fields
    _CANON_DEFAULTS: ClassVar[tuple[tuple[str, Any], ...]]  # what an absent body field decodes to

    run_id: str = _pb(1, "string", header=True)
    step: int = _pb(2, "uint64", header=True)
    sender: str = _pb(4, "string", header=True)
    sim_time: float = _pb(5, "double", header=True)
    schema_version: int = _pb(3, "uint32", header=True, default=SCHEMA_VERSION, kw_only=True)
    epoch: int = _pb(6, "uint32", header=True, default=0, kw_only=True)

    def __post_init__(self) -> None:
        values = self.__dict__  # frozen: assign through __dict__, as dataclasses does
        for name, normalize in self._NORMALIZERS:
            try:
                values[name] = normalize(self, values[name])
            except TypeError as exc:
                raise TypeError(f"{type(self).__name__}.{name}: {exc}") from None
            except ValueError as exc:
                raise ValueError(f"{type(self).__name__}.{name}: {exc}") from None

    def to_bytes(self) -> bytes:
        """The protobuf encoding (deterministic: the same message always gives the same bytes)."""
        return _serialize(type(self), self.__dict__)

    @classmethod
    def encode(cls, **values: Any) -> bytes:
        """``cls(**values).to_bytes()`` without making the message: the same bytes, the same
        checks of the values (TypeError / ValueError), but the arrays are read where they are
        instead of copied into a message. For a sender that makes a message only to send it
        (a participant's data of every step, the interface's Solution)."""
        values.setdefault("schema_version", SCHEMA_VERSION)
        values.setdefault("epoch", 0)
        for name, default in cls._KW_DEFAULTS:
            values.setdefault(name, default)
        for name in cls._OPTIONAL:  # the empty default of an optional repeated field
            values.setdefault(name, _NO_DOUBLES)
        if len(values) != len(cls._NORMALIZERS):
            cls(**values)  # raises the TypeError of the missing or unexpected argument
        for name, normalize in cls._NORMALIZERS:
            try:
                value = values[name]
                if normalize is _as_doubles:
                    if type(value) is not _NDARRAY or value.dtype != _F64 or value.ndim != 1:
                        value = np.asarray(value, dtype=_F64)  # (an array of doubles as it is)
                        if value.ndim != 1:
                            raise ValueError(
                                f"expected a 1-D sequence of floats, got shape {value.shape}"
                            )
                        values[name] = value
                elif normalize is _as_kind:
                    values[name] = cls.Kind(value)  # type: ignore[attr-defined]
                elif normalize is _as_indices and type(value) is _NDARRAY and value.dtype == _I64:
                    # an index array as it is (the bridge's contacts): the range checked on the
                    # values as ints, without _as_indices' copy and reductions
                    if value.ndim != 1:
                        raise ValueError(f"expected a 1-D sequence of integers, got shape {value.shape}")
                    ints = value.tolist()
                    if ints and (min(ints) < 0 or max(ints) >= 1 << 32):
                        raise ValueError("expected integers in [0, 2**32)")
                else:
                    values[name] = normalize(None, value)  # type: ignore[arg-type]
            except KeyError:
                cls(**values)  # raises the TypeError of the missing argument
            except TypeError as exc:
                raise TypeError(f"{cls.__name__}.{name}: {exc}") from None
            except ValueError as exc:
                raise ValueError(f"{cls.__name__}.{name}: {exc}") from None
        return _serialize(cls, values)

    @classmethod
    def from_bytes(cls, data: bytes) -> Self:
        """Decode bytes written by ``to_bytes`` (or by any protobuf encoder) of this message type.

        Raises MessageError when the bytes do not parse, carry fields this type does not have
        (usually another message type), have no header, or have another schema version.
        The arrays of the result are read-only (views of immutable bytes).
        """
        msg = _decode_canonical(cls, data) if cls._CANON is not None else None
        if msg is None:
            msg = _decode_fast(cls, data)
        if msg is not None:
            return msg
        # The standard class decodes any valid encoding (packed or not, fields split or repeated).
        try:
            pb = cls._PB_CLASS.FromString(data)
        except (DecodeError, TypeError) as exc:
            raise MessageError(
                f"{cls.SCHEMA_NAME}: undecodable bytes ({_describe(data)}): {exc}"
            ) from None
        if _has_unknown_fields(pb):
            raise MessageError(
                f"{cls.SCHEMA_NAME}: fields this type does not have"
                f" ({_describe(data)}; another message type?)"
            )
        header = _check_header(cls, pb, data)
        try:
            return cls(**header, **{name: getattr(pb, name) for name, _ in cls._FIELDS})
        except (TypeError, ValueError) as exc:  # e.g. an enum value this version does not know
            raise MessageError(f"{cls.SCHEMA_NAME}: {exc}") from None

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return self.to_bytes() == other.to_bytes()

    def __hash__(self) -> int:
        return hash((type(self), self.to_bytes()))


# how _serialize and _decode_fast treat a body field (its protobuf type, looked up once per class)
_F_SCALAR, _F_DOUBLES, _F_STRINGS, _F_UINTS, _F_KIND = range(5)
_CODES = {
    "repeated double": _F_DOUBLES,
    "repeated string": _F_STRINGS,
    "repeated uint32": _F_UINTS,
    "Kind": _F_KIND,
}


def _serialize(cls: type[Message], values: Mapping[str, Any]) -> bytes:
    """The protobuf encoding of a message of type ``cls`` with normalized field ``values``."""
    pb = cls._WIRE_CLASS()
    h = pb.header
    try:
        h.run_id = values["run_id"]
        h.step = values["step"]
        h.schema_version = values["schema_version"]
        h.sender = values["sender"]
        h.sim_time = values["sim_time"]
        h.epoch = values["epoch"]
        for name, code in cls._PLAN:
            value = values[name]
            if code == _F_DOUBLES:
                if value.size:  # an empty one is the field's default: nothing to set
                    setattr(pb, name, value.tobytes())  # little-endian float64 (normalized)
            elif code == _F_STRINGS:
                getattr(pb, name).extend(value)
            elif code == _F_UINTS:
                getattr(pb, name).extend(value.tolist())
            else:
                setattr(pb, name, value)
    except (TypeError, ValueError) as exc:  # e.g. an integer out of its field's range
        raise ValueError(f"cannot encode {cls.__name__}: {exc}") from exc
    return pb.SerializeToString(deterministic=True)


def _decode_fast(cls: type[Message], data: bytes) -> Any:
    """Decode with the bytes twin of `cls`, or None if the twin cannot represent `data` exactly.

    It can when nothing is left over (no unknown fields, which is where an unpacked repeated
    double would land, and no field given twice: ByteSize equals the input) and every repeated
    double holds whole doubles. ``to_bytes`` and standard encoders always write such bytes.
    """
    try:
        pb = cls._WIRE_CLASS.FromString(data)
    except (DecodeError, TypeError):
        return None
    if pb.ByteSize() != len(data) or _has_unknown_fields(pb):
        return None
    values = _check_header(cls, pb, data)
    for name, code in cls._PLAN:
        value = getattr(pb, name)
        if code == _F_DOUBLES:
            if not value:
                value = _NO_DOUBLES
            elif len(value) % 8:
                return None
            else:
                value = np.frombuffer(value, _F64)  # read-only: `value` is immutable bytes
        elif code == _F_STRINGS:
            value = tuple(value)
        elif code == _F_UINTS:
            value = np.fromiter(value, np.int64, count=len(value))
            value.flags.writeable = False
        elif code == _F_KIND:
            try:
                value = cls.Kind(value)  # type: ignore[attr-defined]
            except ValueError as exc:
                raise MessageError(f"{cls.SCHEMA_NAME}: {exc}") from None
        values[name] = value
    msg = object.__new__(cls)  # the values are already what __post_init__ would make of them
    msg.__dict__.update(values)
    return msg


# _decode_canonical: the body field types it reads (the per-step messages have no others)
_C_INT32, _C_UINT32, _C_UINT64, _C_DOUBLES, _C_UINTS = range(5)
_CANON_CODES = {
    "int32": _C_INT32,
    "uint32": _C_UINT32,
    "uint64": _C_UINT64,
    "repeated double": _C_DOUBLES,
    "repeated uint32": _C_UINTS,
}
_U32, _U64 = 1 << 32, 1 << 64
_DOUBLE = struct.Struct("<d")


def _varint(data: bytes, i: int) -> tuple[int, int]:
    """The varint at ``data[i]`` and the index after it; IndexError if the bytes end first,
    ValueError if it has more than 10 bytes or exceeds 64 bits."""
    b = data[i]
    if b < 0x80:
        return b, i + 1
    value, shift = b & 0x7F, 7
    while True:
        i += 1
        b = data[i]
        value |= (b & 0x7F) << shift
        if b < 0x80:
            if value >= _U64:
                raise ValueError("varint beyond 64 bits")
            return value, i + 1
        shift += 7
        if shift > 63:
            raise ValueError("varint of more than 10 bytes")


def _decode_canonical(cls: type[Message], data: Any) -> Any:
    """Decode the bytes of a per-step message (``cls._CANON``) in the layout every protobuf
    encoder writes (``to_bytes``, standard encoders): the header first, then each field once,
    by ascending number, repeated fields packed. Anything else (another layout, an unknown
    field, a schema version other than ``SCHEMA_VERSION``, bad UTF-8, a value out of its
    type's range, bytes that end early) gives None, and the protobuf decoders decide; so this
    gives a message only where they give the same one, with a few bytes operations instead of
    the protobuf library's calls (issue 23: the per-step decoding runs on cold caches, where
    each library call costs about 10 µs)."""
    if type(data) is not bytes:
        return None
    try:
        n = len(data)
        if n < 2 or data[0] != 0x0A:  # field 1 (the header), length-delimited
            return None
        size, i = _varint(data, 1)
        end = i + size
        if end > n:
            return None
        run_id, step, version, sender, sim_time, epoch = "", 0, 0, "", 0.0, 0
        last = 0
        while i < end:
            key = data[i]  # a one-byte key: the header's fields are 1..6
            i += 1
            number, wire = key >> 3, key & 7
            if number <= last or number > 6:
                return None
            last = number
            if number == 5:
                if wire != 1 or i + 8 > end:
                    return None
                sim_time = _DOUBLE.unpack_from(data, i)[0]
                i += 8
            elif number == 1 or number == 4:
                if wire != 2:
                    return None
                size = data[i]
                if size < 0x80:
                    i += 1
                else:
                    size, i = _varint(data, i)
                j = i + size
                if j > end:
                    return None
                text = data[i:j].decode("utf-8")
                if number == 1:
                    run_id = text
                else:
                    sender = text
                i = j
            else:
                if wire != 0:
                    return None
                value, i = _varint(data, i)
                if number == 2:
                    step = value
                elif value >= _U32:
                    return None
                elif number == 3:
                    version = value
                else:
                    epoch = value
        if i != end or version != SCHEMA_VERSION:
            return None
        values: dict[str, Any] = {
            "run_id": run_id,
            "step": step,
            "sender": sender,
            "sim_time": sim_time,
            "schema_version": version,
            "epoch": epoch,
        }
        values.update(cls._CANON_DEFAULTS)
        spec = cls._CANON
        assert spec is not None
        last = 1
        i = end
        while i < n:
            key = data[i]
            if key < 0x80:  # a one-byte key (fields 1..15)
                i += 1
            else:
                key, i = _varint(data, i)
            number, wire = key >> 3, key & 7
            if number <= last:
                return None
            last = number
            field_spec = spec.get(number)
            if field_spec is None:
                return None
            name, code = field_spec
            if code >= _C_DOUBLES:
                if wire != 2:
                    return None
                size = data[i]
                if size < 0x80:
                    i += 1
                else:
                    size, i = _varint(data, i)
                j = i + size
                if j > n:
                    return None
                if code == _C_DOUBLES:
                    if size % 8:
                        return None
                    if size:  # its own bytes (aligned, as protobuf's), read-only
                        values[name] = np.frombuffer(data[i:j], _F64)
                elif size and max(data[i:j]) < 0x80:  # every value below 128: a byte each
                    array = np.frombuffer(data, np.uint8, size, i).astype(np.int64)
                    array.flags.writeable = False
                    values[name] = array
                else:
                    uints = []
                    while i < j:
                        value, i = _varint(data, i)
                        if value >= _U32:
                            return None
                        uints.append(value)
                    if i != j:
                        return None
                    array = np.array(uints, dtype=np.int64)
                    array.flags.writeable = False
                    values[name] = array
                i = j
            else:
                if wire != 0:
                    return None
                value, i = _varint(data, i)
                if code == _C_INT32:  # negative: ten bytes, two's complement of 64 bits
                    if value >= 1 << 63:
                        value -= _U64
                    if not -(1 << 31) <= value < 1 << 31:
                        return None
                elif code == _C_UINT32 and value >= _U32:
                    return None
                values[name] = value
    except (IndexError, ValueError):  # bytes that end early, a bad varint, bad UTF-8
        return None
    msg = object.__new__(cls)  # the values are already what __post_init__ would make of them
    msg.__dict__.update(values)
    return msg


def _check_header(cls: type[Message], pb: Any, data: bytes) -> dict[str, Any]:
    """The header fields of a parsed message; MessageError if it has none or another version."""
    if not pb.HasField("header"):
        raise MessageError(f"{cls.SCHEMA_NAME}: no header ({_describe(data)}; not a railvbi message?)")
    h = pb.header
    if h.schema_version != SCHEMA_VERSION:
        raise MessageError(
            f"{cls.SCHEMA_NAME}: schema_version {h.schema_version}, expected {SCHEMA_VERSION}"
            f" (sender {h.sender!r}, step {h.step})"
        )
    return {
        "run_id": h.run_id,
        "step": h.step,
        "sender": h.sender,
        "sim_time": h.sim_time,
        "schema_version": h.schema_version,
        "epoch": h.epoch,
    }


def _has_unknown_fields(pb: ProtobufMessage) -> bool:
    return bool(
        len(unknown_fields.UnknownFieldSet(pb)) or len(unknown_fields.UnknownFieldSet(pb.header))
    )


def _describe(data: object) -> str:
    if isinstance(data, bytes | bytearray | memoryview):
        return f"{len(data)} bytes"
    return f"a {type(data).__name__}, not bytes"


def _as_doubles(msg: Message, value: Any) -> np.ndarray:
    array = np.array(value, dtype=_F64)  # always a copy: the message owns its data
    if array.ndim != 1:
        raise ValueError(f"expected a 1-D sequence of floats, got shape {array.shape}")
    array.flags.writeable = False
    return array


def _as_indices(msg: Message, value: Any) -> np.ndarray:
    given = np.asarray(value)
    if given.size and given.dtype.kind not in "iu":
        raise TypeError(f"expected integers, got {given.dtype}")
    array = np.array(given, dtype=np.int64)  # always a copy: the message owns its data
    if array.ndim != 1:
        raise ValueError(f"expected a 1-D sequence of integers, got shape {array.shape}")
    if array.size and (array.min() < 0 or array.max() >= 1 << 32):
        raise ValueError("expected integers in [0, 2**32)")
    array.flags.writeable = False
    return array


def _as_strings(msg: Message, value: Any) -> tuple[str, ...]:
    if isinstance(value, str):
        raise TypeError("expected a sequence of strings, got one string")
    return tuple(_as_str(msg, v) for v in value)


def _as_str(msg: Message, value: Any) -> str:
    if not isinstance(value, str):
        raise TypeError(f"expected a str, got {type(value).__name__}")
    return value


def _as_bool(msg: Message, value: Any) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise TypeError(f"expected a bool, got {type(value).__name__}")
    return bool(value)


def _as_kind(msg: Message, value: Any) -> enum.IntEnum:
    return type(msg).Kind(value)  # type: ignore[attr-defined]


_NORMALIZE: dict[str, Callable[[Message, Any], Any]] = {
    "string": _as_str,
    "bool": _as_bool,
    "int32": lambda msg, v: operator.index(v),
    "uint32": lambda msg, v: operator.index(v),
    "uint64": lambda msg, v: operator.index(v),
    "double": lambda msg, v: float(v),
    "repeated string": _as_strings,
    "repeated double": _as_doubles,
    "repeated uint32": _as_indices,
    "Kind": _as_kind,
}


# --- the message types ----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Join(Message):
    """A process asks the interface for a place in the run (sent until answered).

    Published on ``Keys.join(claim)``, where the claim is the participant name asked for
    ("bridge", "vehicle3" for slot 3, or "vehicle" for any free slot): a router's access control
    can then let each certificate join only as itself.

    role : "vehicle" or "bridge"
    instance_id : unique id of the asking process (it finds its reply on ``Keys.join_reply`` by
        this id)
    scenario_sha256 : hash of the scenario the process loaded; the interface refuses a mismatch
    requested_slot : vehicle slot wanted, -1 for any
    software_version : ``railvbi.__version__`` of the process (or the foreign program's own)
    protocol_version : ``PROTOCOL_VERSION`` the process speaks (keyword only); the interface
        refuses another
    """

    SCHEMA_NAME: ClassVar[str] = "railvbi.v1.Join"

    role: str = _pb(2, "string")
    instance_id: str = _pb(3, "string")
    scenario_sha256: str = _pb(4, "string")
    requested_slot: int = _pb(5, "int32")
    software_version: str = _pb(6, "string")
    protocol_version: int = _pb(7, "uint32", default=PROTOCOL_VERSION, kw_only=True)


@dataclass(frozen=True, eq=False)
class JoinReply(Message):
    """The interface's answer to one ``Join``.

    instance_id : the asking process
    accepted : whether it takes part; if not, ``reason`` says why (one line)
    slot : the vehicle slot given (-1 for the bridge)
    participant : its participant name from now on (e.g. "vehicle-3", "bridge")
    protocol_version : ``PROTOCOL_VERSION`` the interface speaks (keyword only); a participant
        that speaks another refuses the run
    """

    SCHEMA_NAME: ClassVar[str] = "railvbi.v1.JoinReply"

    instance_id: str = _pb(2, "string")
    accepted: bool = _pb(3, "bool")
    reason: str = _pb(4, "string")
    slot: int = _pb(5, "int32")
    participant: str = _pb(6, "string")
    protocol_version: int = _pb(7, "uint32", default=PROTOCOL_VERSION, kw_only=True)


@dataclass(frozen=True, eq=False)
class Start(Message):
    """The interface starts the time loop once every participant has joined.

    participants : names of every participant, in slot order (the bridge included)
    n_steps : number of time steps to run
    r0, rate, accel : rail irregularity at each contact (train order) at t = 0 [m], its time rate
        [m/s] and its second time derivative [m/s^2], for consistent initial kinematics
    """

    SCHEMA_NAME: ClassVar[str] = "railvbi.v1.Start"

    participants: tuple[str, ...] = _pb(2, "repeated string")
    n_steps: int = _pb(3, "uint64")
    r0: np.ndarray = _pb(4, "repeated double")
    rate: np.ndarray = _pb(5, "repeated double")
    accel: np.ndarray = _pb(6, "repeated double")


@dataclass(frozen=True, eq=False)
class VehicleData(Message):
    """One vehicle's contribution to a step (docs/formulation.md §4).

    slot : the vehicle's slot (train order, 0 = front)
    d : free interface displacement d^V = W^T u_free at its contacts [m]
    flexibility : interface flexibility F^V = W^T Khat^-1 W, row-major n_c x n_c [m/N]
    u, a : displacement and acceleration of each DOF [m or rad, m/s^2 or rad/s^2]
    lam : its contact forces (its slice of lam) [N]
    xi : with saturating creep (docs/formulation.md §14.5), the free creepages of its wheels
        (two per wheel, x then y) [-]; empty otherwise and at step 0
    creep_flexibility : with saturating creep, at step 0 only: its constant creep blocks F_VT
        (n_c x n_T) [m/N], X_lam (n_T x n_c) and X_T (n_T x n_T) [1/N], each row-major, one after
        the other (``VehicleGroup.creep_blocks``), then its initial creep forces T0 (n_T) [N];
        empty otherwise
    """

    SCHEMA_NAME: ClassVar[str] = "railvbi.v1.VehicleData"

    slot: int = _pb(2, "int32")
    d: np.ndarray = _pb(3, "repeated double")
    flexibility: np.ndarray = _pb(4, "repeated double")
    u: np.ndarray = _pb(5, "repeated double")
    a: np.ndarray = _pb(6, "repeated double")
    lam: np.ndarray = _pb(7, "repeated double")
    # saturating creep only (keyword, default empty: the encoding of an empty field is nothing)
    xi: np.ndarray = _pb(8, "repeated double", kw_only=True, default_factory=lambda: _NO_DOUBLES)
    creep_flexibility: np.ndarray = _pb(
        9, "repeated double", kw_only=True, default_factory=lambda: _NO_DOUBLES
    )


@dataclass(frozen=True, eq=False)
class BridgeData(Message):
    """The bridge's contribution to a step (docs/formulation.md §4).

    d : free interface displacement d^B = W^T u_free at every contact (train order) [m]
    flexibility_contacts : the contacts on the bridge (indices in train order, ascending): the
        others have zero rows and columns in F^B
    flexibility_upper : F^B at the current contact positions restricted to
        ``flexibility_contacts``, its upper triangle row by row (m (m + 1) / 2 values for m
        contacts) [m/N].
        F^B is symmetric and the interface solve reads its upper triangle only
        (``unpack_flexibility`` rebuilds the n_c x n_c matrix)
    uz, az : vertical deck displacement [m] and acceleration [m/s^2] at each monitor
    uy, ay : lateral deck displacement [m] and acceleration [m/s^2] at each monitor (3D
        bridges; empty on 2D bridges)
    """

    SCHEMA_NAME: ClassVar[str] = "railvbi.v1.BridgeData"

    d: np.ndarray = _pb(2, "repeated double")
    flexibility_contacts: np.ndarray = _pb(6, "repeated uint32")
    flexibility_upper: np.ndarray = _pb(3, "repeated double")
    uz: np.ndarray = _pb(4, "repeated double")
    az: np.ndarray = _pb(5, "repeated double")
    uy: np.ndarray = _pb(7, "repeated double")
    ay: np.ndarray = _pb(8, "repeated double")


@dataclass(frozen=True, eq=False)
class Solution(Message):
    """The interface solve of a step, broadcast to every participant.

    lam : contact forces at every contact (train order), on the vehicles [N]
    uf : displacement of the auxiliary contact points [m]
    creep : with saturating creep (docs/formulation.md §14.5), the creep forces on every wheel
        (global creep order: vehicles in train order, two per wheel, x then y) [N]; else empty
    """

    SCHEMA_NAME: ClassVar[str] = "railvbi.v1.Solution"

    lam: np.ndarray = _pb(2, "repeated double")
    uf: np.ndarray = _pb(3, "repeated double")
    creep: np.ndarray = _pb(4, "repeated double", kw_only=True, default_factory=lambda: _NO_DOUBLES)


@dataclass(frozen=True, eq=False)
class Control(Message):
    """The interface ends the run: STOP when finished, ABORT on failure; HOLD while a lost
    participant is brought back (docs/guide/checkpoints.md, recovery).

    kind : ``Control.Kind.STOP``, ``ABORT`` or ``HOLD``. HOLD: ``lost_participant`` was lost;
        ``step`` is the checkpoint every participant will restore (a ``Checkpoint`` RESTORE
        follows once the lost one has joined again) and the header's ``epoch`` the epoch of its
        replacement. The others wait (up to their join timeout plus step timeout) instead of
        failing on their step timeout; a process that *is* ``lost_participant`` of an older
        epoch (a paused one that woke up) leaves the run
    reason : one line for people
    lost_participant : the participant whose loss caused an ABORT or a HOLD, else ""
    """

    class Kind(enum.IntEnum):
        STOP = 0
        ABORT = 1
        HOLD = 2

    SCHEMA_NAME: ClassVar[str] = "railvbi.v1.Control"

    kind: Control.Kind = _pb(2, "Kind")
    reason: str = _pb(3, "string")
    lost_participant: str = _pb(4, "string")


@dataclass(frozen=True, eq=False)
class Dropped(Message):
    """A message the interface received and did not use: the audit record of a run.

    Recorded in the run log only (channel ``Keys.dropped``), never published. ``step`` is the
    interface's step when the message arrived.

    key : the key expression it arrived on
    kind : why, one word (``DROP_KINDS``): undecodable, wrong_run, wrong_step, stale, conflict,
        wrong_length, non_finite, oversized, not_joined, wrong_sender, wrong_claim, unexpected,
        unconfirmed_control (the participants' word for an ABORT the interface did not follow),
        old_epoch (a message of a participant's instance that was lost and replaced)
    reason : one line for people
    size : its size [bytes]
    count : how many messages this record stands for (1; more in the summary records written
        once a kind has been recorded ``MAX_DROP_RECORDS`` times)
    """

    SCHEMA_NAME: ClassVar[str] = "railvbi.v1.Dropped"

    key: str = _pb(2, "string")
    kind: str = _pb(3, "string")
    reason: str = _pb(4, "string")
    size: int = _pb(5, "uint64")
    count: int = _pb(6, "uint64")


@dataclass(frozen=True, eq=False)
class Checkpoint(Message):
    """The interface's checkpoint orders, and its record of a complete checkpoint
    (docs/guide/checkpoints.md). ``step`` is the step boundary: the state after step ``step``.

    kind : SAVE (every participant writes its part and answers with a ``CheckpointAck``),
        COMPLETE (every part is acknowledged and the manifest written: the set is complete),
        RESTORE (a resumed run: every participant restores its part and goes on from there)
    participants : COMPLETE and RESTORE: the participants whose parts the checkpoint holds
    sha256 : their parts' SHA-256, in the order of ``participants``
    manifest_sha256 : COMPLETE and RESTORE: the SHA-256 of the checkpoint's manifest
    """

    class Kind(enum.IntEnum):
        SAVE = 0
        COMPLETE = 1
        RESTORE = 2

    SCHEMA_NAME: ClassVar[str] = "railvbi.v1.Checkpoint"

    kind: Checkpoint.Kind = _pb(2, "Kind")
    participants: tuple[str, ...] = _pb(3, "repeated string")
    sha256: tuple[str, ...] = _pb(4, "repeated string")
    manifest_sha256: str = _pb(5, "string")


@dataclass(frozen=True, eq=False)
class CheckpointAck(Message):
    """A participant's answer to a ``Checkpoint``: its part of the checkpoint of ``step`` is
    written (SAVED) or restored (RESTORED).

    file : the part's file name (in the run's checkpoint folder ``parts/``)
    size : its size [bytes]
    sha256 : its SHA-256
    """

    class Kind(enum.IntEnum):
        SAVED = 0
        RESTORED = 1

    SCHEMA_NAME: ClassVar[str] = "railvbi.v1.CheckpointAck"

    kind: CheckpointAck.Kind = _pb(2, "Kind")
    file: str = _pb(3, "string")
    size: int = _pb(4, "uint64")
    sha256: str = _pb(5, "string")


DROP_KINDS = (
    "undecodable",
    "wrong_run",
    "wrong_step",
    "stale",
    "conflict",
    "wrong_length",
    "non_finite",
    "oversized",
    "not_joined",
    "wrong_sender",
    "wrong_claim",
    "unexpected",
    "unconfirmed_control",
    "old_epoch",
)
"""Every ``Dropped.kind``."""

MESSAGE_TYPES: tuple[type[Message], ...] = (
    Join,
    JoinReply,
    Start,
    VehicleData,
    BridgeData,
    Solution,
    Control,
    Dropped,
    Checkpoint,
    CheckpointAck,
)
_BY_NAME: dict[str, type[Message]] = {cls.SCHEMA_NAME: cls for cls in MESSAGE_TYPES}


# --- descriptors, built from the dataclass fields ---------------------------------------------------


def _fields(cls: type[Message], *, header: bool) -> list[tuple[str, int, str]]:
    """(name, number, protobuf type) of the Header fields or the body fields of `cls`, by number."""
    out: list[tuple[str, int, str]] = []
    for f in dataclasses.fields(cls):
        number, proto_type, in_header = f.metadata["pb"]
        if in_header == header:
            out.append((f.name, number, proto_type))
    return sorted(out, key=lambda item: item[1])


def _file_descriptor(*, doubles_as_bytes: bool) -> descriptor_pb2.FileDescriptorProto:
    """The schema; with `doubles_as_bytes`, the encoding twin (repeated double -> bytes, same number)."""
    fdp = descriptor_pb2.FileDescriptorProto(name=PROTO_FILE, package=PACKAGE, syntax="proto3")

    def add_fields(mp: descriptor_pb2.DescriptorProto, fields: list[tuple[str, int, str]]) -> None:
        for name, number, proto_type in fields:
            type_, label = _PROTO_TYPES[proto_type]
            if doubles_as_bytes and proto_type == "repeated double":
                type_, label = _FD.TYPE_BYTES, _FD.LABEL_OPTIONAL
            fd = mp.field.add(name=name, number=number, type=type_, label=label)
            if proto_type == "Kind":
                fd.type_name = f".{PACKAGE}.{mp.name}.Kind"

    for enum_name, value in _VERSION_ENUMS:  # the versions as constants of the .proto files
        ep = fdp.enum_type.add(name=enum_name)
        prefix = re.sub(r"(?<!^)(?=[A-Z])", "_", enum_name).upper()
        ep.value.add(name=f"{prefix}_UNSPECIFIED", number=0)
        ep.value.add(name=f"{prefix}_CURRENT", number=value)
    header = fdp.message_type.add(name="Header")
    add_fields(header, _fields(Message, header=True))
    for cls in MESSAGE_TYPES:
        mp = fdp.message_type.add(name=cls.__name__)
        if hasattr(cls, "Kind"):
            ep = mp.enum_type.add(name="Kind")
            for member in cls.Kind:
                ep.value.add(name=member.name, number=member.value)
        hf = mp.field.add(name="header", number=1, type=_FD.TYPE_MESSAGE, label=_FD.LABEL_OPTIONAL)
        hf.type_name = f".{PACKAGE}.Header"
        add_fields(mp, _fields(cls, header=False))
    return fdp


_CANONICAL_TYPES = frozenset({"VehicleData", "BridgeData", "Solution"})  # _decode_canonical's
_VERSION_ENUMS = (("SchemaVersion", SCHEMA_VERSION), ("ProtocolVersion", PROTOCOL_VERSION))


def _message_classes(fdp: descriptor_pb2.FileDescriptorProto) -> dict[str, type[ProtobufMessage]]:
    pool = descriptor_pool.DescriptorPool()  # private: never clashes with other protobuf users
    pool.Add(fdp)
    names = ["Header", *(cls.__name__ for cls in MESSAGE_TYPES)]
    return {
        n: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"{PACKAGE}.{n}")) for n in names
    }


def _bind(classes: dict[str, type[ProtobufMessage]], wire: dict[str, type[ProtobufMessage]]) -> None:
    """Give each message type its field plan, its standard class and its bytes twin."""
    for cls in MESSAGE_TYPES:
        if cls.SCHEMA_NAME != f"{PACKAGE}.{cls.__name__}":
            raise RuntimeError(f"{cls.__name__}.SCHEMA_NAME must be {PACKAGE}.{cls.__name__}")
        cls._FIELDS = tuple((name, proto_type) for name, _, proto_type in _fields(cls, header=False))
        cls._DOUBLES = tuple(name for name, t in cls._FIELDS if t == "repeated double")
        cls._PLAN = tuple((name, _CODES.get(t, _F_SCALAR)) for name, t in cls._FIELDS)
        cls._REPEATED = frozenset(name for name, t in cls._FIELDS if t.startswith("repeated "))
        cls._NORMALIZERS = tuple(
            (f.name, _NORMALIZE[f.metadata["pb"][1]]) for f in dataclasses.fields(cls)
        )
        cls._KW_DEFAULTS = tuple(
            (f.name, f.default)
            for f in dataclasses.fields(cls)
            if f.kw_only and not f.metadata["pb"][2] and f.default is not dataclasses.MISSING
        )
        cls._OPTIONAL = tuple(
            f.name
            for f in dataclasses.fields(cls)
            if f.default_factory is not dataclasses.MISSING and not f.metadata["pb"][2]
        )
        canon = {
            number: (name, _CANON_CODES[t])
            for name, number, t in _fields(cls, header=False)
            if t in _CANON_CODES
        }
        per_step = cls.__name__ in _CANONICAL_TYPES
        if per_step and len(canon) != len(cls._FIELDS):
            raise RuntimeError(f"{cls.__name__}: a field type _decode_canonical does not read")
        cls._CANON = canon if per_step else None
        empty = {"repeated double": _NO_DOUBLES, "repeated uint32": _NO_UINTS}
        cls._CANON_DEFAULTS = tuple((name, empty.get(t, 0)) for name, t in cls._FIELDS)
        cls._PB_CLASS = classes[cls.__name__]
        cls._WIRE_CLASS = wire[cls.__name__]


_FILE = _file_descriptor(doubles_as_bytes=False)
_FILE_DESCRIPTOR_SET = descriptor_pb2.FileDescriptorSet(file=[_FILE]).SerializeToString(
    deterministic=True
)
_PB = _message_classes(_FILE)
_bind(_PB, _message_classes(_file_descriptor(doubles_as_bytes=True)))


def schema_for(schema_name: str) -> bytes:
    """The serialized FileDescriptorSet holding `schema_name` (MCAP schema data, encoding "protobuf").

    Every message type shares the one file ``railvbi/v1/messages.proto``. KeyError for an unknown name.
    """
    if schema_name not in _BY_NAME:
        raise KeyError(f"{schema_name!r} is not a railvbi schema (known: {', '.join(_BY_NAME)})")
    return _FILE_DESCRIPTOR_SET


def protobuf_class(schema_name: str) -> type[ProtobufMessage]:
    """The standard protobuf class of `schema_name` ("railvbi.v1.Header" too), for tools and benchmarks.

    KeyError for an unknown name.
    """
    package, _, name = schema_name.rpartition(".")
    if package != PACKAGE or name not in _PB:
        raise KeyError(f"{schema_name!r} is not a railvbi schema")
    return _PB[name]


def proto_files() -> dict[str, str]:
    """The schema files shipped with the package: {"proto": path of the .proto text,
    "descriptor_set": path of the serialized FileDescriptorSet} (``tests/unit/test_messages.py``
    keeps them equal to ``proto_source()`` and ``schema_for``; ``write_proto_files`` makes them)."""
    from pathlib import Path

    base = Path(__file__).resolve().parent / PROTO_DIR / PROTO_FILE
    return {"proto": str(base), "descriptor_set": str(base.with_suffix(".binpb"))}


def write_proto_files(folder) -> list[str]:
    """Write ``<folder>/railvbi/v1/messages.proto`` and ``messages.binpb`` from the definitions
    (what a schema change regenerates); returns their paths."""
    from pathlib import Path

    proto = Path(folder) / PROTO_FILE
    proto.parent.mkdir(parents=True, exist_ok=True)
    proto.write_text(proto_source(), encoding="utf-8")
    desc = proto.with_suffix(".binpb")
    desc.write_bytes(_FILE_DESCRIPTOR_SET)
    return [str(proto), str(desc)]


def handshake_versions(cls: type[Message], data: bytes) -> tuple[int, int, str] | None:
    """``(schema_version, protocol_version, instance_id)`` of a ``Join`` or ``JoinReply`` of any
    schema version (fields 1.3, 7 and the instance id keep their numbers across versions), or
    None if ``data`` is not one: so that a version mismatch is refused with a reason instead of
    dropped as undecodable."""
    if cls not in (Join, JoinReply):
        raise ValueError(f"{cls.__name__} is not a handshake message")
    try:
        pb = cls._PB_CLASS.FromString(data)
    except (DecodeError, TypeError):
        return None
    if not pb.HasField("header"):
        return None
    return pb.header.schema_version, pb.protocol_version, pb.instance_id


def decode(schema_name: str, data: bytes) -> Message:
    """Decode `data` as the message type named `schema_name` (as recorded in MCAP)."""
    try:
        cls = _BY_NAME[schema_name]
    except KeyError:
        raise MessageError(f"{schema_name!r} is not a railvbi schema") from None
    return cls.from_bytes(data)


def proto_source() -> str:
    """The schema as .proto text (what the module docstring lists)."""
    lines = [
        "// The wire messages of railvbi (docs/protocol.md). Generated from",
        "// railvbi.distributed.messages; do not edit. The *_CURRENT values are the",
        "// versions this schema is: Header.schema_version, Join/JoinReply.protocol_version.",
        'syntax = "proto3";',
        "",
        f"package {PACKAGE};",
    ]
    names = {t: n for n, t in _PROTO_TYPES.items() if n != "Kind"}
    for ep in _FILE.enum_type:
        lines += ["", f"enum {ep.name} {{"]
        lines += [f"  {v.name} = {v.number};" for v in ep.value]
        lines.append("}")
    for mp in _FILE.message_type:
        lines += ["", f"message {mp.name} {{"]
        for ep in mp.enum_type:
            lines.append(f"  enum {ep.name} {{")
            lines += [f"    {v.name} = {v.number};" for v in ep.value]
            lines.append("  }")
        for fd in mp.field:
            if fd.type in (_FD.TYPE_MESSAGE, _FD.TYPE_ENUM):
                type_name = fd.type_name.rpartition(".")[2]
            else:
                type_name = names[(fd.type, fd.label)]
            lines.append(f"  {type_name} {fd.name} = {fd.number};")
        lines.append("}")
    return "\n".join(lines) + "\n"


# --- validation on receipt ----------------------------------------------------------------------------


def validate(
    msg: Message,
    *,
    run_id: str,
    step: int | None = None,
    lengths: Mapping[str, int] | None = None,
) -> None:
    """Check a received message; raise MessageError with a one-line reason if it is unusable.

    Checks: schema_version is SCHEMA_VERSION; run_id is `run_id`; step is `step` (if given);
    each repeated field named in `lengths` has that many values; every float is finite.
    A name in `lengths` that is not a repeated field of the message is a programming error
    (ValueError).
    """
    cls = type(msg)
    if msg.schema_version != SCHEMA_VERSION:
        raise MessageError(
            f"{_where(msg)}: schema_version {msg.schema_version}, expected {SCHEMA_VERSION}"
        )
    if msg.run_id != run_id:
        raise MessageError(f"{_where(msg)}: run_id {msg.run_id!r}, expected {run_id!r}", "wrong_run")
    if step is not None and msg.step != step:
        raise MessageError(f"{_where(msg)}: step {msg.step}, expected {step}", "wrong_step")
    values = msg.__dict__
    if lengths:
        repeated = cls._REPEATED
        for name, n in lengths.items():
            if name not in repeated:
                raise ValueError(f"{cls.__name__} has no repeated field {name!r}")
            if len(values[name]) != n:
                raise MessageError(
                    f"{_where(msg)}: {name} has {len(values[name])} values, expected {n}",
                    "wrong_length",
                )
    if not math.isfinite(msg.sim_time):
        raise MessageError(f"{_where(msg)}: sim_time is {msg.sim_time}", "non_finite")
    names = cls._DOUBLES
    if not names:
        return
    # every value finite: then the exact sum of each field (math.fsum of the values as floats:
    # no numpy ufunc, no warning) is finite; a non-finite value makes it inf or nan, or raises
    # (inf - inf), as does an overflow of finite values, and the values are then looked at one
    # by one (issue 23: about 20 µs instead of 35 on cold caches for a Solution)
    fsum = math.fsum
    total = 0.0
    try:
        for name in names:
            total += fsum(values[name].tolist())
    except (OverflowError, ValueError):
        total = math.nan
    if math.isfinite(total):
        return
    for name in names:
        a = values[name]
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise MessageError(f"{_where(msg)}: {name}[{bad[0]}] is {a[bad[0]]}", "non_finite")


def _where(msg: Message) -> str:
    """Which message a reason is about (made only when there is one to give)."""
    return f"{type(msg).__name__} step {msg.step} from {msg.sender!r}"


# --- the flexibility of BridgeData ----------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _triu(m: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.triu_indices(m)
    i.flags.writeable = j.flags.writeable = False
    return i, j


def pack_flexibility(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(flexibility_contacts, flexibility_upper)`` of ``BridgeData`` for the n_c x n_c F^B.

    The contacts are those whose row or column of F has a nonzero entry (ascending); the values
    are the upper triangle of F on them, row by row. Exact: every entry of F outside those rows
    and columns is zero, and :func:`unpack_flexibility` gives back the upper triangle bit for bit.
    """
    contacts = np.flatnonzero(F.any(axis=1) | F.any(axis=0))
    i, j = _triu(contacts.size)
    return contacts, F[contacts[i], contacts[j]]


def unpack_flexibility(contacts: np.ndarray, upper: np.ndarray, n_c: int) -> np.ndarray:
    """The n_c x n_c F^B of ``BridgeData``: the upper triangle as sent, mirrored below.

    ``contacts`` must be ascending and unique and ``upper`` hold m (m + 1) / 2 values for m
    contacts (:func:`validate_flexibility` checks both).
    """
    F = np.zeros(n_c * n_c)
    upper_at, lower_at = _flat_triu(np.asarray(contacts, dtype=np.int64).tobytes(), n_c)
    F[upper_at] = upper
    F[lower_at] = upper
    return F.reshape(n_c, n_c)


@functools.lru_cache(maxsize=8)
def _flat_triu(contacts: bytes, n_c: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices in an n_c x n_c matrix of the upper triangle on ``contacts`` (int64 bytes),
    row by row, and of its mirror image. Cached: the contacts on the bridge change only when a
    wheel enters or leaves it, so a run unpacks with a handful of index sets."""
    c = np.frombuffer(contacts, dtype=np.int64)
    if c.size and (c.min() < 0 or c.max() >= n_c):
        raise IndexError(f"flexibility contacts outside 0..{n_c - 1}")
    i, j = _triu(c.size)
    ci, cj = c[i], c[j]
    upper_at, lower_at = ci * n_c + cj, cj * n_c + ci
    upper_at.flags.writeable = lower_at.flags.writeable = False
    return upper_at, lower_at


def validate_flexibility(msg: BridgeData, n_c: int) -> None:
    """MessageError unless ``msg.flexibility_contacts`` are ascending, unique, below ``n_c``, and
    ``msg.flexibility_upper`` has m (m + 1) / 2 values for them."""
    c = msg.flexibility_contacts
    where = f"BridgeData step {msg.step} from {msg.sender!r}"
    if c.size and (c[-1] >= n_c or (c.size > 1 and not (c[1:] > c[:-1]).all())):
        raise MessageError(
            f"{where}: flexibility_contacts must be ascending, unique and < {n_c}", "wrong_length"
        )
    m = c.size
    if msg.flexibility_upper.size != m * (m + 1) // 2:
        raise MessageError(
            f"{where}: flexibility_upper has {msg.flexibility_upper.size} values, expected "
            f"{m * (m + 1) // 2} for {m} contacts",
            "wrong_length",
        )


# --- key expressions ---------------------------------------------------------------------------------

_CHUNK = r"[A-Za-z0-9_.-]{1,64}"
_SLOT = r"0|[1-9][0-9]*"
_PREFIX = "railvbi"

# Every key of a run is "railvbi/<run_id>/" + one of these. {name} is one key chunk.
_KEYS: dict[str, tuple[str, type[Message] | None]] = {
    "join": ("join/{claim}", Join),
    "join_channel": ("join", Join),  # the one recording channel of every Join
    "join_reply": ("interface/join-reply", JoinReply),
    "start": ("interface/start", Start),
    "vehicle_data": ("vehicle/{slot}/data", VehicleData),
    "bridge_data": ("bridge/data", BridgeData),
    "solution": ("interface/solution", Solution),
    "control": ("interface/control", Control),
    "dropped": ("interface/dropped", Dropped),  # recorded, never published
    "checkpoint": ("interface/checkpoint", Checkpoint),
    "vehicle_checkpoint": ("vehicle/{slot}/checkpoint", CheckpointAck),
    "bridge_checkpoint": ("bridge/checkpoint", CheckpointAck),
    "alive": ("alive/{participant}", None),  # liveliness tokens: no payload
}
_PLACEHOLDER = re.compile(r"\{(\w+)\}")
_KEY_RE = [
    (
        re.compile(
            rf"{_PREFIX}/(?:{_CHUNK})/"
            + _PLACEHOLDER.sub(lambda m: f"(?:{_SLOT if m[1] == 'slot' else _CHUNK})", template)
        ),
        cls,
    )
    for template, cls in _KEYS.values()
]


def _check_chunk(what: str, value: object) -> str:
    if not isinstance(value, str) or not re.fullmatch(_CHUNK, value):
        raise ValueError(f"{what} must be 1 to 64 characters from A-Z a-z 0-9 _ . - (got {value!r})")
    return value


@dataclass(frozen=True)
class Keys:
    """Every key expression of run `run_id`: the only place keys are spelled.

    run_id : 1 to 64 characters from ``A-Z a-z 0-9 _ . -`` (ValueError otherwise); join claims
    and participant names follow the same rule.

    Who publishes what (what a router's access control enforces, :mod:`railvbi.distributed.certs`): the
    interface everything under ``interface/``; the bridge ``bridge/data`` and ``join/bridge``;
    vehicle k ``vehicle/k/data`` and ``join/vehicle<k>``; each participant its own
    ``alive/<name>`` token.
    """

    run_id: str

    def __post_init__(self) -> None:
        _check_chunk("run_id", self.run_id)

    def _key(self, name: str, **chunks: str | int) -> str:
        return f"{_PREFIX}/{self.run_id}/" + _KEYS[name][0].format(**chunks)

    def _all(self, name: str) -> str:
        return f"{_PREFIX}/{self.run_id}/" + _PLACEHOLDER.sub("*", _KEYS[name][0])

    def join(self, claim: str) -> str:
        """Where a process asks to join as ``claim`` ("bridge", "vehicle<k>" or "vehicle")."""
        return self._key("join", claim=_check_chunk("claim", claim))

    @property
    def join_all(self) -> str:
        return self._all("join")

    @property
    def join_channel(self) -> str:
        """The recording channel of every Join, whatever its claim (``railvbi/<run>/join``)."""
        return self._key("join_channel")

    @property
    def join_reply(self) -> str:
        """Every JoinReply (a process finds its own by ``instance_id``)."""
        return self._key("join_reply")

    @property
    def dropped(self) -> str:
        """The recording channel of the interface's ``Dropped`` records."""
        return self._key("dropped")

    @property
    def start(self) -> str:
        return self._key("start")

    def vehicle_data(self, slot: int) -> str:
        slot = operator.index(slot)
        if slot < 0:
            raise ValueError(f"slot must be >= 0 (got {slot})")
        return self._key("vehicle_data", slot=slot)

    @property
    def vehicle_data_all(self) -> str:
        return self._all("vehicle_data")

    @property
    def bridge_data(self) -> str:
        return self._key("bridge_data")

    @property
    def solution(self) -> str:
        return self._key("solution")

    @property
    def control(self) -> str:
        return self._key("control")

    @property
    def checkpoint(self) -> str:
        """The interface's ``Checkpoint`` orders and records."""
        return self._key("checkpoint")

    def vehicle_checkpoint(self, slot: int) -> str:
        """Vehicle ``slot``'s ``CheckpointAck``."""
        slot = operator.index(slot)
        if slot < 0:
            raise ValueError(f"slot must be >= 0 (got {slot})")
        return self._key("vehicle_checkpoint", slot=slot)

    @property
    def vehicle_checkpoint_all(self) -> str:
        return self._all("vehicle_checkpoint")

    @property
    def bridge_checkpoint(self) -> str:
        """The bridge's ``CheckpointAck``."""
        return self._key("bridge_checkpoint")

    def alive(self, participant: str) -> str:
        return self._key("alive", participant=_check_chunk("participant", participant))

    @property
    def alive_all(self) -> str:
        return self._all("alive")

    @property
    def everything(self) -> str:
        return f"{_PREFIX}/{self.run_id}/**"


def schema_name_for_key(key: str) -> str:
    """The schema name of the messages published on concrete key `key` (any run).

    ValueError for a liveliness key (``alive/...``: no payload) or a key that is not railvbi's.
    """
    for pattern, cls in _KEY_RE:
        if pattern.fullmatch(key):
            if cls is None:
                raise ValueError(f"{key!r} is a liveliness key: it carries no message")
            return cls.SCHEMA_NAME
    raise ValueError(f"{key!r} is not a railvbi message key")
