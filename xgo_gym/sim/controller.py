"""The virtual firmware's balance controller: LQR on a wheeled inverted pendulum.

The real driver board balances the robot by itself; the host only sends set-points. The emulation
does the same with a discrete LQR designed, at start-up, on the linearized sagittal model of the
very MuJoCo model it drives (body mass and inertia, centre-of-mass height at the current leg
extension, wheel mass and inertia). Gains are rescheduled when the body height changes.

State, with ``x`` the distance rolled and ``theta`` the body pitch (positive leaning forward)::

    s = [x - x_ref, theta, v - v_ref, theta_dot]
    tau = -K s                (total wheel torque, both hub motors together)

``x_ref`` integrates the (acceleration-limited) speed set-point, so a constant speed is tracked
without steady error and the robot returns to where it was pushed from. The pitch is fed back
relative to the pitch at which the robot balances (its trim), and the hubs' viscous drag, which
the design includes, is fed forward from the speed and yaw-rate set-points: without it a steady
speed would need a steady position error beyond the clip, and the robot would run on. Yaw is a separate loop on
the wheel torque difference: heading hold (a PD on the heading, whose target integrates the yaw
rate set-point) or, with heading hold off, a PI on the yaw rate.

This module designs the controller; :mod:`.firmware` runs it, every tick, over the boards' states.
"""

from __future__ import annotations

import functools
import math
from dataclasses import astuple, dataclass

import numpy as np

GRAVITY = 9.81


@dataclass
class ControllerGains:
    """Named gains of the virtual firmware; the environment may randomize them.

    Attributes:
        q_position: LQR weight on the position error (1/m^2).
        q_pitch: LQR weight on the pitch (1/rad^2).
        q_velocity: LQR weight on the speed error ((s/m)^2).
        q_pitch_rate: LQR weight on the pitch rate ((s/rad)^2).
        r_torque: LQR weight on the wheel torque (1/(N m)^2).
        max_position_error: the position error is clipped to this, m, so that a long push or a
            stall does not turn into a sprint to catch up.
        max_acceleration: the speed set-point is ramped at this rate, m/s^2.
        heading_kp: heading-hold stiffness, N m / rad (torque difference per heading error).
        heading_kd: yaw-rate damping, N m s / rad.
        yaw_rate_ki: yaw-rate integral gain when heading hold is off, N m / rad.
        roll_kp: how fast the legs level the body in roll-balance mode, 1/s.
        max_yaw_acceleration: the yaw-rate set-point is ramped at this rate, rad/s^2.
        max_wheel_speed_fraction: the speed and yaw-rate set-points the firmware tracks are
            scaled down together until the faster wheel's demand, |v| + |yaw rate| x track / 2,
            is at most this fraction of the hub motors' no-load rim speed (1.15 m/s), so that the
            balance loop always keeps torque in hand: a motor at 60 % of its no-load speed still
            has 40 % of its peak torque (the torque falls linearly to zero at no load). Without
            it, a set-point beyond the wheels' reach (1.2 m/s, or 1.0 m/s while turning at
            3 rad/s) saturates the motors and the robot flips. An estimate, and a parameter the
            calibration can fit.
    """

    q_position: float = 60.0
    q_pitch: float = 400.0
    q_velocity: float = 20.0
    q_pitch_rate: float = 2.0
    r_torque: float = 2000.0
    max_position_error: float = 0.15
    max_acceleration: float = 2.0
    heading_kp: float = 0.20
    heading_kd: float = 0.02
    yaw_rate_ki: float = 0.20
    roll_kp: float = 4.0
    max_yaw_acceleration: float = 12.0
    max_wheel_speed_fraction: float = 0.75


def saturate_setpoints(
    speed: float, yaw_rate: float, max_rim_speed: float, half_track: float
) -> tuple[float, float]:
    """Speed and yaw rate scaled down together so that ``|speed| + |yaw_rate| * half_track`` (the
    faster wheel's rim speed, m/s) is at most ``max_rim_speed``; the turn's radius is kept."""
    demand = abs(speed) + abs(yaw_rate) * half_track
    if demand <= max_rim_speed:
        return speed, yaw_rate
    factor = max_rim_speed / demand
    return speed * factor, yaw_rate * factor


@dataclass
class PendulumParameters:
    """The sagittal wheeled-inverted-pendulum model the LQR is designed on."""

    wheel_radius: float
    wheel_mass: float
    """Both wheels, kg."""
    wheel_inertia: float
    """Both wheels about the axle, kg m^2."""
    body_mass: float
    """Everything above the axle, kg."""
    body_com_height: float
    """Body centre of mass above the axle, m."""
    body_inertia: float
    """Body pitch inertia about its centre of mass, kg m^2."""
    wheel_damping: float = 0.0
    """Viscous drag of both hubs together, on the wheels' turn relative to the body, N m s / rad."""


def pendulum_matrices(p: PendulumParameters) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time ``A``, ``B`` of the linearized pendulum, state ``[x, theta, v, omega]``.

    Lagrangian of wheel (rolling without slip, x = r psi) and body (pitch theta, torque tau acting
    between them), linearized about upright::

        (m_w + M + I_w / r^2) x'' + M h theta''                       = tau / r
        M h x''                 + (M h^2 + I_b) theta'' - M g h theta = -tau

    with ``h`` the height of the body's centre of mass above the axle, and the hubs' drag
    ``-b (x' / r - theta')`` acting as ``tau`` does.
    """
    r, m_w, i_w = p.wheel_radius, p.wheel_mass, p.wheel_inertia
    m, h, i_b = p.body_mass, p.body_com_height, p.body_inertia
    mass = np.array([[m_w + m + i_w / r**2, m * h], [m * h, m * h**2 + i_b]])
    mass_inv = np.linalg.inv(mass)
    stiffness = mass_inv @ np.array([[0.0, 0.0], [0.0, m * GRAVITY * h]])
    forcing = mass_inv @ np.array([1.0 / r, -1.0])
    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    a[2:, :2] = stiffness
    a[2:, 2] -= forcing * p.wheel_damping / r
    a[2:, 3] += forcing * p.wheel_damping
    b = np.zeros((4, 1))
    b[2:, 0] = forcing
    return a, b


def discretize(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization, by the exponential of the augmented matrix."""
    n, m = b.shape
    augmented = np.zeros((n + m, n + m))
    augmented[:n, :n] = a * dt
    augmented[:n, n:] = b * dt
    exp = _expm(augmented)
    return exp[:n, :n], exp[:n, n:]


def _expm(matrix: np.ndarray) -> np.ndarray:
    # Scaling and squaring with a Taylor series: exact enough for a 5x5 matrix with small norm.
    norm = np.linalg.norm(matrix, ord=np.inf)
    squarings = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    scaled = matrix / (2**squarings)
    result = np.eye(len(matrix))
    term = np.eye(len(matrix))
    for k in range(1, 16):
        term = term @ scaled / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def dlqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Gain ``K`` of the discrete LQR (``u = -K x``), by iterating the Riccati equation."""
    p = q.copy()
    for _ in range(10_000):
        bt_p = b.T @ p
        gain = np.linalg.solve(r + bt_p @ b, bt_p @ a)
        p_next = q + a.T @ p @ (a - b @ gain)
        if np.max(np.abs(p_next - p)) <= 1e-10 * max(1.0, np.max(np.abs(p))):
            p = p_next
            break
        p = p_next
    bt_p = b.T @ p
    return np.linalg.solve(r + bt_p @ b, bt_p @ a)


def lqr_gains(params: PendulumParameters, gains: ControllerGains, dt: float) -> tuple[float, ...]:
    """The four feedback gains for ``[x error, theta, v error, theta_dot]``.

    Remembered by their inputs: the Riccati iteration takes ~35 ms (about 2,000 iterations at a
    4 ms period), and every board of a vector env of one model designs the same two controllers.
    """
    weights = (gains.q_position, gains.q_pitch, gains.q_velocity, gains.q_pitch_rate, gains.r_torque)
    return _lqr_gains(astuple(params), weights, dt)


@functools.lru_cache(maxsize=256)
def _lqr_gains(params: tuple[float, ...], weights: tuple[float, ...], dt: float) -> tuple[float, ...]:
    a, b = pendulum_matrices(PendulumParameters(*params))
    ad, bd = discretize(a, b, dt)
    *q, r = weights
    k = dlqr(ad, bd, np.diag(q), np.array([[r]]))
    return tuple(float(v) for v in k[0])


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
