"""Coverage-guided fuzzing of the virtual board's input (atheris / libFuzzer).

    python fuzz/fuzz_board.py                       # until stopped; add -max_total_time=600
    python fuzz/fuzz_board.py -runs=3000            # the bounded run the test suite does

Whatever bytes a host sends, the emulated board never raises, keeps simulating, and everything it
sends back parses as valid frames.
"""

import sys

import atheris

# The firmware's loops are compiled (numba), and numba cannot compile instrumented code.
with atheris.instrument_imports(exclude=["xgo_gym.sim.firmware"]):
    from xgo_gym.protocol.parser import FrameParser
    from xgo_gym.sim.virtual_rider import VirtualRider

BOARD = VirtualRider("flat", seed=0)


def test_one_input(data: bytes) -> None:
    """One fuzzer input: the properties of the module docstring must hold."""
    fdp = atheris.FuzzedDataProvider(data)
    board = BOARD
    if fdp.ConsumeBool():
        board.reset()
    while fdp.remaining_bytes():
        board.receive(fdp.ConsumeBytes(fdp.ConsumeIntInRange(1, 40)))
        for _ in range(fdp.ConsumeIntInRange(0, 3)):
            board.tick()
    output = board.take_output()
    parser = FrameParser()
    parser.feed(output)
    assert parser.counters.bytes_discarded == 0 and parser.pending == 0, "the board sent a malformed frame"


def main() -> None:
    """Run the fuzzer with libFuzzer's command-line options."""
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
