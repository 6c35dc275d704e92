"""The Rider's fixed dimensions, and how far its wheels have carried it.

Pure numbers, with no MuJoCo: the MJCF in ``models/`` is built to them (``models/README.md`` gives
each one's source), the firmware emulation, the host's estimators and the probe compute with them.
"""

from __future__ import annotations

#: Wheel radius, m (55 mm wheels: an estimate, the diameter is not published).
WHEEL_RADIUS = 0.0275


def wheel_travel(left: float, right: float, body: float) -> float:
    """How far (or how fast) the robot has rolled, as its encoders and IMU measure it: the wheels'
    mean angle relative to the legs plus the body's pitch (or their rates), times the radius, m
    (or m/s). The wheels turn relative to the legs, which pitch with the body."""
    return WHEEL_RADIUS * (0.5 * (left + right) + body)


#: Lateral distance between the wheel centres, m.
TRACK_WIDTH = 0.098
#: Leg extension range, m: 0 is the lowest body (116 mm tall), 0.042 the highest (158 mm).
LEG_TRAVEL = 0.042
#: Servo horn length turning servo angle into leg extension, m (the reported leg angles are
#: extension over it; an assumption, as in models/README.md's leg servo gains).
LEG_LEVER_ARM = 0.040
#: Chassis centre above the wheel axle at zero leg extension, m.
CHASSIS_ABOVE_AXLE = 0.0635
