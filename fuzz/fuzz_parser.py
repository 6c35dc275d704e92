"""Coverage-guided fuzzing of the frame parser (atheris / libFuzzer).

    python fuzz/fuzz_parser.py                      # until stopped; add -max_total_time=600
    python fuzz/fuzz_parser.py -runs=20000          # the bounded run the test suite does

Properties: the parser never raises, whatever bytes arrive in whatever chunks; it holds fewer
than MAX_FRAME_LENGTH bytes between calls; every frame it returns re-encodes to a valid frame of
its declared length; its byte accounting always balances.
"""

import sys

import atheris

with atheris.instrument_imports():
    from xgo_gym.protocol.frames import MAX_FRAME_LENGTH, OVERHEAD
    from xgo_gym.protocol.parser import FrameParser


def test_one_input(data: bytes) -> None:
    """One fuzzer input: the properties of the module docstring must hold."""
    fdp = atheris.FuzzedDataProvider(data)
    parser = FrameParser()
    good = 0
    while fdp.remaining_bytes():
        chunk = fdp.ConsumeBytes(fdp.ConsumeIntInRange(1, 80))
        for frame in parser.feed(chunk):
            encoded = frame.encode()
            assert len(encoded) == len(frame.payload) + OVERHEAD
            assert FrameParser().feed(encoded) == [frame]
            good += len(encoded)
        assert parser.pending < MAX_FRAME_LENGTH
    c = parser.counters
    assert c.bytes_fed == good + c.bytes_discarded + parser.pending


def main() -> None:
    """Run the fuzzer with libFuzzer's command-line options."""
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
