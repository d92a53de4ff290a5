"""Wire messages (railvbi.distributed.messages): round trips, golden bytes, validation, keys, MCAP
decoding.

The golden files tests/reference/messages/<SchemaName>-v<SCHEMA_VERSION>.bin hold the encoding of
EXAMPLES below (the -v1 and -v2 files beside them are the previous schemas, kept for the record).
They were written once with

    python tests/unit/test_messages.py --regenerate

(which also rewrites the schema files shipped with the package, src/railvbi/distributed/proto/:
the .proto text and its FileDescriptorSet) and are committed, so any change of the wire format
makes test_golden_* fail. Regenerate them
only together with a SCHEMA_VERSION bump (or a deliberate, reviewed wire change).
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import json
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from railvbi.distributed import messages
from railvbi.distributed.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    BridgeData,
    Checkpoint,
    CheckpointAck,
    Control,
    Dropped,
    Join,
    JoinReply,
    Keys,
    Message,
    MessageError,
    Solution,
    Start,
    VehicleData,
    decode,
    pack_flexibility,
    protobuf_class,
    schema_for,
    schema_name_for_key,
    unpack_flexibility,
    validate,
    validate_flexibility,
)

GOLDEN = Path(__file__).resolve().parents[1] / "reference" / "messages"
RUN = "golden-run"

# Finite doubles that are easy to lose on the way: signed zero, the smallest subnormal, the
# smallest normal, the largest double, values that are not exact in decimal.
SPECIAL = [0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, -1.0 / 3.0, 0.1, -2.5e-7]


def _ramp(n: int, scale: float) -> list[float]:
    """n distinct values from exact arithmetic only (no libm), so the same on every machine."""
    return [(k - n / 2) * scale / 7.0 for k in range(n)]


def _examples() -> dict[str, Message]:
    """One fixed message of each type: the content of the golden files."""
    head = dict(run_id=RUN, step=7, sim_time=0.007)
    examples: list[Message] = [
        Join(
            **head,
            sender="4f1c2a9e",
            role="vehicle",
            instance_id="4f1c2a9e",
            scenario_sha256="0123456789abcdef" * 4,
            requested_slot=-1,
            software_version="0.1.0",
        ),
        JoinReply(
            **head,
            sender="interface",
            instance_id="4f1c2a9e",
            accepted=True,
            reason="",
            slot=2,
            participant="vehicle-2",
        ),
        Start(
            **head,
            sender="interface",
            participants=("bridge", "vehicle-0", "vehicle-1"),
            n_steps=2**40 + 1,
            r0=_ramp(8, 1e-3),
            rate=_ramp(8, 1e-2),
            accel=SPECIAL,
        ),
        VehicleData(
            **head,
            sender="vehicle-2",
            slot=2,
            d=[0.1, -0.0, 5e-324, -2.5e-7],
            flexibility=_ramp(16, 1e-9),
            u=_ramp(10, 1e-2),
            a=_ramp(10, 3.0),
            lam=_ramp(4, 7e4),
            xi=_ramp(8, 1e-4),
            creep_flexibility=_ramp(5, 1e-9),
        ),
        BridgeData(
            **head,
            sender="bridge",
            d=SPECIAL,
            flexibility_contacts=[0, 2, 3, 7, 300, 2**32 - 1],
            flexibility_upper=_ramp(21, 1e-10),
            uz=_ramp(3, 1e-3),
            az=[-0.0, 0.25, -1e-300],
            uy=_ramp(3, 1e-4),
            ay=[1e-300, -0.5, 0.0],
        ),
        Solution(**head, sender="interface", lam=_ramp(8, 6e4), uf=_ramp(8, 1e-4), creep=_ramp(4, 3e3)),
        Control(
            **head,
            sender="interface",
            kind=Control.Kind.ABORT,
            reason="vehicle-1 lost (no liveliness)",
            lost_participant="vehicle-1",
        ),
        Dropped(
            **head,
            sender="interface",
            key="railvbi/golden-run/vehicle/2/data",
            kind="non_finite",
            reason="VehicleData step 7 from 'vehicle2': a[1] is nan",
            size=2**33 + 5,
            count=1,
        ),
        Checkpoint(
            **head,
            sender="interface",
            kind=Checkpoint.Kind.COMPLETE,
            participants=("vehicle0", "bridge", "interface"),
            sha256=("ab" * 32, "cd" * 32, "ef" * 32),
            manifest_sha256="0123456789abcdef" * 4,
        ),
        CheckpointAck(
            **head,
            sender="vehicle2",
            kind=CheckpointAck.Kind.SAVED,
            file="vehicle2-000000007.npz",
            size=2**33 + 7,
            sha256="fe" * 32,
        ),
    ]
    return {msg.SCHEMA_NAME: msg for msg in examples}


EXAMPLES = _examples()
NAMES = list(EXAMPLES)


PROTO_ROOT = Path(messages.__file__).resolve().parent / messages.PROTO_DIR


def golden_path(schema_name: str) -> Path:
    return GOLDEN / f"{schema_name}-v{SCHEMA_VERSION}.bin"


def regenerate() -> None:
    """Write the golden files from EXAMPLES (run once; see the module docstring)."""
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for name, msg in EXAMPLES.items():
        golden_path(name).write_bytes(msg.to_bytes())
        print(f"wrote {golden_path(name)}")
    # the schema files shipped with the package (test_proto_files_are_the_definitions)
    for path in messages.write_proto_files(PROTO_ROOT):
        print(f"wrote {path}")


def field_values(msg: Message) -> dict[str, object]:
    """Every field of `msg`, arrays as (dtype, shape, raw bytes): equal means bitwise equal."""
    out: dict[str, object] = {}
    for f in dataclasses.fields(msg):
        value = getattr(msg, f.name)
        if isinstance(value, np.ndarray):
            value = (value.dtype.str, value.shape, value.tobytes())
        elif isinstance(value, float):
            value = struct.pack("<d", value)
        out[f.name] = value
    return out


def standard_encode(msg: Message, pb_class=None) -> bytes:
    """The usual protobuf way: the standard class, field.extend(array.tolist()) for arrays."""
    pb = (pb_class or protobuf_class(msg.SCHEMA_NAME))()
    h = pb.header
    h.run_id, h.step, h.schema_version = msg.run_id, msg.step, msg.schema_version
    h.sender, h.sim_time, h.epoch = msg.sender, msg.sim_time, msg.epoch
    body = {f.name for f in dataclasses.fields(msg)} - {
        "run_id",
        "step",
        "sender",
        "sim_time",
        "schema_version",
        "epoch",
    }
    for name in body:
        value = getattr(msg, name)
        if isinstance(value, np.ndarray):
            getattr(pb, name).extend(value.tolist())
        elif isinstance(value, tuple):
            getattr(pb, name).extend(value)
        else:
            setattr(pb, name, value)
    return pb.SerializeToString(deterministic=True)


def with_arrays(msg: Message, values: list[float]) -> Message:
    """`msg` with every repeated double field replaced by `values`."""
    arrays = {f.name: values for f in dataclasses.fields(msg) if _is_doubles(getattr(msg, f.name))}
    return dataclasses.replace(msg, **arrays)


def _is_doubles(value) -> bool:
    return isinstance(value, np.ndarray) and value.dtype == np.float64


# --- round trips -------------------------------------------------------------------------------------

NASTY = [
    *SPECIAL,
    float("nan"),
    struct.unpack("<d", struct.pack("<Q", 0x7FF8_0000_0000_0123))[0],  # NaN with a payload
    struct.unpack("<d", struct.pack("<Q", 0xFFF0_0000_0000_0001))[0],  # signalling NaN, sign set
    float("inf"),
    -float("inf"),
    -5e-324,
]


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("arrays", ["example", "nasty", "empty"])
def test_round_trip_is_bitwise_exact(name, arrays):
    """from_bytes(to_bytes(m)) has every field of m, arrays bit for bit (NaN payloads, -0.0 too)."""
    msg = EXAMPLES[name]
    if arrays == "nasty":
        msg = with_arrays(msg, NASTY)
    elif arrays == "empty":
        msg = with_arrays(msg, [])
    back = type(msg).from_bytes(msg.to_bytes())
    assert type(back) is type(msg)
    assert field_values(back) == field_values(msg)
    assert back == msg
    assert decode(name, msg.to_bytes()) == msg
    for f in dataclasses.fields(back):
        value = getattr(back, f.name)
        if isinstance(value, np.ndarray):
            assert value.dtype in (np.float64, np.int64) and value.ndim == 1
            assert not value.flags.writeable


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("arrays", ["example", "nasty", "empty", "strided", "big-endian"])
def test_encode_gives_the_bytes_of_to_bytes(name, arrays):
    """cls.encode(**fields) (the senders' path, no message made) is byte for byte
    cls(**fields).to_bytes(), also for NaN payloads, non-contiguous and big-endian arrays."""
    msg = EXAMPLES[name]
    if arrays == "nasty":
        msg = with_arrays(msg, NASTY)
    elif arrays == "empty":
        msg = with_arrays(msg, [])
    values = {f.name: getattr(msg, f.name) for f in dataclasses.fields(msg)}
    for k, v in values.items():
        if _is_doubles(v) and arrays == "strided":
            values[k] = np.repeat(v, 2)[::2]  # a view with stride 16
        elif _is_doubles(v) and arrays == "big-endian":
            values[k] = v.astype(">f8")
    assert type(msg).encode(**values) == type(msg)(**values).to_bytes() == msg.to_bytes()
    values.pop("schema_version")  # the default, as for the constructor
    assert type(msg).encode(**values) == msg.to_bytes()


def test_encode_refuses_what_the_constructor_refuses():
    """Missing or unknown fields (TypeError), 2-D arrays and wrong types: as the constructor."""
    values = {f.name: getattr(VD, f.name) for f in dataclasses.fields(VD)}
    with pytest.raises(TypeError, match="u"):
        VehicleData.encode(**{k: v for k, v in values.items() if k != "u"})
    with pytest.raises(TypeError, match="extra"):
        VehicleData.encode(**values, extra=1)
    with pytest.raises(ValueError, match=r"VehicleData\.d: expected a 1-D"):
        VehicleData.encode(**{**values, "d": np.zeros((2, 2))})
    with pytest.raises(TypeError, match=r"VehicleData\.sender"):
        VehicleData.encode(**{**values, "sender": 3})
    with pytest.raises(ValueError, match="cannot encode"):
        VehicleData.encode(**{**values, "slot": 1 << 40})


@pytest.mark.parametrize("name", NAMES)
def test_encoding_is_the_standard_protobuf_encoding(name):
    """The fast encoder writes exactly what field.extend(array.tolist()) on the standard class writes,
    and the standard class reads it back to the same values."""
    msg = with_arrays(EXAMPLES[name], NASTY)
    data = msg.to_bytes()
    assert data == standard_encode(msg)
    pb = protobuf_class(name).FromString(data)
    for f in dataclasses.fields(msg):
        value = getattr(msg, f.name)
        if isinstance(value, np.ndarray):
            assert np.array(getattr(pb, f.name), dtype=value.dtype).tobytes() == value.tobytes()


def _unpacked_class(name: str):
    """The standard schema with [packed = false] on every repeated double: another legal encoder."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_for(name))
    for mp in fds.file[0].message_type:
        for fd in mp.field:
            if fd.label == fd.LABEL_REPEATED and fd.type == fd.TYPE_DOUBLE:
                fd.options.packed = False
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fds.file[0])
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


@pytest.mark.parametrize("name", ["railvbi.v1.Start", "railvbi.v1.VehicleData", "railvbi.v1.BridgeData"])
def test_other_legal_encodings_decode_to_the_same_message(name):
    """Unpacked repeated doubles, and a repeated field split over two records, decode correctly."""
    msg = with_arrays(EXAMPLES[name], NASTY)
    assert messages._decode_fast(type(msg), msg.to_bytes()) == msg  # the fast path takes our bytes
    unpacked = standard_encode(msg, _unpacked_class(name))
    assert unpacked != msg.to_bytes()
    assert messages._decode_fast(type(msg), unpacked) is None  # ... but not these
    assert type(msg).from_bytes(unpacked) == msg

    # a second record of the same repeated field appends to it (protobuf merge semantics)
    pb = protobuf_class(name)()
    doubles = [f.name for f in dataclasses.fields(msg) if _is_doubles(getattr(msg, f.name))]
    getattr(pb, doubles[0]).extend([1.5, -0.0])
    split = msg.to_bytes() + pb.SerializeToString()
    expected = dataclasses.replace(msg, **{doubles[0]: [*getattr(msg, doubles[0]).tolist(), 1.5, -0.0]})
    assert type(msg).from_bytes(split) == expected


PER_STEP = ["railvbi.v1.VehicleData", "railvbi.v1.BridgeData", "railvbi.v1.Solution"]


def _same_decoding(got: Message, expected: Message) -> None:
    """The same message as the protobuf decoders give: field order, types, arrays bit for bit,
    read-only and aligned."""
    assert type(got) is type(expected)
    assert list(got.__dict__) == list(expected.__dict__)
    for name, value in got.__dict__.items():
        other = expected.__dict__[name]
        if isinstance(value, np.ndarray):
            assert value.dtype == other.dtype and value.shape == other.shape, name
            assert value.tobytes() == other.tobytes(), name
            assert not value.flags.writeable and not other.flags.writeable, name
            assert value.flags.aligned, name  # as protobuf's: numpy computes with them alike
        else:
            assert type(value) is type(other), name
            assert value == other or (value != value and other != other), name


def _protobuf_decoding(cls, data: bytes) -> Message | None:
    """What the protobuf decoders (``from_bytes`` without the canonical decoder) make of
    ``data``, an empty array as the shared empty one; None: refused."""
    msg = messages._decode_fast(cls, data)
    if msg is not None:
        return msg
    try:
        pb = cls._PB_CLASS.FromString(data)
        if messages._has_unknown_fields(pb):
            return None
        header = messages._check_header(cls, pb, data)
        msg = cls(**header, **{name: getattr(pb, name) for name, _ in cls._FIELDS})
    except Exception:  # DecodeError, MessageError, TypeError, ValueError: from_bytes refuses
        return None
    for name, value in list(msg.__dict__.items()):
        if isinstance(value, np.ndarray) and not value.size:
            msg.__dict__[name] = (
                messages._NO_DOUBLES if value.dtype == np.float64 else messages._NO_UINTS
            )
    return msg


@pytest.mark.parametrize("name", PER_STEP)
def test_the_canonical_decoder_gives_what_the_protobuf_decoders_give(name):
    """The per-step messages' decoder of bytes operations (``_decode_canonical``) reads every
    message ``to_bytes`` writes (nasty doubles, empty fields, big steps and epochs, negative
    slots, non-ASCII ids) to the message the protobuf decoders make; of bytes changed at random
    (a byte, a cut, an insertion) it gives either that same message or None (and the protobuf
    decoders decide), never another one."""
    rng = np.random.default_rng(23)
    cls = type(EXAMPLES[name])
    taken = deferred = 0
    for trial in range(60):
        msg = with_arrays(EXAMPLES[name], NASTY) if trial % 3 == 0 else EXAMPLES[name]
        if trial % 3 == 2:
            msg = with_arrays(msg, [])
        change: dict = dict(
            run_id=["golden-run", "ü-run", ""][trial % 3],
            step=[0, 1, 127, 128, 1 << 40, (1 << 64) - 1][trial % 6],
            sender=["interface", "vehicle3", ""][trial % 3],
            sim_time=[0.0, -0.0, 1.25e-3 * trial, float("nan")][trial % 4],
            epoch=[0, 3, (1 << 32) - 1][trial % 3],
        )
        if cls is VehicleData:
            change["slot"] = [0, 5, -1, (1 << 31) - 1, -(1 << 31)][trial % 5]
        if cls is BridgeData and trial % 2:
            k = 1 + trial % 5
            contacts = np.sort(rng.choice(1 << 32, k, replace=False))
            change.update(flexibility_contacts=contacts, flexibility_upper=rng.random(k * (k + 1) // 2))
        msg = dataclasses.replace(msg, **change)
        data = msg.to_bytes()
        got = messages._decode_canonical(cls, data)
        assert got is not None
        _same_decoding(got, messages._decode_fast(cls, data))
        assert cls.from_bytes(data) == msg
        for _ in range(40):
            changed = bytearray(data)
            where = int(rng.integers(len(data)))
            how = rng.random()
            if how < 0.4:
                changed[where] = int(rng.integers(256))
            elif how < 0.7:
                del changed[where:]
            else:
                changed.insert(where, int(rng.integers(256)))
            got = messages._decode_canonical(cls, bytes(changed))
            if got is None:
                deferred += 1
                continue
            taken += 1
            expected = _protobuf_decoding(cls, bytes(changed))
            assert expected is not None, "the canonical decoder took bytes protobuf refuses"
            _same_decoding(got, expected)
    assert taken > 100 and deferred > 100  # both branches were exercised


def test_the_canonical_decoder_defers_other_layouts_and_types():
    """Unpacked doubles, a field given twice, unknown fields, another schema version: None
    (the protobuf decoders read or refuse them); the other message types never take it."""
    msg = with_arrays(EXAMPLES["railvbi.v1.VehicleData"], NASTY)
    unpacked = standard_encode(msg, _unpacked_class("railvbi.v1.VehicleData"))
    assert messages._decode_canonical(VehicleData, unpacked) is None
    assert VehicleData.from_bytes(unpacked) == msg
    pb = protobuf_class("railvbi.v1.VehicleData")()
    pb.d.extend([1.5])
    assert messages._decode_canonical(VehicleData, msg.to_bytes() + pb.SerializeToString()) is None
    unknown = msg.to_bytes() + b"\x98\x06\x01"  # field 99, a varint
    assert messages._decode_canonical(VehicleData, unknown) is None
    with pytest.raises(MessageError, match="fields this type does not have"):
        VehicleData.from_bytes(unknown)
    other = dataclasses.replace(msg, schema_version=SCHEMA_VERSION + 1).to_bytes()
    assert messages._decode_canonical(VehicleData, other) is None
    with pytest.raises(MessageError, match="schema_version"):
        VehicleData.from_bytes(other)
    for cls in MESSAGE_TYPES:
        assert (cls._CANON is not None) == (cls in (VehicleData, BridgeData, Solution))


@pytest.mark.parametrize(
    "values, bad",
    [
        ([1e308, 1e308, -1e308], None),  # finite, but their sum overflows: accepted
        ([float("inf"), 1.0], 0),
        ([1.0, -float("inf"), float("inf")], 1),
        ([2.0, float("nan")], 1),
        ([-float("inf"), -1e308, -1e308], 0),
    ],
)
def test_validate_finds_every_non_finite_value(values, bad):
    """The finiteness check by exact sums: a finite message passes whatever its sums do; a
    non-finite value is named, as by the element-wise check."""
    msg = dataclasses.replace(VD, u=values + [0.0] * (10 - len(values)))
    if bad is None:
        validate(msg, run_id=RUN, step=7, lengths=VD_LENGTHS)
        return
    with pytest.raises(MessageError, match=rf"u\[{bad}\] is") as info:
        validate(msg, run_id=RUN, step=7, lengths=VD_LENGTHS)
    assert info.value.kind == "non_finite"


# --- golden bytes ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_golden_bytes_are_reproduced(name):
    """Encoding the example gives the committed bytes exactly (a wire change fails here)."""
    path = golden_path(name)
    assert path.is_file(), f"{path} missing: see tests/reference/messages/README.md"
    assert EXAMPLES[name].to_bytes() == path.read_bytes()


@pytest.mark.parametrize("name", NAMES)
def test_golden_bytes_decode_to_the_example(name):
    back = decode(name, golden_path(name).read_bytes())
    assert field_values(back) == field_values(EXAMPLES[name])
    validate(back, run_id=RUN, step=7)


def test_every_message_type_has_an_example():
    assert sorted(NAMES) == sorted(cls.SCHEMA_NAME for cls in MESSAGE_TYPES)


# --- validation --------------------------------------------------------------------------------------

VD = EXAMPLES["railvbi.v1.VehicleData"]
BD = EXAMPLES["railvbi.v1.BridgeData"]
VD_LENGTHS = {"d": 4, "flexibility": 16, "u": 10, "a": 10, "lam": 4}


def test_validate_accepts_a_good_message():
    validate(VD, run_id=RUN, step=7, lengths=VD_LENGTHS)
    validate(EXAMPLES["railvbi.v1.Start"], run_id=RUN, lengths={"participants": 3, "r0": 8})


def _from_bytes(cls, data):
    return lambda: cls.from_bytes(data)


def _validate(msg, **kwargs):
    kwargs.setdefault("run_id", RUN)
    return lambda: validate(msg, **kwargs)


def _control_with_kind(kind: int) -> bytes:
    pb = protobuf_class("railvbi.v1.Control").FromString(EXAMPLES["railvbi.v1.Control"].to_bytes())
    pb.kind = kind
    return pb.SerializeToString()


BAD = {
    "wrong run_id": (_validate(VD, run_id="other-run"), "run_id 'golden-run', expected 'other-run'"),
    "wrong step": (_validate(VD, step=8), "step 7, expected 8"),
    "wrong length": (_validate(VD, lengths={**VD_LENGTHS, "u": 12}), "u has 10 values, expected 12"),
    "nan": (_validate(dataclasses.replace(VD, a=[0.0, float("nan")] + [0.0] * 8)), "a[1] is nan"),
    "inf": (_validate(dataclasses.replace(VD, lam=[float("inf")] * 4)), "lam[0] is inf"),
    "-inf sim_time": (_validate(dataclasses.replace(VD, sim_time=-float("inf"))), "sim_time is -inf"),
    "wrong schema_version": (
        _validate(dataclasses.replace(VD, schema_version=SCHEMA_VERSION + 1)),
        f"schema_version {SCHEMA_VERSION + 1}, expected {SCHEMA_VERSION}",
    ),
    "wrong schema_version bytes": (
        _from_bytes(VehicleData, dataclasses.replace(VD, schema_version=SCHEMA_VERSION + 1).to_bytes()),
        f"schema_version {SCHEMA_VERSION + 1}, expected {SCHEMA_VERSION}",
    ),
    "previous schema_version (v2 golden bytes)": (
        _from_bytes(VehicleData, (GOLDEN / "railvbi.v1.VehicleData-v2.bin").read_bytes()),
        f"schema_version 2, expected {SCHEMA_VERSION}",
    ),
    "previous schema_version (v1 golden bytes)": (
        _from_bytes(VehicleData, (GOLDEN / "railvbi.v1.VehicleData-v1.bin").read_bytes()),
        f"schema_version 1, expected {SCHEMA_VERSION}",
    ),
    "no header": (_from_bytes(VehicleData, b""), "no header"),
    "garbage bytes": (_from_bytes(VehicleData, b"\xff\xff\xff\xff"), "undecodable bytes"),
    "truncated bytes": (_from_bytes(BridgeData, BD.to_bytes()[:-3]), "undecodable"),
    "not bytes": (_from_bytes(VehicleData, "a str"), "undecodable bytes (a str, not bytes)"),
    "VehicleData bytes as BridgeData": (_from_bytes(BridgeData, VD.to_bytes()), "another message type"),
    "BridgeData bytes as Solution": (
        _from_bytes(Solution, BD.to_bytes()),
        "another message type",
    ),
    "Solution bytes as VehicleData": (
        _from_bytes(VehicleData, EXAMPLES["railvbi.v1.Solution"].to_bytes()),
        "another message type",
    ),
    "JoinReply bytes as Control": (
        _from_bytes(Control, EXAMPLES["railvbi.v1.JoinReply"].to_bytes()),
        "another message type",
    ),
    "VehicleData bytes as Join": (_from_bytes(Join, VD.to_bytes()), "bad UTF-8"),
    "unknown Control kind": (
        _from_bytes(Control, _control_with_kind(7)),
        "7 is not a valid Control.Kind",
    ),
    "unknown schema": (
        lambda: decode("railvbi.v1.X", VD.to_bytes()),
        "'railvbi.v1.X' is not a railvbi schema",
    ),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_messages_are_refused_with_a_reason(case):
    action, reason = BAD[case]
    with pytest.raises(MessageError) as info:
        action()
    text = str(info.value)
    assert reason in text
    assert "\n" not in text


def test_validate_messages_name_the_sender():
    with pytest.raises(MessageError, match=r"^VehicleData step 7 from 'vehicle-2': step 7, expected 9$"):
        validate(VD, run_id=RUN, step=9)


def test_lengths_naming_a_missing_field_is_a_programming_error():
    with pytest.raises(ValueError, match="has no repeated field 'uz'") as info:
        validate(VD, run_id=RUN, lengths={"uz": 3})
    assert not isinstance(info.value, MessageError)


@pytest.mark.parametrize(
    "change, kind",
    [
        (dict(run_id="other"), "wrong_run"),
        (dict(step=8), "wrong_step"),
        (dict(u=[0.0] * 3), "wrong_length"),
        (dict(a=[float("nan")] * 10), "non_finite"),
        (dict(sim_time=float("inf")), "non_finite"),
    ],
)
def test_validation_errors_say_their_kind(change, kind):
    """MessageError.kind names the drop kind the nodes count (messages.DROP_KINDS)."""
    with pytest.raises(MessageError) as info:
        validate(dataclasses.replace(VD, **change), run_id=RUN, step=7, lengths=VD_LENGTHS)
    assert info.value.kind == kind and kind in messages.DROP_KINDS
    with pytest.raises(MessageError) as info:
        VehicleData.from_bytes(b"\xff")
    assert info.value.kind == "undecodable"


# --- the flexibility of BridgeData --------------------------------------------------------------------


def _bridge_like_flexibility(n_c: int, on: list[int], seed: int) -> np.ndarray:
    """An SPD matrix on contacts `on` (zero rows and columns elsewhere) that is *not* exactly
    symmetric, as a product Ws (G Ws^T) computed in floating point may not be."""
    rng = np.random.default_rng(seed)
    W = rng.standard_normal((len(on), 3 * n_c))
    G = rng.standard_normal((3 * n_c, 3 * n_c))
    G = G @ G.T * 1e-9
    F = np.zeros((n_c, n_c))
    F[np.ix_(on, on)] = (W @ (W @ G).T).T  # the bridge solver's evaluation order
    return F


def test_flexibility_round_trip_keeps_the_upper_triangle_bit_for_bit():
    """pack -> encode -> decode -> unpack gives the upper triangle of F^B exactly; the lower
    triangle is its mirror; rows and columns of contacts off the bridge are zero."""
    n_c, on = 24, [2, 3, 4, 5, 9, 10, 11, 17]
    F = _bridge_like_flexibility(n_c, on, 0)
    assert not np.array_equal(F, F.T)  # the case that matters: not exactly symmetric
    contacts, upper = pack_flexibility(F)
    assert contacts.tolist() == on and upper.size == len(on) * (len(on) + 1) // 2
    msg = dataclasses.replace(BD, flexibility_contacts=contacts, flexibility_upper=upper)
    back = BridgeData.from_bytes(msg.to_bytes())
    validate_flexibility(back, n_c)
    G = unpack_flexibility(back.flexibility_contacts, back.flexibility_upper, n_c)
    iu = np.triu_indices(n_c)
    assert G[iu].tobytes() == F[iu].tobytes()
    assert np.array_equal(G, G.T)
    off = [i for i in range(n_c) if i not in on]
    assert not G[off].any() and not G[:, off].any()
    assert not unpack_flexibility(*pack_flexibility(np.zeros((5, 5))), 5).any()


def test_interface_solve_reads_only_the_upper_triangle():
    """solve_interface with the unpacked F^B gives the same lam and u^f, bit for bit, as with
    the bridge's own (not exactly symmetric) F^B: why sending the upper triangle is exact."""
    from railvbi.interface.llm import solve_interface

    n_c, on = 12, list(range(3, 12))
    FB = _bridge_like_flexibility(n_c, on, 1)
    rng = np.random.default_rng(2)
    FV = np.diag(rng.uniform(1e-9, 2e-9, n_c))
    dV, dB, r = (rng.standard_normal(n_c) * 1e-3 for _ in range(3))
    full = solve_interface(FV, dV, FB, dB, r)
    packed = solve_interface(FV, dV, unpack_flexibility(*pack_flexibility(FB), n_c), dB, r)
    for a, b in zip(full, packed, strict=True):
        assert a.tobytes() == b.tobytes()


@pytest.mark.parametrize(
    "contacts, n_upper, problem",
    [
        ([0, 0, 1], 6, "ascending, unique"),
        ([2, 1], 3, "ascending, unique"),
        ([0, 24], 3, "ascending, unique and < 24"),
        ([0, 1], 4, "expected 3 for 2 contacts"),
    ],
)
def test_bad_flexibility_layouts_are_refused(contacts, n_upper, problem):
    msg = dataclasses.replace(BD, flexibility_contacts=contacts, flexibility_upper=[1.0] * n_upper)
    with pytest.raises(MessageError, match=problem) as info:
        validate_flexibility(msg, 24)
    assert info.value.kind == "wrong_length"


@pytest.mark.parametrize("bad", [[-1], [2**32], [1.5], [[1, 2]]])
def test_bad_contact_indices_are_refused_on_construction(bad):
    with pytest.raises((TypeError, ValueError), match="BridgeData.flexibility_contacts"):
        dataclasses.replace(BD, flexibility_contacts=bad)


# --- construction ------------------------------------------------------------------------------------


def test_arrays_are_copied_and_read_only():
    d = np.array([1.0, 2.0, 3.0, 4.0])
    msg = dataclasses.replace(VD, d=d)
    d[0] = 99.0
    assert msg.d[0] == 1.0
    with pytest.raises(ValueError):
        msg.d[0] = 5.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        msg.step = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    "change, error",
    [
        (dict(d=np.zeros((2, 2))), "VehicleData.d: expected a 1-D"),
        (dict(d=["x"]), "VehicleData.d"),
        (dict(slot=1.5), "VehicleData.slot"),
        (dict(sender=3), "VehicleData.sender: expected a str"),
    ],
)
def test_bad_construction_is_refused(change, error):
    with pytest.raises((TypeError, ValueError), match=error):
        dataclasses.replace(VD, **change)


def test_bad_participants_and_kind_are_refused():
    with pytest.raises(TypeError, match="one string"):
        dataclasses.replace(EXAMPLES["railvbi.v1.Start"], participants="bridge")
    with pytest.raises(ValueError, match="Control.kind"):
        dataclasses.replace(EXAMPLES["railvbi.v1.Control"], kind=5)


def test_out_of_range_integers_fail_to_encode():
    with pytest.raises(ValueError, match="cannot encode VehicleData"):
        dataclasses.replace(VD, step=-1).to_bytes()


def test_equality_is_bitwise():
    zero = dataclasses.replace(VD, sim_time=0.0)
    assert zero != dataclasses.replace(VD, sim_time=-0.0)
    assert with_arrays(VD, [float("nan")]) == with_arrays(VD, [float("nan")])
    assert hash(VD) == hash(VehicleData.from_bytes(VD.to_bytes()))


# --- schema ------------------------------------------------------------------------------------------


def test_docstring_lists_the_schema():
    """The .proto listing in the module docstring is the schema the code builds."""
    assert textwrap.indent(messages.proto_source(), "    ").rstrip() in messages.__doc__


def test_proto_files_are_the_definitions():
    """The schema files shipped with the package cannot drift from the dataclasses: the .proto
    text is ``proto_source()`` and the descriptor set is ``schema_for`` (regenerate them with
    ``--regenerate``)."""
    files = messages.proto_files()
    assert Path(files["proto"]).read_text(encoding="utf-8") == messages.proto_source()
    assert Path(files["descriptor_set"]).read_bytes() == messages.schema_for(Join.SCHEMA_NAME)
    assert Path(files["proto"]).is_relative_to(PROTO_ROOT)


def test_proto_text_carries_the_versions():
    """A participant built from the files alone finds the versions it must send in them."""
    text = messages.proto_source()
    assert f"SCHEMA_VERSION_CURRENT = {SCHEMA_VERSION};" in text
    assert f"PROTOCOL_VERSION_CURRENT = {messages.PROTOCOL_VERSION};" in text
    fds = descriptor_pb2.FileDescriptorSet.FromString(messages.schema_for(Join.SCHEMA_NAME))
    enums = {e.name: {v.name: v.number for v in e.value} for e in fds.file[0].enum_type}
    assert enums["SchemaVersion"]["SCHEMA_VERSION_CURRENT"] == SCHEMA_VERSION
    assert enums["ProtocolVersion"]["PROTOCOL_VERSION_CURRENT"] == messages.PROTOCOL_VERSION


def test_handshake_versions_read_a_join_of_another_schema_version():
    """A Join or JoinReply of another schema version is not decodable as a message, but its
    versions and instance id are read, so that the mismatch is answered with a reason."""
    old = dataclasses.replace(EXAMPLES[Join.SCHEMA_NAME], schema_version=SCHEMA_VERSION + 1)
    with pytest.raises(MessageError, match="schema_version"):
        Join.from_bytes(old.to_bytes())
    assert messages.handshake_versions(Join, old.to_bytes()) == (SCHEMA_VERSION + 1, 1, "4f1c2a9e")
    v2 = (GOLDEN / "railvbi.v1.JoinReply-v2.bin").read_bytes()
    assert messages.handshake_versions(JoinReply, v2) == (2, 0, "4f1c2a9e")
    assert messages.handshake_versions(Join, b"\xff\xff") is None
    assert messages.handshake_versions(Join, b"") is None


def test_schema_for_is_a_file_descriptor_set_with_every_type():
    for cls in MESSAGE_TYPES:
        fds = descriptor_pb2.FileDescriptorSet.FromString(schema_for(cls.SCHEMA_NAME))
        (file,) = fds.file
        assert file.package == messages.PACKAGE and file.syntax == "proto3"
        assert cls.__name__ in [m.name for m in file.message_type]
    with pytest.raises(KeyError):
        schema_for("railvbi.v1.Header")


# --- keys --------------------------------------------------------------------------------------------


def test_keys():
    k = Keys("run-1")
    assert k.join("vehicle3") == "railvbi/run-1/join/vehicle3"
    assert k.join_all == "railvbi/run-1/join/*"
    assert k.join_channel == "railvbi/run-1/join"
    assert k.join_reply == "railvbi/run-1/interface/join-reply"
    assert k.dropped == "railvbi/run-1/interface/dropped"
    assert k.start == "railvbi/run-1/interface/start"
    assert k.vehicle_data(3) == "railvbi/run-1/vehicle/3/data"
    assert k.vehicle_data_all == "railvbi/run-1/vehicle/*/data"
    assert k.bridge_data == "railvbi/run-1/bridge/data"
    assert k.solution == "railvbi/run-1/interface/solution"
    assert k.control == "railvbi/run-1/interface/control"
    assert k.alive("vehicle-3") == "railvbi/run-1/alive/vehicle-3"
    assert k.alive_all == "railvbi/run-1/alive/*"
    assert k.everything == "railvbi/run-1/**"
    assert Keys("A" * 64).start == f"railvbi/{'A' * 64}/interface/start"


@pytest.mark.parametrize("run_id", ["", "a/b", "a*", "$x", "a#b", "a?b", "a b", "x" * 65, "é", 5])
def test_bad_run_ids_are_refused(run_id):
    with pytest.raises(ValueError, match="run_id must be 1 to 64 characters"):
        Keys(run_id)


def test_bad_key_chunks_are_refused():
    k = Keys("run-1")
    for bad in ["", "a/b", "*", "**"]:
        with pytest.raises(ValueError, match="claim"):
            k.join(bad)
        with pytest.raises(ValueError, match="participant"):
            k.alive(bad)
    with pytest.raises(ValueError, match="slot"):
        k.vehicle_data(-1)


def test_schema_name_for_key():
    k = Keys("run.2")
    expected = {
        k.join("x1"): Join,
        k.join_channel: Join,
        k.join_reply: JoinReply,
        k.dropped: Dropped,
        k.start: Start,
        k.vehicle_data(0): VehicleData,
        k.vehicle_data(17): VehicleData,
        k.bridge_data: BridgeData,
        k.solution: Solution,
        k.control: Control,
        k.checkpoint: Checkpoint,
        k.vehicle_checkpoint(3): CheckpointAck,
        k.bridge_checkpoint: CheckpointAck,
    }
    assert {schema_name_for_key(key) for key in expected} == {c.SCHEMA_NAME for c in MESSAGE_TYPES}
    for key, cls in expected.items():
        assert schema_name_for_key(key) == cls.SCHEMA_NAME
    with pytest.raises(ValueError, match="liveliness"):
        schema_name_for_key(k.alive("bridge"))
    for bad in [
        k.vehicle_data_all,
        k.everything,
        "railvbi/run.2/vehicle/x/data",
        "other/run/bridge/data",
    ]:
        with pytest.raises(ValueError, match="not a railvbi message key"):
            schema_name_for_key(bad)


# --- standard decoding of a recorded file, without railvbi --------------------------------------------

READER = """
import json, sys
sys.modules["railvbi"] = None  # the reader must not need the project
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

def plain(pb):
    out = {}
    for fd in pb.DESCRIPTOR.fields:
        value = getattr(pb, fd.name)
        if fd.message_type is not None:
            value = plain(value)
        elif fd.is_repeated:
            value = [v.hex() if isinstance(v, float) else v for v in value]
        elif isinstance(value, float):
            value = value.hex()
        out[fd.name] = value
    return out

rows = []
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for schema, channel, message, decoded in reader.iter_decoded_messages():
        rows.append(dict(topic=channel.topic, schema=schema.name, schema_encoding=schema.encoding,
                         message_encoding=channel.message_encoding, fields=plain(decoded)))
print(json.dumps(rows))
"""


def _expected_fields(msg: Message) -> dict[str, object]:
    """`msg` as READER prints it: the protobuf layout, floats as float.hex()."""

    def plain(value):
        if isinstance(value, np.ndarray):
            return [float(v).hex() for v in value] if _is_doubles(value) else value.tolist()
        if isinstance(value, float):
            return value.hex()
        if isinstance(value, tuple):
            return list(value)
        return int(value) if isinstance(value, enum.IntEnum) else value

    header_names = ["run_id", "step", "schema_version", "sender", "sim_time", "epoch"]
    body = {
        f.name: plain(getattr(msg, f.name))
        for f in dataclasses.fields(msg)
        if f.name not in header_names
    }
    return {"header": {name: plain(getattr(msg, name)) for name in header_names}, **body}


def _topic(msg: Message) -> str:
    keys = Keys(RUN)
    return {
        Join: lambda m: keys.join_channel,
        JoinReply: lambda m: keys.join_reply,
        Dropped: lambda m: keys.dropped,
        Start: lambda m: keys.start,
        VehicleData: lambda m: keys.vehicle_data(m.slot),
        BridgeData: lambda m: keys.bridge_data,
        Solution: lambda m: keys.solution,
        Control: lambda m: keys.control,
        Checkpoint: lambda m: keys.checkpoint,
        CheckpointAck: lambda m: keys.vehicle_checkpoint(2),
    }[type(msg)](msg)


def test_mcap_file_decodes_with_the_standard_reader_alone(tmp_path):
    """A recorded MCAP file (one channel per type) decodes with mcap + mcap_protobuf only."""
    from mcap.writer import Writer  # noqa: TID251 (a test may use the recorder library)

    path = tmp_path / "run.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start()
        for t, msg in enumerate(EXAMPLES.values()):
            schema_id = writer.register_schema(
                name=msg.SCHEMA_NAME, encoding="protobuf", data=schema_for(msg.SCHEMA_NAME)
            )
            topic = _topic(msg)
            assert schema_name_for_key(topic) == msg.SCHEMA_NAME
            channel_id = writer.register_channel(
                topic=topic, message_encoding="protobuf", schema_id=schema_id
            )
            writer.add_message(channel_id, log_time=t, data=msg.to_bytes(), publish_time=t)
        writer.finish()

    proc = subprocess.run(
        [sys.executable, "-c", READER, str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)
    assert [r["schema"] for r in rows] == NAMES
    for row, msg in zip(rows, EXAMPLES.values(), strict=True):
        assert row["topic"] == _topic(msg)
        assert (row["schema_encoding"], row["message_encoding"]) == ("protobuf", "protobuf")
        assert row["fields"] == _expected_fields(msg)


# --- regenerating the golden files --------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Golden wire bytes of railvbi.distributed.messages.")
    parser.add_argument("--regenerate", action="store_true", help=f"rewrite the files in {GOLDEN}")
    args = parser.parse_args(argv)
    if not args.regenerate:
        parser.error("nothing to do (run the tests with pytest; --regenerate rewrites the golden files)")
    regenerate()
    return 0


if __name__ == "__main__":
    sys.exit(main())


def test_unpack_flexibility_with_changing_contacts_and_bad_indices():
    """unpack_flexibility caches index sets per contact set: contact sets that change from one
    call to the next (wheels entering and leaving the bridge) each give their own F back
    exactly; contacts outside the matrix raise IndexError."""
    rng = np.random.default_rng(5)
    n_c = 7
    for contacts in ([0, 1, 2], [2, 3, 6], [0, 1, 2], [5], [], [0, 1, 2, 3, 4, 5, 6], [2, 3, 6]):
        c = np.array(contacts, dtype=np.int64)
        F = np.zeros((n_c, n_c))
        block = rng.standard_normal((c.size, c.size))
        F[np.ix_(c, c)] = block + block.T
        got_c, upper = pack_flexibility(F)
        G = unpack_flexibility(got_c, upper, n_c)
        assert G.tobytes() == F.tobytes()
        assert G.shape == (n_c, n_c)
    with pytest.raises(IndexError):
        unpack_flexibility(np.array([1, 7]), np.zeros(3), n_c)


def test_the_creep_fields_are_optional_and_empty_ones_cost_no_bytes():
    """Schema 3's VehicleData.xi, .creep_flexibility and Solution.creep (saturating creep) default
    to empty: a message made without them encodes to the same bytes as one with empty arrays, and
    decodes with them empty (so senders without creep need not name them)."""
    head = dict(run_id=RUN, step=3, sender="interface", sim_time=0.003)
    sol = Solution(**head, lam=[1.0, 2.0], uf=[0.0, 0.0])
    assert sol.creep.size == 0
    assert sol.to_bytes() == Solution(**head, lam=[1.0, 2.0], uf=[0.0, 0.0], creep=[]).to_bytes()
    assert Solution.encode(**head, lam=[1.0, 2.0], uf=[0.0, 0.0]) == sol.to_bytes()
    vd = dict(head, sender="vehicle-0", slot=0, d=[1e-3], flexibility=[], u=[0.0], a=[0.0], lam=[])
    assert VehicleData.encode(**vd) == VehicleData(**vd, xi=[], creep_flexibility=[]).to_bytes()
    assert VehicleData.from_bytes(VehicleData.encode(**vd)).xi.size == 0
