"""The client's side of a batched step, compiled: what :class:`~xgo_gym.envs.batched.BatchedEnvGroup`
runs once per step for all its envs, where numpy would need tens of calls on small arrays.

* :func:`setpoint_frames`: ``RiderEnv._send_action`` and ``Rider._set_point`` for every env: the
  applied actions' set-points, encoded by the profile's codecs within the client's safety caps,
  as the write frames the client sends (looked up as it looks them up, by TYPE and byte).
* :func:`receive_packets`: ``Rider._receive`` and ``next_feedback`` for every env's frame: the
  frame checked (header, LEN, TYPE, ADDR, checksum, tail) and decoded field by field as the layout
  decodes it, judged by ``PlausibilityCheck`` and placed on the client's 20 ms grid (``_is_due``).
* :func:`task_arrays`: ``RiderEnv._complete_step``'s observation, reward inputs, truth and end.
* :func:`reward_terms`: the task's reward terms, the functions of :mod:`~xgo_gym.envs.rewards`
  themselves compiled, and their weighted sum (``RiderEnv._reward``).

Statement for statement the scalar code's arithmetic (IEEE double, no fast-math), so that each
env's packets and frames are the very bytes and floats it would have alone.
"""

from __future__ import annotations

import dataclasses
import math
from collections import namedtuple

import numpy as np
from numba import njit

from xgo_gym.envs import rewards
from xgo_gym.envs.rider_env import beyond_deadzone, limit_action
from xgo_gym.protocol.codecs import NEUTRAL_BYTE
from xgo_gym.protocol.feedback import FEEDBACK_FIELDS
from xgo_gym.protocol.frame_arrays import decode_fields, frame_is_valid
from xgo_gym.protocol.plausibility import other_euler_angles

# The env's own scalar functions, compiled (a copy of their arithmetic could drift from them).
_limit_action = njit(cache=True, inline="always")(limit_action)
_beyond_deadzone = njit(cache=True, inline="always")(beyond_deadzone)
_other_euler_angles = njit(cache=True, inline="always")(other_euler_angles)
_ROLL, _PITCH, _YAW = (FEEDBACK_FIELDS.index(name) for name in ("roll", "pitch", "yaw"))


@njit(cache=True)
def setpoint_frames(
    actions, previous, max_change, rows, deadzone, max_speed, max_yaw_rate, height_mid, height_half,
    neutral, step, low, high, table, write_type_index, applied, setpoints, frames,
):  # fmt: skip
    """Each row's applied action (``RiderEnv._applied_action``: the action clipped to [-1, 1], then
    within ``max_change`` of the ``previous`` one; the other rows keep theirs), its set-points and
    its three write frames (``table[type, register, byte]``); the first row with a set-point the
    client refuses, or -1."""
    for i in range(actions.shape[0]):
        if not rows[i]:
            applied[i, :] = previous[i, :]
            continue
        for k in range(3):
            applied[i, k] = _limit_action(actions[i, k], previous[i, k], max_change)
        speed, yaw_rate = applied[i, 0], applied[i, 1]
        if deadzone:
            speed, yaw_rate = _beyond_deadzone(speed, deadzone), _beyond_deadzone(yaw_rate, deadzone)
        setpoints[i, 0] = speed * max_speed
        setpoints[i, 1] = yaw_rate * max_yaw_rate
        setpoints[i, 2] = height_mid + applied[i, 2] * height_half
        for k in range(3):
            value = setpoints[i, k]
            if not (low[k] <= value <= high[k]):
                return i
            byte = NEUTRAL_BYTE + math.floor((value - neutral[k]) / step[k] + 0.5)
            byte = min(255, max(1, byte))
            frames[i, k, :] = table[write_type_index[i], k, byte]
    return -1


@njit(cache=True, inline="always")
def _continues(values, before, then, now, rate_columns, rates, circular, step_columns, steps):
    """``PlausibilityCheck._continues``."""
    if _within(values, before, then, now, rate_columns, rates, circular, step_columns, steps):
        return True
    rated = 0
    for k in range(rate_columns.shape[0]):
        rated += rate_columns[k] == _ROLL or rate_columns[k] == _PITCH or rate_columns[k] == _YAW
    if rated < 3:
        return False
    flipped = before.copy()
    flipped[_ROLL], flipped[_PITCH], flipped[_YAW] = _other_euler_angles(
        before[_ROLL], before[_PITCH], before[_YAW]
    )
    return _within(values, flipped, then, now, rate_columns, rates, circular, step_columns, steps)


@njit(cache=True, inline="always")
def _within(values, before, then, now, rate_columns, rates, circular, step_columns, steps):
    """``PlausibilityCheck._within``."""
    elapsed = max(now - then, 0.02)
    for k in range(rate_columns.shape[0]):
        c = rate_columns[k]
        change = values[c] - before[c]
        if circular[k]:
            change = (change + math.pi) % (2 * math.pi) - math.pi
        if abs(change) > rates[k] * elapsed:
            return False
    for k in range(step_columns.shape[0]):
        c = step_columns[k]
        if abs(values[c] - before[c]) > steps[k]:
            return False
    return True


@njit(cache=True)
def receive_packets(
    frames, expected, framed, frame_type, addr, offsets, codes, big_endian, scales, columns, values,
    range_columns, range_low, range_high, rate_columns, rates, circular, step_columns, steps, arrival,
    period, tolerance, accepted_time, accepted, has_accepted, before_time, before, has_before, gap,
    rejected_time, rejected, has_rejected, step_due, has_step_due, last_frames, new_packets, feedback,
    missing, scratch,
):  # fmt: skip
    """Each ``expected`` row's frame, as the client takes it: ``values`` its decoded fields (NaN
    left for those it lacks), and whether it is a new packet -- a valid frame of the layout,
    plausible, on the grid. Only new packets change the client's state (the baseline, the grid)
    and the env's (its ``feedback``, no packet ``missing``: ``RiderEnv._received``); the other rows
    are for each env to finish by itself from that state."""
    header = 5 if framed else 2
    ok = np.zeros(frames.shape[0], dtype=np.bool_)
    for i in range(frames.shape[0]):
        if not expected[i]:
            continue
        frame = frames[i]
        valid = frame_is_valid(frame, framed, frame_type, addr)
        if not valid:
            continue
        row = values[i]
        decode_fields(frame, header, offsets, codes, big_endian, scales, columns, row, scratch)
        plausible = True
        for k in range(range_columns.shape[0]):
            value = row[range_columns[k]]
            if not (range_low[k] <= value <= range_high[k]):  # NaN fails too
                plausible = False
        if not plausible:
            continue
        now = arrival[i]
        # PlausibilityCheck.accept: against the last accepted packet, the one before it, the rejected.
        judged = 0
        if not has_accepted[i] or _continues(
            row, accepted[i], accepted_time[i], now, rate_columns, rates, circular, step_columns, steps
        ):
            judged = 1
        elif has_before[i] and _continues(
            row, before[i], before_time[i], now, rate_columns, rates, circular, step_columns, steps
        ):
            judged = 2
        elif has_rejected[i] and _continues(
            row, rejected[i], rejected_time[i], now, rate_columns, rates, circular, step_columns, steps
        ):
            judged = 3
        if judged == 0:
            continue
        due = step_due[i]
        on_grid = has_step_due[i] and due - period - tolerance <= now <= due + period
        if on_grid and now < due - tolerance:
            continue  # a packet early for its step is passed over
        step_due[i] = (due if on_grid else now) + period
        has_step_due[i] = True
        if judged == 1:
            has_before[i] = has_accepted[i] and not gap[i]
            before_time[i] = accepted_time[i]
            before[i, :] = accepted[i, :]
        elif judged == 3:
            has_before[i] = False
        accepted_time[i] = now
        accepted[i, :] = row
        has_accepted[i] = True
        has_rejected[i] = False
        gap[i] = False
        last_frames[i, :] = frame
        new_packets[i] += 1
        feedback[i, :] = row
        missing[i] = 0
        ok[i] = True
    return ok


@njit(cache=True)
def task_arrays(
    rows, feedback, command, applied, previous_action, elapsed_steps, max_episode_steps, odometer_origin, start, qpos, qvel, arrival, observed, odometer_column,
    observes_goal, observes_previous_action, low, high, max_tilt, status_column, pitch_column,
    roll_column, odometer_field, wheel_columns, gyro_y_column, gyro_z_column, wheel_radius,
    observations, reward_inputs, truth, ends,
):  # fmt: skip
    """``RiderEnv._complete_step``'s arithmetic for each row, after the goal has advanced: the
    observation (``_observe``), the reward inputs (tilt, speed, odometer: ``_reward_inputs``, the
    gate aside), the info's simulator truth (``SimBackend.truth``), the episode's end (fallen,
    terminated, truncated at the task's limit) and the action that becomes the previous one."""
    for i in range(rows.shape[0]):
        if not rows[i]:
            continue
        fb = feedback[i]
        odometer = fb[odometer_field] - odometer_origin[i]
        k = 0
        for column in observed:
            observations[i, k] = fb[column] - odometer_origin[i] if k == odometer_column else fb[column]
            k += 1
        if observes_goal:
            for j in range(command.shape[1]):
                observations[i, k] = command[i, j]
                k += 1
        if observes_previous_action:
            for j in range(3):
                observations[i, k] = applied[i, j]
                k += 1
        for j in range(k):
            value = observations[i, j]
            if value != value:  # a field the source did not deliver
                value = 0.0
            observations[i, j] = min(max(value, low[j]), high[j])
        pitch, roll = fb[pitch_column], fb[roll_column]
        tilt = max(abs(pitch), abs(roll))
        reward_inputs[i, 0] = tilt
        speed = wheel_radius * (0.5 * (fb[wheel_columns[0]] + fb[wheel_columns[1]]) + fb[gyro_y_column])
        reward_inputs[i, 1] = speed
        reward_inputs[i, 2] = odometer
        w, qx, qy, qz = qpos[i, 3], qpos[i, 4], qpos[i, 5], qpos[i, 6]
        heading = math.atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        x, y = qpos[i, 0], qpos[i, 1]
        truth[i, 0], truth[i, 1], truth[i, 2] = x, y, qpos[i, 2]
        truth[i, 3] = qvel[i, 0] * math.cos(heading) + qvel[i, 1] * math.sin(heading)
        heading0 = start[i, 2]
        truth[i, 4] = (x - start[i, 0]) * math.cos(heading0) + (y - start[i, 1]) * math.sin(heading0)
        truth[i, 5] = heading
        truth[i, 6] = qvel[i, 5]
        truth[i, 7] = arrival[i]
        truth[i, 8], truth[i, 9], truth[i, 10], truth[i, 11] = speed, odometer, pitch, roll
        truth[i, 12] = fb[gyro_z_column]
        fallen = fb[status_column] == 0
        ends[i, 0] = fallen
        ends[i, 1] = fallen or tilt > max_tilt
        elapsed_steps[i] += 1
        ends[i, 2] = not ends[i, 1] and elapsed_steps[i] >= max_episode_steps
        previous_action[i, :] = applied[i, :]


#: :class:`~xgo_gym.envs.rewards.RewardInputs` as the compiled terms read it (by attribute).
_Inputs = namedtuple("_Inputs", [field.name for field in dataclasses.fields(rewards.RewardInputs)])

#: The code of each reward term in :func:`reward_terms` (every term of ``REWARD_TERMS``).
TERM_CODES = {name: code for code, name in enumerate(rewards.REWARD_TERMS)}
_ALIVE, _UPRIGHT, _HOLD_POSITION, _DRIFT = (
    TERM_CODES[n] for n in ("alive", "upright", "hold_position", "drift")
)
_TRACK_SPEED, _TRACK_YAW_RATE, _ACTION_RATE = (
    TERM_CODES[n] for n in ("track_speed", "track_yaw_rate", "action_rate")
)
_ACTION_MAGNITUDE = TERM_CODES["action_magnitude"]
_PROGRESS, _WAYPOINT, _TIME = (TERM_CODES[n] for n in ("progress", "waypoint", "time"))
_compiled = {
    name: njit(cache=True, inline="always")(term.function) for name, term in rewards.REWARD_TERMS.items()
}
_alive, _upright, _hold_position = _compiled["alive"], _compiled["upright"], _compiled["hold_position"]
_drift, _track_speed, _track_yaw_rate = (
    _compiled["drift"],
    _compiled["track_speed"],
    _compiled["track_yaw_rate"],
)
_action_rate, _progress, _waypoint = _compiled["action_rate"], _compiled["progress"], _compiled["waypoint"]
_action_magnitude, _time_taken = _compiled["action_magnitude"], _compiled["time"]


@njit(cache=True, inline="always")
def _term(code, r, sigma):
    """The term of ``code``, unweighted (``sigma`` for the terms that take one)."""
    if code == _ALIVE:
        return _alive(r)
    if code == _UPRIGHT:
        return _upright(r, sigma)
    if code == _HOLD_POSITION:
        return _hold_position(r, sigma)
    if code == _DRIFT:
        return _drift(r)
    if code == _TRACK_SPEED:
        return _track_speed(r, sigma)
    if code == _TRACK_YAW_RATE:
        return _track_yaw_rate(r, sigma)
    if code == _ACTION_RATE:
        return _action_rate(r)
    if code == _ACTION_MAGNITUDE:
        return _action_magnitude(r)
    if code == _PROGRESS:
        return _progress(r)
    if code == _WAYPOINT:
        return _waypoint(r)
    if code == _TIME:
        return _time_taken(r)
    return math.nan


@njit(cache=True)
def reward_terms(
    rows, codes, weights, sigmas, pitch, roll, speed, yaw_rate, odometer, command, applied, previous,
    upright_gate, terms, reward,
):  # fmt: skip
    """Each row's weighted reward terms (``terms[i, k]``, the task's k-th term with its weight and
    sigma) and their sum, in the task's order (``RiderEnv._reward``)."""
    for i in range(rows.shape[0]):
        if not rows[i]:
            continue
        r = _Inputs(
            pitch[i], roll[i], speed[i], yaw_rate[i], odometer[i], command[i, 0], command[i, 1],
            (applied[i, 0], applied[i, 1], applied[i, 2]), (previous[i, 0], previous[i, 1], previous[i, 2]),
            upright_gate[i], 0.0, 0,
        )  # fmt: skip
        total = 0.0
        for k in range(codes.shape[0]):
            value = weights[k] * _term(codes[k], r, sigmas[k])
            terms[i, k] = value
            total += value
        reward[i] = total
