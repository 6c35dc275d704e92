"""The stream fields the probe finds from the robot's motion rather than a register: the legs (the
height and roll motions), the wheels (the turn) and their integral (the odometer)."""

from __future__ import annotations

import math

import numpy as np

from xgo_gym.geometry import LEG_LEVER_ARM, LEG_TRAVEL, TRACK_WIDTH, WHEEL_RADIUS, wheel_travel
from xgo_gym.probe.decodings import Assignment, Decoding, fit_scale
from xgo_gym.probe.evidence import FIELD_UNITS, MODEL_TOLERANCE, phase_span, snap, within
from xgo_gym.protocol.registers import (
    HEIGHT_CODEC,
)


class KinematicFits:
    """The legs, wheels and odometer of :class:`~xgo_gym.probe.stream_inference.StreamInference`
    (whose state these methods use)."""

    def _legs(self, candidates: list[Decoding]) -> list[Assignment]:
        # The nominal leg servo angle: extension over the lever arm, the extension from the height
        # set-point, the left-right difference from the measured roll (left leg longer: left up).
        commands = [(time, byte) for time, reg, byte in self.recording.commands if reg == "height"]
        t = self.t
        fraction = np.full(t.shape, 0.5)
        for when, byte in commands:
            value = HEIGHT_CODEC.from_byte(byte)
            fraction[t >= when] = (value - HEIGHT_CODEC.lo) / (HEIGHT_CODEC.hi - HEIGHT_CODEC.lo)
        roll = np.interp(t, self.polled.t, self.polled.angles["roll"])
        half = 0.5 * TRACK_WIDTH * np.tan(roll)
        references = {
            "left_leg": (LEG_TRAVEL * fraction + half) / LEG_LEVER_ARM,
            "right_leg": (LEG_TRAVEL * fraction - half) / LEG_LEVER_ARM,
        }
        steady = self._steady(t, "height")
        fits = {}
        for c in candidates:
            if np.ptp(c.values[steady]) == 0:
                continue
            for name, reference in references.items():
                scale, _, residual = fit_scale(reference[steady], c.values[steady], affine=True)
                if scale > 0:
                    fits[(name, c.offset, c.type)] = (residual, scale, c)
        closest: dict[tuple[int, str], tuple[float, float, Decoding]] = {}
        for (_, offset, kind), value in fits.items():
            if (offset, kind) not in closest or value[0] < closest[(offset, kind)][0]:
                closest[(offset, kind)] = value
        shortlist = sorted(closest.values(), key=lambda v: v[0])[:16]
        best = None
        for i, (_, _, a) in enumerate(shortlist):
            for _, _, b in shortlist[i + 1 :]:
                if a.type != b.type or abs(a.offset - b.offset) < a.size:
                    continue
                for left, right in ((a, b), (b, a)):
                    fl = fits.get(("left_leg", left.offset, left.type))
                    fr = fits.get(("right_leg", right.offset, right.type))
                    if not (fl and fr):
                        continue
                    # The two legs share a unit: a pair whose scales differ is not a pair of legs.
                    score = fl[0] + fr[0] + abs(math.log(fl[1] / fr[1]))
                    if best is None or score < best[0]:
                        best = (score, (left, fl), (right, fr))
        if best is None or best[0] > 0.7:
            return []
        chosen = []
        for name, (c, (residual, scale, _)) in zip(references, best[1:]):
            snapped, unit = snap(scale, FIELD_UNITS[name], MODEL_TOLERANCE)
            chosen.append(
                Assignment(
                    name,
                    c,
                    snapped,
                    unit,
                    residual,
                    "medium" if unit else "low",
                    f"follows the nominal leg geometry over the height and roll motions (relative residual "
                    f"{residual:.3f}, scale {scale:.4g} rad per wire unit"
                    + (f", snapped to {unit}" if unit else ", no round unit within 20 %")
                    + "); left is the leg that extends when the body rolls left side up",
                )
            )
        return chosen

    def _wheels(self, candidates: list[Decoding]) -> list[Assignment]:
        # Right minus left wheel speed is yaw rate x track / radius (turn kinematics).
        yaw_rate = np.interp(self.t, self.polled.t, self.gyro[:, 2])
        difference = yaw_rate * TRACK_WIDTH / WHEEL_RADIUS
        moving = [c for c in candidates if np.ptp(c.values) > 0]
        # Shortlist: the candidates that follow the turn (one wheel speeds up, the other slows).
        turn = within(self.t, phase_span(self.recording, "turn"))

        def follows_turn(c: Decoding) -> float:
            values = c.values[turn]
            if np.ptp(values) == 0:
                return 0.0
            return abs(float(np.corrcoef(values, difference[turn])[0, 1]))

        shortlist = sorted(moving, key=follows_turn, reverse=True)[:16]
        best = None
        for i, a in enumerate(shortlist):
            for b in shortlist[i + 1 :]:
                if a.type != b.type or abs(a.offset - b.offset) < a.size:
                    continue
                scale, _, residual = fit_scale(difference, b.values - a.values)
                if scale < 0:
                    a, b, scale = b, a, -scale  # the right wheel is the one that speeds up
                if best is None or residual < best[0]:
                    best = (residual, a, b, scale)
        if best is None or best[0] > 0.35:
            return []
        residual, left, right, scale = best
        snapped, unit = snap(scale, FIELD_UNITS["left_wheel_speed"], MODEL_TOLERANCE)
        text = (
            f"right minus left follows yaw rate x track / radius over the turn (relative residual {residual:.3f}, "
            f"scale {scale:.4g} rad/s per wire unit" + (f", snapped to {unit}" if unit else "") + ")"
        )
        confidence = "medium" if unit else "low"
        return [
            Assignment(
                "left_wheel_speed", left, snapped, unit, residual, confidence, text + "; slows in a left turn"
            ),
            Assignment(
                "right_wheel_speed",
                right,
                snapped,
                unit,
                residual,
                confidence,
                text + "; speeds up in a left turn",
            ),
        ]

    def _odometer(self, candidates: list[Decoding], wheels: list[Assignment]) -> Assignment | None:
        # Distance rolled: the wheels' mean speed plus the body's pitch rate, integrated, times the radius.
        left, right = wheels
        speed = wheel_travel(
            left.candidate.values * left.scale,
            right.candidate.values * right.scale,
            np.interp(self.t, self.polled.t, self.gyro[:, 1]),
        )
        distance = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(self.t))])
        scored = []
        for c in candidates:
            if np.ptp(c.values) == 0:
                continue
            scale, offset, residual = fit_scale(distance, c.values, affine=True)
            if scale > 0:
                scored.append((residual, c, scale))
        if not scored:
            return None
        residual, c, scale = min(scored, key=lambda s: (round(s[0], 3), s[1].size if s[1].type != "f" else 0))
        if residual > 0.35:
            return None
        snapped, unit = snap(scale, FIELD_UNITS["odometer"], MODEL_TOLERANCE)
        return Assignment(
            "odometer",
            c,
            snapped,
            unit,
            residual,
            "medium" if unit else "low",
            f"follows the integral of the wheels' speed (relative residual {residual:.3f}, scale {scale:.4g} m per "
            f"wire unit" + (f", snapped to {unit}" if unit else "") + ")",
        )
