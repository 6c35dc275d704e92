"""The incremental parser: split feeding, garbage, corruption, counters, bounded memory."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from xgo_gym.protocol.frames import BARE, MAX_FRAME_LENGTH, MIN_FRAME_LENGTH, Frame, encode_frame
from xgo_gym.protocol.parser import FrameParser

A = encode_frame(0x00, 0x30, b"\xff")
B = encode_frame(0x12, 0x65, bytes(range(24)))
C = encode_frame(0x12, 0x07, b"R-1.2.3\x00\x00\x00")
FRAME_A = Frame(0x00, 0x30, b"\xff")
FRAME_B = Frame(0x12, 0x65, bytes(range(24)))
FRAME_C = Frame(0x12, 0x07, b"R-1.2.3\x00\x00\x00")


def feed_in_chunks(parser: FrameParser, data: bytes, size: int) -> list[Frame]:
    frames = []
    for i in range(0, len(data), size):
        frames += parser.feed(data[i : i + size])
    return frames


@pytest.mark.parametrize("chunk", [10_000, 1, 2, 3, 7])
def test_frames_fed_whole_or_in_pieces(chunk):
    parser = FrameParser()
    assert feed_in_chunks(parser, A + B + C, chunk) == [FRAME_A, FRAME_B, FRAME_C]
    assert parser.counters.frames_ok == 3
    assert parser.counters.bytes_discarded == 0
    assert parser.pending == 0


def test_frame_fed_in_halves_is_returned_only_when_complete():
    parser = FrameParser()
    half = len(B) // 2
    assert parser.feed(B[:half]) == []
    assert parser.pending == half
    assert parser.feed(B[half:]) == [FRAME_B]


def _with_byte(frame: bytes, index: int, value: int) -> bytes:
    out = bytearray(frame)
    out[index] = value
    return bytes(out)


BAD_CHECKSUM = _with_byte(A, 6, A[6] ^ 0x01)
BAD_TAIL = _with_byte(A, 8, 0xAB)
BAD_PAYLOAD = _with_byte(B, 10, B[10] ^ 0x40)  # caught by the checksum


# (stream, expected frames, counter expectations)
CASES = {
    "garbage before": (b"\x13\x37\x55\xaa\x00" + A, [FRAME_A], {"bytes_discarded": 5}),
    "garbage after": (A + b"\x01\x02\x03", [FRAME_A], {"bytes_discarded": 3}),
    "garbage between": (A + b"\x00\xaa\x55" + B, [FRAME_A, FRAME_B], {"bytes_discarded": 3}),
    "header with a short LEN before": (b"\x55\x00\x05" + A, [FRAME_A], {"bad_length": 1}),
    "header split by garbage": (b"\x55\x01\x00" + A, [FRAME_A], {"bytes_discarded": 3}),
    "bad checksum then good": (BAD_CHECKSUM + A, [FRAME_A], {"bad_checksum": 1}),
    "bad tail then good": (BAD_TAIL + B, [FRAME_B], {"bad_tail": 1}),
    "corrupt payload then good": (BAD_PAYLOAD + C, [FRAME_C], {"bad_checksum": 1}),
    "LEN 0": (b"\x55\x00\x00" + A, [FRAME_A], {"bad_length": 1}),
    "LEN 8": (b"\x55\x00\x08\x00\x30\xc7\x00\xaa" + A, [FRAME_A], {"bad_length": 1}),
    "LEN 255": (b"\x55\x00\xff" + A, [FRAME_A], {"bad_length": 1}),
    "truncated frame then good": (B[:20] + C, [FRAME_C], {"frames_ok": 1}),
    "truncated frame then a short good one": (B[:20] + A, [FRAME_A], {"truncated": 1}),
    "good frame inside a long LEN": (b"\x55\x00\x40" + A + bytes(70), [FRAME_A], {"frames_ok": 1}),
    "two bad then two good": (
        BAD_TAIL + BAD_CHECKSUM + A + C,
        [FRAME_A, FRAME_C],
        {"bad_tail": 1, "bad_checksum": 1},
    ),
    "only noise": (bytes(range(256)), [], {"frames_ok": 0}),
}


@pytest.mark.parametrize("chunk", [10_000, 1, 5])
@pytest.mark.parametrize("name", sorted(CASES))
def test_garbage_and_corruption_table(name, chunk):
    stream, expected, counts = CASES[name]
    parser = FrameParser()
    assert feed_in_chunks(parser, stream, chunk) == expected
    for counter, value in counts.items():
        assert getattr(parser.counters, counter) == value, counter


def test_counters_account_for_every_byte():
    parser = FrameParser()
    stream = b"\xff" * 5 + BAD_TAIL + A + b"\x55\x00\x05" + B + B[:7]
    frames = parser.feed(stream)
    good_bytes = sum(len(f.payload) + 8 for f in frames)
    c = parser.counters
    assert c.bytes_fed == len(stream)
    assert c.bytes_fed == good_bytes + c.bytes_discarded + parser.pending
    assert parser.pending == 7


def test_memory_stays_bounded_whatever_is_fed():
    parser = FrameParser()
    # A valid header with the largest accepted LEN, then noise that never completes a tail.
    parser.feed(b"\x55\x00" + bytes((MAX_FRAME_LENGTH,)))
    for _ in range(200):
        parser.feed(b"\x55\x00\x7f" + bytes(range(1, 200)))
        assert parser.pending < MAX_FRAME_LENGTH


def test_trailing_0x55_is_kept_as_a_possible_header():
    parser = FrameParser()
    assert parser.feed(b"\x01\x02" + A[:1]) == []
    assert parser.pending == 1
    assert parser.feed(A[1:]) == [FRAME_A]


def test_reset_forgets_partial_frame_and_counters():
    parser = FrameParser()
    parser.feed(b"\x00" + B[:10])
    parser.reset()
    assert parser.pending == 0
    assert parser.counters.bytes_fed == 0
    assert parser.feed(B[10:]) == []


def test_max_frame_length_is_configurable_and_checked():
    parser = FrameParser(max_frame_length=20)
    assert parser.feed(B) == []  # LEN 32 is over the limit
    assert parser.counters.bad_length == 1
    with pytest.raises(ValueError):
        FrameParser(max_frame_length=8)


# ---------------------------------------------------------------- properties

frames_st = st.builds(
    lambda t, a, p: (Frame(t, a, p), encode_frame(t, a, p)),
    st.integers(0, 255),
    st.integers(0, 255),
    st.binary(min_size=1, max_size=40),
)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000), st.lists(st.integers(1, 64), max_size=50))
def test_parser_never_raises_and_stays_bounded(data, chunk_sizes):
    parser = FrameParser()
    position = 0
    for size in chunk_sizes + [len(data)]:
        parser.feed(data[position : position + size])
        position += size
        assert parser.pending < MAX_FRAME_LENGTH
    c = parser.counters
    assert c.bytes_fed == len(data)


def _split_feed(stream: bytes, split_points: list[int]) -> list[Frame]:
    parser = FrameParser()
    got: list[Frame] = []
    previous = 0
    for point in sorted(p % (len(stream) + 1) for p in split_points) + [len(stream)]:
        got += parser.feed(stream[previous:point])
        previous = point
    assert parser.pending < MAX_FRAME_LENGTH
    return got


#: Arbitrary bytes that hold no ``55 00`` header, so they cannot start a frame of their own.
headerless_garbage = st.binary(max_size=30).map(lambda b: b.replace(b"\x55\x00", b"\x55\x01"))


def _damaged(encoded: bytes, how: int, where: int) -> bytes:
    """A frame made invalid: truncated, or one byte changed (LEN, payload, CHK or tail)."""
    if how == 0:
        return encoded[: 3 + where % (len(encoded) - 3)]
    index = 2 + where % (len(encoded) - 2)
    out = bytearray(encoded)
    out[index] ^= 1 + where % 255
    return bytes(out)


#: Garbage that does hold headers: noise mixed with truncated and corrupted frames.
hostile_garbage = st.lists(
    st.one_of(
        st.binary(max_size=12),
        st.builds(_damaged, frames_st.map(lambda f: f[1]), st.integers(0, 1), st.integers(0, 10**6)),
    ),
    max_size=4,
).map(b"".join)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(headerless_garbage, frames_st), min_size=1, max_size=8),
    headerless_garbage,
    st.lists(st.integers(0, 400), max_size=10),
)
def test_frames_among_garbage_are_all_recovered(pieces, trailing_garbage, split_points):
    """Every frame is recovered exactly, whatever the garbage around it and the split points."""
    stream = b"".join(garbage + encoded for garbage, (_, encoded) in pieces) + trailing_garbage
    assert _split_feed(stream, split_points) == [frame for _, (frame, _) in pieces]


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(hostile_garbage, frames_st), min_size=1, max_size=8),
    hostile_garbage,
    st.lists(st.integers(0, 400), max_size=10),
)
def test_frames_behind_broken_frames_are_recovered(pieces, trailing_garbage, split_points):
    """Truncated and corrupted frames never cost the good frames behind them.

    The one way to lose a frame is garbage that overlaps it: a header in the garbage whose LEN,
    tail and checksum happen to fit across the good frame (a 1-in-256 checksum coincidence on top
    of a length coincidence). Such a frame shows up as one that was never sent.
    """
    stream = b"".join(garbage + encoded for garbage, (_, encoded) in pieces) + trailing_garbage
    sent = [frame for _, (frame, _) in pieces]
    got = _split_feed(stream, split_points)
    spurious = [g for g in got if g not in sent]
    if not spurious:
        assert got == sent
        return
    # A never-sent frame overlaps the good frames it cost: those that came back did so in order,
    # and each spurious frame (at most 128 bytes) can have swallowed at most that many bytes' worth.
    recovered = iter(sent)
    assert all(any(g == s for s in recovered) for g in got if g in sent)
    lost = len(sent) - sum(1 for g in got if g in sent)
    assert lost <= len(spurious) * (MAX_FRAME_LENGTH // MIN_FRAME_LENGTH + 1)


# ---------------------------------------------------------------- bare frames (55 00 payload 00 AA)

BARE_PAYLOAD = bytes((0x5F, 0x01)) + bytes(range(40, 60))
BARE_FRAME = Frame(BARE, BARE, BARE_PAYLOAD)
BARE_BYTES = b"\x55\x00" + BARE_PAYLOAD + b"\x00\xaa"


@pytest.mark.parametrize("chunk", [10_000, 1, 3, 7])
def test_bare_frames_of_the_given_size_come_out_among_framed_ones(chunk):
    parser = FrameParser(bare_payload_size=len(BARE_PAYLOAD))
    stream = BARE_BYTES + B + b"\x13\x37" + BARE_BYTES + A + BARE_BYTES
    frames = feed_in_chunks(parser, stream, chunk)
    assert frames == [BARE_FRAME, FRAME_B, BARE_FRAME, FRAME_A, BARE_FRAME]
    assert parser.counters.frames_ok == 5 and parser.counters.bytes_discarded == 2
    assert BARE_FRAME.encode() == BARE_BYTES


def test_a_bare_frame_with_a_bad_tail_is_dropped_and_the_next_one_kept():
    parser = FrameParser(bare_payload_size=len(BARE_PAYLOAD))
    broken = BARE_BYTES[:-1] + b"\xab"
    assert parser.feed(broken + C + BARE_BYTES) == [FRAME_C, BARE_FRAME]
    # Without a bare size they are noise, as before.
    assert FrameParser().feed(BARE_BYTES + C + BARE_BYTES) == [FRAME_C]
    with pytest.raises(ValueError, match="bare_payload_size"):
        FrameParser(bare_payload_size=0)
