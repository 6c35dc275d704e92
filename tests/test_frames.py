"""Frame encoding: the vendor document's examples byte for byte, and the encoders' checks."""

import pytest

from xgo_gym.errors import ProtocolError
from xgo_gym.protocol.frames import (
    MAX_PAYLOAD_LENGTH,
    Frame,
    FrameType,
    checksum,
    encode_frame,
    encode_read_reply,
    encode_read_request,
    encode_write,
)


def test_seed_write_example():
    # "0x55 0x00 0x09 0x00 0x30 0xFF 0xC7 0x00 0xAA": forward speed at maximum.
    assert encode_write(0x30, b"\xff") == bytes.fromhex("55 00 09 00 30 FF C7 00 AA")


def test_seed_read_request_example():
    # "0x55 0x00 0x09 0x02 0x50 0x0C 0x98 0x00 0xAA": read 12 servo positions from 0x50.
    assert encode_read_request(0x50, 12) == bytes.fromhex("55 00 09 02 50 0C 98 00 AA")


def test_seed_read_reply_example():
    # The document prints eleven 0x80 bytes, a typo: LEN 0x14 and CHK 0x89 only fit twelve.
    expected = bytes.fromhex("55 00 14 12 50") + b"\x80" * 12 + bytes.fromhex("89 00 AA")
    assert encode_read_reply(0x50, b"\x80" * 12) == expected


def test_seed_checksum_arithmetic():
    # 0x09 + 0x00 + 0x30 + 0xFF = 0x138; low byte 0x38 inverted is 0xC7.
    assert checksum(0x09, 0x00, 0x30, b"\xff") == 0xC7


@pytest.mark.parametrize(
    ("frame", "expected"),
    [
        (encode_write(0x30, b"\x7f", FrameType.WRITE_ALT), "55 00 09 01 30 7F 46 00 AA"),
        (encode_write(0x30, b"\x80"), "55 00 09 00 30 80 46 00 AA"),
        (encode_write(0x3E, b"\xff", FrameType.WRITE_ALT), "55 00 09 01 3E FF B8 00 AA"),
        (encode_write(0x69, b"\xff\x00\x00", FrameType.WRITE_ALT), "55 00 0B 01 69 FF 00 00 8B 00 AA"),
        (encode_write(0x08, b"\x01"), "55 00 09 00 08 01 ED 00 AA"),
        (encode_write(0x08, b"\x01", FrameType.WRITE_ALT), "55 00 09 01 08 01 EC 00 AA"),
        (encode_read_request(0x07, 10), "55 00 09 02 07 0A E3 00 AA"),
        (encode_read_request(0x01, 1), "55 00 09 02 01 01 F2 00 AA"),
        (encode_read_request(0x64, 4), "55 00 09 02 64 04 8C 00 AA"),
        (encode_read_request(0x65, 24), "55 00 09 02 65 18 77 00 AA"),
    ],
)
def test_vectors_computed_in_research_notes(frame, expected):
    assert frame == bytes.fromhex(expected)


def test_a_frame_value_encodes_to_the_seed_documents_reply_bytes():
    # The vendor document's reply to a read of 12 servo angles at 0x50.
    expected = bytes([0x55, 0x00, 0x14, 0x12, 0x50] + [0x80] * 12 + [0x89, 0x00, 0xAA])
    assert Frame(FrameType.READ_REPLY, 0x50, b"\x80" * 12).encode() == expected


def test_write_refuses_a_read_type():
    with pytest.raises(ProtocolError, match="TYPE 0x00 or 0x01"):
        encode_write(0x30, b"\x80", FrameType.READ)


@pytest.mark.parametrize("payload", [b"", b"\x00" * (MAX_PAYLOAD_LENGTH + 1)])
def test_payload_length_is_bounded(payload):
    with pytest.raises(ProtocolError, match="payload"):
        encode_frame(FrameType.WRITE, 0x30, payload)


@pytest.mark.parametrize(("frame_type", "addr"), [(256, 0x30), (0, -1), (0, 0x100), ("0", 1)])
def test_type_and_addr_must_be_bytes(frame_type, addr):
    with pytest.raises(ProtocolError):
        encode_frame(frame_type, addr, b"\x00")


@pytest.mark.parametrize("count", [0, MAX_PAYLOAD_LENGTH + 1, 1.5])
def test_read_count_is_checked(count):
    with pytest.raises(ProtocolError, match="read count"):
        encode_read_request(0x01, count)


def test_each_framing_builds_its_frames_and_a_layout_takes_one_by_type_or_name():
    import pickle

    from xgo_gym.protocol.feedback import FeedbackLayout, LayoutField
    from xgo_gym.protocol.frames import BARE, FRAMINGS, BareFraming, CheckedFraming, framing_of

    checked, bare = FRAMINGS["framed"], FRAMINGS["bare"]
    assert isinstance(checked, CheckedFraming) and isinstance(bare, BareFraming)
    assert checked.encode(0x12, 0x08, b"\x01\x02") == encode_frame(0x12, 0x08, b"\x01\x02")
    assert bare.encode(BARE, BARE, b"\x01\x02") == b"\x55\x00\x01\x02\x00\xaa"
    assert (checked.overhead, bare.overhead) == (8, 4) and checked.checked and not bare.checked
    assert framing_of(BARE) is bare and framing_of(0x12) is checked
    fields = [LayoutField("battery", "B", 1.0)]
    by_name, by_type = FeedbackLayout(fields, framing="bare"), FeedbackLayout(fields, framing=BareFraming())
    assert by_name == by_type and by_type.to_dict()["framing"] == "bare" and by_type.frame_size == 5
    assert pickle.loads(pickle.dumps(by_type)).framing == bare
    assert by_type.describe_frames() == "bare frames of 5 bytes (55 00, 1 payload bytes, 00 AA)"
