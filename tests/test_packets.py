"""The packet codec: exact round trips, the documented wire layout, and a reason for every bad datagram.

The wire layout is checked with the standard library only (struct, zlib, hmac), independently of the
codec; corrupted packets are re-sealed the same way so each check is reached on its own.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import struct
import zlib

import numpy as np
import pytest
from _link import TAG, reseal
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.interfaces import MasterSample
from wbc.link.packets import (
    MAGIC,
    NO_ECHO,
    PROTOCOL_VERSION,
    Hello,
    Kind,
    PacketCodec,
    PacketError,
    PacketHeader,
    RejectReason,
    SlaveFeedback,
)

KEY = b"0123456789abcdef-shared-key"
OTHER_KEY = b"fedcba9876543210-other-key!"
HEADER_SIZE = 40

finite = st.floats(allow_nan=False, allow_infinity=False)
u32 = st.integers(0, 2**32 - 1)


def rotation_from_quaternion(w: float, x: float, y: float, z: float) -> np.ndarray:
    """R(q) for the normalised quaternion q = (w, x, y, z)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


quaternions = st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: sum(c * c for c in q) > 0.01)


def vectors(n: int) -> st.SearchStrategy[np.ndarray]:
    return st.lists(finite, min_size=n, max_size=n).map(np.array)


master_samples = st.builds(
    lambda p, q, j, g, v, f, b: MasterSample(
        position=p,
        rotation=rotation_from_quaternion(*q),
        joint_angles=j,
        gimbal_angles=g,
        velocity=v,
        surface_force=f,
        buttons=b,
    ),
    vectors(3),
    quaternions,
    vectors(3),
    vectors(3),
    vectors(3),
    vectors(1),
    u32,
)
feedbacks = st.builds(
    lambda f, q, e, k, n, w, s: SlaveFeedback(
        force=f, q=q, ee_position=e, force_scale=k, surface_normal=n, surface_offset=w, status=s
    ),
    vectors(3),
    vectors(6),
    vectors(3),
    vectors(1),
    vectors(3),
    vectors(1),
    u32,
)
headers = st.tuples(u32, finite, finite, finite)


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def valid_packet(key: bytes | None = None, seq: int = 7) -> bytearray:
    sample = MasterSample(
        position=np.array([0.01, -0.02, 0.03]), rotation=rotation_from_quaternion(0.9, 0.1, 0.3, -0.2)
    )
    return bytearray(PacketCodec(Kind.MASTER, key).encode(sample, seq, 12.5, 3.25, 0.001))


def reason_of(codec: PacketCodec, data: bytes | bytearray) -> RejectReason:
    with pytest.raises(PacketError) as info:
        codec.decode(data)
    return info.value.reason


@settings(max_examples=150, deadline=None)
@given(sample=master_samples, header=headers, keyed=st.booleans())
def test_master_sample_round_trips_bit_for_bit(sample, header, keyed):
    seq, t_send, t_echo, t_hold = header
    codec = PacketCodec(Kind.MASTER, KEY if keyed else None)
    data = bytes(codec.encode(sample, seq, t_send, t_echo, t_hold))
    got_header, got = PacketCodec(Kind.MASTER, KEY if keyed else None).decode(data)
    assert (got_header.kind, got_header.seq) == (Kind.MASTER, seq)
    assert struct.pack("<3d", got_header.t_send, got_header.t_echo, got_header.t_hold) == struct.pack(
        "<3d", t_send, t_echo, t_hold
    )
    assert struct.pack("<d", got.t) == struct.pack("<d", t_send)
    for name in ("position", "rotation", "joint_angles", "gimbal_angles", "velocity", "surface_force"):
        assert same_bits(getattr(got, name), getattr(sample, name).astype(float)), name
    assert got.buttons == sample.buttons


@settings(max_examples=100, deadline=None)
@given(feedback=feedbacks, header=headers, keyed=st.booleans())
def test_feedback_round_trips_bit_for_bit(feedback, header, keyed):
    seq, t_send, t_echo, t_hold = header
    codec = PacketCodec(Kind.FEEDBACK, KEY if keyed else None)
    _, got = codec.decode(bytes(codec.encode(feedback, seq, t_send, t_echo, t_hold)))
    for name in ("force", "q", "ee_position", "force_scale", "surface_normal", "surface_offset"):
        assert same_bits(getattr(got, name), getattr(feedback, name)), name
    assert got.status == feedback.status


def test_wire_layout_matches_the_documented_offsets():
    """Header, payload order, CRC and tag read back with struct/zlib/hmac alone."""
    sample = MasterSample(
        position=np.array([1.0, 2.0, 3.0]),
        rotation=rotation_from_quaternion(0.5, 0.5, 0.5, 0.5),
        joint_angles=np.array([4.0, 5.0, 6.0]),
        gimbal_angles=np.array([7.0, 8.0, 9.0]),
        velocity=np.array([10.0, 11.0, 12.0]),
        surface_force=np.array([13.0]),
        buttons=0xDEADBEEF,
    )
    codec = PacketCodec(Kind.MASTER, KEY, session=0x1122334455667788)
    data = bytes(codec.encode(sample, 0x01020304, 1.5, 2.5, 0.25))
    assert PROTOCOL_VERSION == 3
    assert len(data) == HEADER_SIZE + 22 * 8 + 4 + 4 + TAG == 240
    header = struct.unpack_from("<HBBIQddd", data)
    assert header == (MAGIC, PROTOCOL_VERSION, 1, 0x01020304, 0x1122334455667788, 1.5, 2.5, 0.25)
    floats = struct.unpack_from("<22d", data, HEADER_SIZE)
    assert floats[0:3] == (1.0, 2.0, 3.0)
    assert floats[3:12] == tuple(sample.rotation.ravel())
    assert floats[12:22] == tuple(range(4, 14))
    assert struct.unpack_from("<I", data, 216) == (0xDEADBEEF,)
    assert struct.unpack_from("<I", data, 220) == (zlib.crc32(data[:220]),)
    assert data[224:] == hmac.new(KEY, data[:224], hashlib.sha256).digest()[:TAG]

    feedback = SlaveFeedback(force=np.array([1.0, 2.0, 3.0]), q=np.arange(6.0), status=5)
    feedback.force_scale[0] = 0.25
    feedback.surface_normal[:] = (0.0, 0.6, 0.8)
    feedback.surface_offset[0] = -0.05
    data = bytes(PacketCodec(Kind.FEEDBACK).encode(feedback, 9, 1.0))
    assert len(data) == HEADER_SIZE + 17 * 8 + 4 + 4 == 184
    assert struct.unpack_from("<HBBIQddd", data) == (MAGIC, PROTOCOL_VERSION, 2, 9, 0, 1.0, 0.0, NO_ECHO)
    payload = struct.unpack_from("<17dI", data, HEADER_SIZE)
    assert payload == (1.0, 2.0, 3.0, 0, 1, 2, 3, 4, 5, 0, 0, 0, 0.25, 0.0, 0.6, 0.8, -0.05, 5)

    hello = Hello()
    hello.nonce[:] = np.arange(16, dtype=np.uint8)
    data = bytes(PacketCodec(Kind.HELLO, KEY).encode(hello, 0, 4.0))
    assert len(data) == HEADER_SIZE + 16 + 4 + 4 + TAG == 80
    assert data[HEADER_SIZE : HEADER_SIZE + 16] == bytes(range(16))  # raw bytes, not floats
    assert data[-TAG:] == hmac.new(KEY, data[:-TAG], hashlib.sha256).digest()[:TAG]


def expected_reason(data: bytes, size: int, key: bytes | None) -> RejectReason:
    """What any datagram that is not a valid packet must be rejected for (header/size/CRC/tag only)."""
    if len(data) < HEADER_SIZE:
        return RejectReason.SIZE
    magic, version, kind = struct.unpack_from("<HBB", data)
    if magic != MAGIC:
        return RejectReason.MAGIC
    if version != PROTOCOL_VERSION:
        return RejectReason.VERSION
    if kind != Kind.MASTER:
        return RejectReason.KIND
    if len(data) != size:
        tag_mismatch = len(data) == (size - TAG if key else size + TAG)
        return RejectReason.AUTH if tag_mismatch else RejectReason.SIZE
    crc_offset = size - 4 - (TAG if key else 0)
    assert struct.unpack_from("<I", data, crc_offset)[0] != zlib.crc32(data[:crc_offset])
    return RejectReason.CHECKSUM


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=300), keyed=st.booleans())
def test_random_bytes_are_rejected_for_the_right_reason(data, keyed):
    codec = PacketCodec(Kind.MASTER, KEY if keyed else None)
    assert reason_of(codec, data) == expected_reason(data, codec.size, codec.key)


@settings(max_examples=200, deadline=None)
@given(tail=st.binary(min_size=240, max_size=240), keyed=st.booleans())
def test_valid_header_with_garbage_body_fails_the_checksum(tail, keyed):
    codec = PacketCodec(Kind.MASTER, KEY if keyed else None)
    data = struct.pack("<HBB", MAGIC, PROTOCOL_VERSION, Kind.MASTER) + tail[: codec.size - 4]
    assert reason_of(codec, data) == RejectReason.CHECKSUM


@pytest.mark.parametrize("key", [None, KEY])
def test_every_truncation_and_extension_is_a_size_or_auth_error(key):
    codec = PacketCodec(Kind.MASTER, key)
    data = bytes(valid_packet(key))
    for n in range(len(data) + 40):
        if n == len(data):
            continue
        candidate = data[:n] if n < len(data) else data + bytes(n - len(data))
        assert reason_of(codec, candidate) == expected_reason(candidate, codec.size, key), n


@pytest.mark.parametrize("key", [None, KEY])
def test_every_single_bit_flip_is_caught_by_the_check_that_owns_the_byte(key):
    codec = PacketCodec(Kind.MASTER, key)
    data = valid_packet(key)
    crc_end = len(data) - (TAG if key else 0)
    owner = {0: RejectReason.MAGIC, 1: RejectReason.MAGIC, 2: RejectReason.VERSION, 3: RejectReason.KIND}
    for bit in range(8 * len(data)):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        byte = bit // 8
        want = owner.get(byte, RejectReason.CHECKSUM if byte < crc_end else RejectReason.AUTH)
        assert reason_of(codec, flipped) == want, bit


@pytest.mark.parametrize("key", [None, KEY])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_non_finite_float_anywhere_is_rejected_even_with_a_valid_seal(key, value):
    codec = PacketCodec(Kind.MASTER, key)
    for offset in range(16, HEADER_SIZE + 22 * 8, 8):  # the three stamps, then the payload
        data = valid_packet(key)
        struct.pack_into("<d", data, offset, value)
        assert reason_of(codec, reseal(data, key)) == RejectReason.NONFINITE, offset


@pytest.mark.parametrize(
    "damage",
    [
        lambda r: 1.001 * r,  # not unit
        lambda r: r @ np.diag([1.0, 1.0, -1.0]),  # reflection, det = −1
        lambda r: r + 1e-4 * np.triu(np.ones((3, 3))),  # not orthogonal
        lambda r: np.zeros((3, 3)),
    ],
)
def test_a_rotation_that_is_not_proper_orthonormal_is_rejected(damage):
    codec = PacketCodec(Kind.MASTER)
    data = valid_packet()
    rotation = np.array(struct.unpack_from("<9d", data, HEADER_SIZE + 24)).reshape(3, 3)
    struct.pack_into("<9d", data, HEADER_SIZE + 24, *damage(rotation).ravel())
    assert reason_of(codec, reseal(data, None)) == RejectReason.ROTATION


def test_version_and_kind_are_checked_before_anything_else():
    codec = PacketCodec(Kind.MASTER)
    data = valid_packet()
    data[2] = PROTOCOL_VERSION + 1
    assert reason_of(codec, reseal(data, None)) == RejectReason.VERSION
    feedback = bytes(PacketCodec(Kind.FEEDBACK).encode(SlaveFeedback(), 1, 0.0))
    assert reason_of(codec, feedback) == RejectReason.KIND


def test_keys_must_match_in_both_directions():
    keyed = PacketCodec(Kind.MASTER, KEY)
    assert reason_of(keyed, valid_packet(None)) == RejectReason.AUTH  # untagged
    assert reason_of(keyed, valid_packet(OTHER_KEY)) == RejectReason.AUTH  # wrong key
    assert reason_of(PacketCodec(Kind.MASTER), valid_packet(KEY)) == RejectReason.AUTH  # unexpected tag
    header, _ = keyed.decode(valid_packet(KEY, seq=42))
    assert header.seq == 42


def test_a_packet_of_another_session_is_refused_after_its_tag():
    """Same key, same bytes but another session id: refused as ``session`` (unkeyed: the id is the only
    proof), or as ``auth`` when keyed, because the tag covers the id."""
    for key in (None, KEY):
        ours = PacketCodec(Kind.MASTER, key, session=7)
        theirs = bytes(PacketCodec(Kind.MASTER, key, session=8).encode(MasterSample(), 1, 0.0))
        assert reason_of(ours, theirs) == RejectReason.SESSION
        forged = bytearray(theirs)
        struct.pack_into("<Q", forged, 8, 7)  # the right id written in, the seal redone without the key
        crc_offset = len(forged) - 4 - (TAG if key else 0)
        struct.pack_into("<I", forged, crc_offset, zlib.crc32(forged[:crc_offset]))
        if key is not None:
            assert reason_of(ours, forged) == RejectReason.AUTH
        else:  # the documented limit of an unkeyed link: who knows the id can forge
            assert ours.decode(forged)[0].seq == 1


def test_a_failed_decode_leaves_the_outputs_untouched():
    codec = PacketCodec(Kind.MASTER)
    header, out = PacketHeader(seq=3, t_send=1.0), MasterSample(buttons=9)
    out.position[:] = [1.0, 2.0, 3.0]
    data = valid_packet()
    struct.pack_into("<d", data, HEADER_SIZE + 8, math.nan)
    with pytest.raises(PacketError):
        codec.decode(reseal(data, None), header, out)
    assert (header.seq, header.t_send, out.buttons) == (3, 1.0, 9)
    assert out.position.tolist() == [1.0, 2.0, 3.0]


def test_encode_rejects_what_a_receiver_would_reject_and_names_the_field():
    codec = PacketCodec(Kind.MASTER)
    cases = [
        ("position", MasterSample(position=np.array([0.0, math.nan, 0.0]))),
        ("velocity", MasterSample(velocity=np.array([math.inf, 0.0, 0.0]))),
        ("rotation", MasterSample(rotation=2.0 * np.eye(3))),
        ("joint_angles", MasterSample(joint_angles=np.zeros(4))),
        ("buttons", MasterSample(buttons=-1)),
        ("buttons", MasterSample(buttons=2**32)),
    ]
    for field_name, sample in cases:
        with pytest.raises(ValueError, match=field_name):
            codec.encode(sample, 0, 0.0)
    for field_name, args in [("seq", (2**32, 0.0)), ("seq", (-1, 0.0)), ("t_send", (0, math.nan))]:
        with pytest.raises(ValueError, match=field_name):
            codec.encode(MasterSample(), *args)
    with pytest.raises(ValueError, match="status"):
        PacketCodec(Kind.FEEDBACK).encode(SlaveFeedback(status=2**32), 0, 0.0)


def test_keys_shorter_than_sixteen_bytes_or_not_bytes_are_refused():
    with pytest.raises(ValueError, match="key"):
        PacketCodec(Kind.MASTER, b"short")
    with pytest.raises(TypeError, match="key"):
        PacketCodec(Kind.MASTER, "a string key of enough length")


def test_the_kernels_reason_codes_are_paired_with_the_reasons_by_name():
    """The codec kernel exports its codes by name; each (VALID aside) is the RejectReason of that name,
    so reordering either enum cannot remap a rejection (the tests above see each one end to end)."""
    from wbc.link import _packet_kernel
    from wbc.link.packets import KERNEL_REASONS

    members = _packet_kernel.Reason.__members__
    assert set(members) - {"VALID"} <= {reason.name for reason in RejectReason}
    assert len({int(code) for code in members.values()}) == len(members) == len(KERNEL_REASONS)
    assert KERNEL_REASONS[int(members["VALID"])] is None
    for name, code in members.items():
        if name != "VALID":
            assert KERNEL_REASONS[int(code)] is RejectReason[name]
