"""The Rider's fixed dimensions, and how far its wheels have carried it.

Pure numbers, with no MuJoCo: the MJCF in ``models/`` is built to them (``models/README.md`` gives
each one's source), the firmware emulation, the host's estimators and the probe compute with them.
"""

from __future__ import annotations

#: Tyre radius, m (61.6 mm tyres, measured).
WHEEL_RADIUS = 0.0308
#: The wheel radius the stock firmware's conversions assume, m (a 55 mm wheel): its odometry and
#: its speed register are in these units.
STOCK_WHEEL_RADIUS = 0.0275


def wheel_travel(left: float, right: float, body: float) -> float:
    """How far (or how fast) the robot has rolled, as its encoders and IMU measure it: the wheels'
    mean angle relative to the legs plus the body's pitch (or their rates), times the radius, m
    (or m/s). The wheels turn relative to the legs, which pitch with the body."""
    return WHEEL_RADIUS * (0.5 * (left + right) + body)


#: Lateral distance between the wheel centres, m (measured).
TRACK_WIDTH = 0.0866
#: Leg extension range, m: the slide legs reach 45-81 mm, so 0 is the lowest body and 0.036 the
#: highest (the stock firmware's height register spans the same 0-36 mm).
LEG_TRAVEL = 0.036
#: Servo horn length turning servo angle into leg extension, m (the reported leg angles are
#: extension over it; an assumption, as in models/README.md's leg servo gains).
LEG_LEVER_ARM = 0.040
#: Chassis centre above the wheel axle at zero leg extension, m.
CHASSIS_ABOVE_AXLE = 0.063
