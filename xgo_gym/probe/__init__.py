"""``xgo-gym probe``: commission a robot nobody has characterized, and write its profile.

Without ``--move`` the probe only reads: firmware, battery, status, every readable register, the
read round-trip latency, and the 0x08 stream (frames per second, TYPE, ADDR, LEN, whether they
match the current profile). Its only writes switch that stream, and they settle two things on it:

* the framing: bytes that form no frame are searched for bare frames (``55 00 | payload | 00 AA``,
  :func:`~xgo_gym.probe.readonly.find_bare_frames`), which the client then parses;
* the write TYPEs the robot obeys: 0x08 = 1 goes again as the other TYPE when the first brings
  nothing, and on the stream each TYPE must switch it off and on again
  (:meth:`~xgo_gym.rider.Rider.obeys_write_type`). A robot that streams nothing is tested by the
  first motion instead: the turn must turn it, else it goes again as the other TYPE.

With ``--move`` it runs :data:`MOTIONS` -- short capped set-point steps
(at most 0.15 m/s and 60 deg/s, 1.5 s each, neutral after each and on every exit, Ctrl-C included)
-- while it records every stream frame and polls the documented registers, and then **infers**:

* the IMU's register layout: which triple of 0x65 is the accelerometer (the one that carries
  gravity at rest), its unit (the gravity magnitude) and the gyroscope's unit (its integral over
  the turn against the change of the yaw float register, which is documented in degrees);
* the set-point signs: forward is the way the robot leans first when it starts to drive (a
  balancing robot leans into its acceleration: the integrated gyro y says which way, about the
  IMU's +y axis, i.e. toward +x), left is +z about the IMU's up axis (the gyro during the turn);
* the int16 attitude scale: 0x66-0x68 against the float registers;
* the stream layout: every candidate decoding (offset, type, byte order) of the stream payload is
  compared with what explains it: the polled registers (battery, status, attitude, IMU, scale
  within a few percent), the leg geometry over the height and roll motions (legs; left is the leg
  that extends when the body rolls left side up), the turn kinematics (wheels: right minus left
  is the yaw rate times track over radius; left is the one that slows in a left turn) and the
  wheels' integral (odometer). Scales snap to a round unit (deg, 0.01 deg, g, mm, rpm, ...) when
  the fit is within the item's tolerance of one.

Every item of the written profile carries its evidence and a confidence (``high``, ``medium``,
``low``); an item the probe cannot settle is marked ``unsettled`` and keeps the starting
profile's value, never a guess. A stream field rates ``high`` when the polled register explains
over 90 % of its variation and the best candidate elsewhere in the frame leaves more than twice
the error; ``medium`` when over 75 % is explained or no candidate elsewhere comes within 3x (a
mostly-noise field such as a sideways acceleration, sampled by the stream and the polls at
different instants); otherwise ``low``. The probe runs over any link: a serial port, or the virtual Rider
on simulated time (which is how it is tested against robots that differ from the default).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from xgo_gym.errors import ProbeError, XgoError
from xgo_gym.hardware import stop_on_signals
from xgo_gym.probe.evidence import snap  # noqa: F401 - the public API
from xgo_gym.probe.inference import infer_profile  # noqa: F401
from xgo_gym.probe.motions import MOTIONS, ProbeRecording, neutral, run_motions  # noqa: F401
from xgo_gym.probe.readonly import COMMON_BAUDRATES, find_baudrate, listen_to_stream, read_only  # noqa: F401
from xgo_gym.probe.stream_inference import StreamInference  # noqa: F401
from xgo_gym.protocol.frames import FRAMINGS
from xgo_gym.protocol.profile import RobotProfile, resolve_profile
from xgo_gym.protocol.registers import RiderMode
from xgo_gym.rider import Rider

#: How long ``--move`` waits for a robot in mode 253 (waiting for an upright start) to balance, s.
UPRIGHT_START_TIMEOUT = 10.0


def probe(
    rider: Rider,
    *,
    move: bool = False,
    base: RobotProfile | None = None,
    confirm=None,
    telemetry=None,
) -> dict[str, Any]:
    """Run the probe over ``rider``; returns the report (with ``"profile"`` when ``move``).

    ``confirm(question) -> bool`` is asked before anything moves (``None``: do not ask).
    ``telemetry`` (a :class:`~xgo_gym.telemetry.Telemetry`) gets the motions' recording: the
    stream decoded with the inferred profile (else the starting one) and the set-points sent.
    Interrupted (Ctrl-C) or failed runs send neutral set-points and return a partial report with
    ``"interrupted"`` set, as far as it got.
    """
    base = base or rider.profile
    report: dict[str, Any] = {"read_only": read_only(rider, base)}
    stream = report["read_only"]["stream"]["stream"]
    if not move:
        return report
    mode = report["read_only"]["status"]
    if mode == RiderMode.WAITING_UPRIGHT:  # a stock robot's start: it balances once its IMU is calibrated
        mode = report["read_only"]["status"] = rider.wait_for_balancing(UPRIGHT_START_TIMEOUT)
        if mode == RiderMode.WAITING_UPRIGHT:
            raise ProbeError(
                f"{RiderMode.describe(mode)} for {UPRIGHT_START_TIMEOUT:g} s: hold the robot upright and "
                "still until it balances, then probe again"
            )
    if mode != RiderMode.BALANCING:
        raise ProbeError(f"{RiderMode.describe(mode)}: the robot is not balancing; stand it up before --move")
    if confirm is not None and not confirm(
        "run the probe's motions (turn, roll, height, forward/back nudges, <= 0.15 m/s, <= 60 deg/s)?"
    ):
        report["interrupted"] = "not confirmed: nothing moved"
        return report
    recording = ProbeRecording(
        firmware=report["read_only"]["firmware"] or "unreadable",
        write_types=report["read_only"]["stream"]["write_types"],
    )
    try:
        run_motions(rider, recording, stream is not None)
    except KeyboardInterrupt:
        report["interrupted"] = "Ctrl-C during the motions: neutral set-points sent"
        return report
    except (ProbeError, XgoError) as exc:
        report["interrupted"] = f"{exc}"
        return report
    finally:
        if telemetry is not None:
            log_recording(telemetry, recording, base)
    profile, evidence = infer_profile(recording, stream, base)
    report["profile"] = profile
    report["evidence"] = evidence
    if telemetry is not None:
        telemetry.start_episode("probed_profile")
        log_recording(telemetry, recording, profile)
    return report


def log_recording(telemetry, recording: ProbeRecording, profile: RobotProfile) -> None:
    """The probe's recording as telemetry, read with ``profile``: the stream frames it matches,
    decoded, and every set-point byte sent, in SI units."""
    layout = profile.stream
    for t, frame in recording.frames:
        if layout is not None and layout.matches(frame.type, frame.addr, frame.payload):
            telemetry.log_step(t, layout.decode(frame.payload))
    for t, register, byte in recording.commands:
        if register in ("speed", "yaw_rate", "height"):
            value = profile.registers[register].decode(bytes((byte,)))
            telemetry.log_setpoint(t, register, value)


def format_report(report: dict[str, Any]) -> str:
    """A short human-readable report."""
    ro = report["read_only"]
    line = f" at {report['baudrate']} baud" if "baudrate" in report else ""
    lines = [
        f"firmware {'unreadable (0x07 does not answer)' if ro['firmware'] is None else repr(ro['firmware'])}"
        f"{line}, battery {ro['battery']} %, status 0x{ro['status']:02X}",
        f"read round trip: p50 {ro['read_latency_ms']['p50']} ms, p99 {ro['read_latency_ms']['p99']} ms "
        f"({ro['read_latency_ms']['reads']} reads); spanning reads {'answered' if ro['span_reads'] else 'not answered'}",
    ]
    groups = ro["stream"]["groups"]
    if not groups:
        lines.append("stream: nothing arrived after 0x08 = 1")
    for g in groups:
        frames = (
            f"bare frames of {g['len']} bytes (55 00, payload, 00 AA: no LEN, TYPE, ADDR or checksum)"
            if not FRAMINGS[g["framing"]].checked
            else f"TYPE {g['type']} ADDR {g['addr']} LEN {g['len']}"
        )
        lines.append(
            f"stream: {frames} at {g['frames_per_s']} frames/s"
            + (
                " (this host's own frame type: the line echoes what it sends, a half-duplex adapter?)"
                if g["echo"]
                else " (matches the profile)"
                if g["matches_profile"]
                else " (does NOT match the profile)"
            )
        )
    write_types = ro["stream"]["write_types"]
    obeyed = write_types["value"]
    lines.append(
        f"writes: {'TYPE ' + ' and '.join(f'0x{t:02X}' for t in obeyed) if obeyed else 'unknown'} "
        f"({write_types['evidence']})"
    )
    if "interrupted" in report:
        lines.append(f"motions: {report['interrupted']}")
    if "evidence" in report:
        for key, item in report["evidence"].items():
            if key == "stream" or (key == "write_types" and item["evidence"] == write_types["evidence"]):
                continue  # printed above
            lines.append(f"{key}: {item['value']} [{item['confidence']}] {item['evidence']}")
        stream = report["evidence"]["stream"]
        if stream.get("value", "layout") is None:
            lines.append("stream layout: none (the robot streams nothing): use feedback='polled'")
        else:
            lines.append(
                f"stream layout [{stream['confidence']}], byte order {stream['byte_order']!r}, "
                f"{stream['rate_hz']:g} frames/s ({stream['rate_evidence']}):"
            )
            for name, f in sorted(stream["fields"].items(), key=lambda kv: kv[1]["offset"]):
                lines.append(
                    f"  {f['offset']:3d} {f['type']} {name:18s} x {f['scale']:.6g} ({f['unit'] or 'fitted'}) "
                    f"[{f['confidence']}]"
                )
            if stream["unexplained_bytes"]:
                lines.append(f"  unexplained bytes: {stream['unexplained_bytes']}")
    return "\n".join(lines)


def _plain(value: Any) -> Any:
    if isinstance(value, RobotProfile):
        return value.to_dict()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return str(value)


def main(args) -> int:
    """The ``xgo-gym probe`` command."""
    base = resolve_profile(args.profile)
    out = Path(args.out)
    report_path = out.with_name(out.stem + ".probe.json")

    def ask(question: str) -> bool:
        if args.yes:
            return True
        answer = input(f"{question} The robot will move. [yes/no] ")
        return answer.strip().lower() in ("y", "yes")

    if args.baud is None:
        rider = find_baudrate(lambda rate: Rider.open(args.port, rate, profile=base))
        baud = rider.link.baudrate
        if baud != COMMON_BAUDRATES[0]:
            print(
                f"the robot answers at {baud} baud, not {COMMON_BAUDRATES[0]}: pass --baud {baud} to the "
                f"scripts and baudrate={baud} to gym.make and Rider.open"
            )
    else:
        rider = Rider.open(args.port, args.baud, profile=base)
    started = time.monotonic()
    report: dict[str, Any] = {}
    telemetry = None
    if getattr(args, "rerun", None) or getattr(args, "rerun_spawn", False):
        from xgo_gym.telemetry import Telemetry

        telemetry = Telemetry(args.rerun, spawn=args.rerun_spawn, application="xgo_gym probe")
    stop_on_signals()
    try:
        report = probe(rider, move=args.move, base=base, confirm=ask, telemetry=telemetry)
    except KeyboardInterrupt:
        report.setdefault("interrupted", "Ctrl-C: neutral set-points sent")
        print("interrupted: neutral set-points sent")
        return 130
    finally:
        try:
            if rider.link.is_open:
                neutral(rider)
                rider.stop()
        except XgoError:
            pass
        rider.close()
        if telemetry is not None:
            telemetry.close()
        if report:
            report["baudrate"] = rider.link.baudrate
            report["seconds"] = round(time.monotonic() - started, 1)
            report_path.write_text(json.dumps(report, indent=1, default=_plain) + "\n")
    print(format_report(report))
    print(f"report: {report_path}")
    if "profile" in report:
        report["profile"].save(out)
        print(f"profile: {out}")
        return 0
    if args.move:
        print("no profile written: the motions did not complete")
        return 1
    return 0
