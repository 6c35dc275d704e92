"""Envs stepped as a batch (xgo_gym.envs.batched over xgo_gym.sim.board_batch): bitwise the envs
they stand for, on every id and test robot, through resets, falls, pushes, latency, implausible
frames, bad actions and attribute reads; and the batch's pieces against their scalar twins."""

from __future__ import annotations

import copy
import math

import gymnasium as gym
import numpy as np
import pytest
from robots import ROBOTS
from test_vec_env import _same

import xgo_gym
from xgo_gym.envs import workers
from xgo_gym.envs.batched import BatchedEnvGroup, batch_refusal
from xgo_gym.envs.env_group import EnvGroup
from xgo_gym.envs.workers import EnvMaker
from xgo_gym.errors import ActionError, SimulationError
from xgo_gym.protocol import plausibility
from xgo_gym.protocol.feedback import FEEDBACK_FIELDS
from xgo_gym.protocol.frame_arrays import LayoutArrays
from xgo_gym.protocol.frames import encode_read_request, encode_write
from xgo_gym.protocol.profile import RICH_PROFILE, resolve_profile
from xgo_gym.protocol.registers import BY_NAME
from xgo_gym.sim.board_batch import BatchStateError, BoardBatch
from xgo_gym.sim.firmware import BOARD_STATE
from xgo_gym.sim.parameters import apply_parameters
from xgo_gym.sim.virtual_rider import Mode, VirtualRider

ENV_IDS = xgo_gym.ENV_IDS
#: A board's firmware state, all but the batch's own bookkeeping (its ring of pending writes, which a
#: board's register file holds instead, and the counters it hands over).
FIRMWARE_FIELDS = [
    name
    for name in BOARD_STATE.names
    if not name.startswith("pending_")
    and name not in ("setpoint_bytes", "frames_received", "writes_applied", "feedback_sent")
]
#: Short episodes: the autoreset comes within a test.
SHORT = {"max_episode_steps": 50}


#: The rich simulation stream, one frame per step, and every field in it (the default is the stock
#: robot's bare stream, 47 frames a second, its status and odometry read from registers each step).
RICH = {"robot_profile": RICH_PROFILE, "observation_set": "stream"}
PROFILES = {"stock": {}, "rich": RICH}


@pytest.fixture(autouse=True)
def _batches_of_any_size(monkeypatch):
    """A batch of two is as bitwise as one of 64; vector envs batch below workers.MIN_BATCH here
    (the threshold is a matter of speed only)."""
    monkeypatch.setattr(workers, "MIN_BATCH", 2)


def _vector(env_id: str, n: int, batched: bool, **kwargs):
    return gym.make_vec(
        env_id, num_envs=n, vectorization_mode="vector_entry_point", workers=0, batched=batched, **kwargs
    )


def _same_infos(a: dict, b: dict) -> bool:
    if a.keys() != b.keys():
        return False
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, dict):
            if not _same_infos(x, y):
                return False
        elif isinstance(x, np.ndarray) and x.dtype != object:
            if x.dtype != y.dtype or not np.array_equal(x, y, equal_nan=True):
                return False
        elif not all(p == q for p, q in zip(x, y)):
            return False
    return True


def _compare(env_id: str, n: int, steps: int, seed: int = 3, actions=None, **kwargs):
    """Step the batched vector env and the one-by-one one side by side; both, for more checks."""
    reference = _vector(env_id, n, batched=False, **kwargs)
    batched = _vector(env_id, n, batched=True, **kwargs)
    expected, got = reference.reset(seed=seed), batched.reset(seed=seed)
    assert np.array_equal(expected[0], got[0]) and _same_infos(expected[1], got[1])
    rng = np.random.default_rng(seed)
    ends = 0
    for step in range(steps):
        action = rng.uniform(-1, 1, (n, 3)) if actions is None else actions(rng, step)
        expected, got = reference.step(action), batched.step(action)
        for k in range(4):
            assert expected[k].dtype == got[k].dtype and np.array_equal(expected[k], got[k]), (step, k)
        assert _same_infos(expected[4], got[4]), step
        ends += int((expected[2] | expected[3]).sum())
    return reference, batched, ends


def _step_side_by_side(alone: EnvGroup, batch: BatchedEnvGroup, steps: int, seed: int) -> None:
    """Step two groups of the same envs with the same random actions (Gymnasium's next-step
    autoreset), each step's results bitwise the same."""
    rng = np.random.default_rng(seed)
    finished = [False] * len(alone.envs)
    for step in range(steps):
        action = rng.uniform(-1, 1, (len(alone.envs), 3))
        expected, got = alone.step_or_reset(action, finished), batch.step_or_reset(action, finished)
        for k in range(4):
            assert np.array_equal(expected[k], got[k]), (step, k)
        assert all(map(_same, expected[4], got[4])), step
        finished = list(expected[2] | expected[3])


@pytest.mark.slow
@pytest.mark.parametrize("profile", sorted(PROFILES))
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_batched_steps_are_bitwise_the_envs_one_by_one(env_id, profile):
    # The tasks' own randomization: payload, friction, gains, latency up to 40 ms, noise, pushes.
    reference, batched, ends = _compare(env_id, 4, 120, **SHORT, **PROFILES[profile])
    group = batched.shared.local
    assert isinstance(group, BatchedEnvGroup) and group.refusal is None and group.batch is not None
    assert ends >= 2 * 4  # every env went through the autoreset twice
    reference.close(), batched.close()


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_a_batch_of_one_is_bitwise_the_env_alone(env_id):
    # A vector env of one env steps it by itself (faster); a batch of one still is the env.
    makers = [EnvMaker(env_id, SHORT)]
    alone, batch = EnvGroup(makers), BatchedEnvGroup(makers)
    assert np.array_equal(alone.reset([9], [None])[0][0], batch.reset([9], [None])[0][0])
    assert batch.batch is not None and not isinstance(
        _vector(env_id, 1, batched=True).shared.local, BatchedEnvGroup
    )
    _step_side_by_side(alone, batch, 120, seed=9)
    alone.close(), batch.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_the_suite_wide_properties_hold_over_a_batch(env_id):
    # tests/test_envs.py's per-env properties, on the batched vector env's outputs.
    envs = _vector(env_id, 3, batched=True, **SHORT)
    observations, _ = envs.reset(seed=2)
    rng = np.random.default_rng(2)
    seen = [observations]
    for _ in range(80):
        observations, rewards, terminated, truncated, infos = envs.step(rng.uniform(-1, 1, (3, 3)))
        assert observations.dtype == np.float32 and all(
            map(envs.single_observation_space.contains, observations)
        )
        assert not np.shares_memory(observations, seen[-1])
        stepped = infos.get("_stale", np.zeros(3, bool))  # an autoreset's info has no step keys
        if stepped.any():
            terms = [infos[key] for key in infos if key.startswith("reward_")]
            total = np.zeros(3)
            for value in terms:
                total = total + value
            assert len(terms) >= 3 and np.array_equal(total[stepped], rewards[stepped])
        seen.append(observations)
    spread = np.ptp(np.array(seen), axis=(0, 1))
    allowed = (
        envs.shared.local.envs[0].unwrapped.observation_structure.get("command")
        if "Balance" in env_id
        else None
    )
    constant = np.flatnonzero(spread == 0.0)
    assert all(allowed is not None and allowed.start <= c < allowed.stop for c in constant)
    envs.close()


def test_falls_pushes_and_stale_neighbours_stay_bitwise():
    # Pushes hard enough to topple the robot: falls, the fallen board, tilt terminations.
    pushes = {"push_probability": 0.2, "push_impulse": [0.6, 0.9]}
    reference, batched, ends = _compare("XGO/RiderBalance-v1", 4, 150, randomization=pushes)
    assert ends >= 8
    reference.close(), batched.close()


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_every_test_robot_batches_or_says_why_not_and_stays_bitwise(robot):
    profile = resolve_profile(ROBOTS[robot])
    # The set each robot can feed: the stock robot has no gyroscope for the documented set.
    observation_set = "stock" if robot == "stock" else "documented"
    kwargs = {"robot_profile": profile, "observation_set": observation_set, **SHORT}
    if profile.stream is None:
        kwargs["feedback"] = "polled"
    reference, batched, _ = _compare("XGO/RiderBalance-v1", 2, 60, **kwargs)
    group = batched.shared.local
    if profile.stream is None:  # polled feedback: register reads, a frame at a time
        assert group.refusal == "the batch runs its boards until their stream's next frame"
    else:  # every stream batches, at any rate, its missing fields read from the registers
        assert group.refusal is None and group.batch is not None and group.in_batch.all()
    reference.close(), batched.close()


def test_implausible_frames_are_waited_past_by_each_env_itself(monkeypatch):
    # A pitch rate limit no balancing robot keeps: frames are judged implausible now and then, and
    # the client waits for the next one, as a lone env's client does.
    monkeypatch.setitem(plausibility.PLAUSIBLE_RATES, "pitch", 0.2)
    reference, batched, _ = _compare("XGO/RiderBalance-v1", 3, 80)
    counters = [env.unwrapped.rider.counters.implausible_feedback for env in reference.shared.local.envs]
    assert sum(counters) >= 3
    reference.close(), batched.close()


def test_a_nan_action_raises_as_the_env_alone_raises_and_the_batch_goes_on():
    batched = _vector("XGO/RiderBalance-v1", 3, batched=True)
    batched.reset(seed=0)
    batched.step(np.zeros((3, 3)))
    bad = np.zeros((3, 3))
    bad[1, 0] = math.nan
    with pytest.raises(ActionError, match="neutral set-points were sent"):
        batched.step(bad)
    board = batched.call("open_robot") and batched.shared.local.envs[1].unwrapped.backend.board
    speed = BY_NAME["speed"].address
    last = [payload for _, address, payload in board.wire.pending_writes() if address == speed]
    assert (last or [board.wire.memory[speed]])[-1] == b"\x80"  # neutral, through the latency
    batched.reset(seed=1)
    observations, *_ = batched.step(np.zeros((3, 3)))
    assert np.isfinite(observations).all() and batched.shared.local.batch is not None
    batched.close()


def test_the_client_of_each_env_sees_the_packets_the_batch_took_for_it():
    profile = resolve_profile(ROBOTS["bare_frames"])
    reference, batched, _ = _compare("XGO/RiderBalance-v1", 2, 30, robot_profile=profile)
    batched.call("open_robot")  # the clients take over their state
    for mine, theirs in zip(batched.shared.local.envs, reference.shared.local.envs):
        a, b = mine.unwrapped.rider, theirs.unwrapped.rider
        same = np.array_equal(
            list(a.latest_feedback.as_dict().values()),
            list(b.latest_feedback.as_dict().values()),
            equal_nan=True,
        )
        assert same and a.latest_feedback_time == b.latest_feedback_time
        assert a.latest_feedback_bytes == b.latest_feedback_bytes and a.link_counters() == b.link_counters()
    reference.close(), batched.close()


def test_reading_an_env_mid_episode_sees_where_the_batch_has_it():
    reference, batched, _ = _compare("XGO/RiderVelocity-v1", 2, 20)
    truth = batched.call("open_robot")  # anything that touches the envs: they get the batch's state
    assert len(truth) == 2
    times = [env.unwrapped.backend.truth()["sim_time"] for env in batched.shared.local.envs]
    expected = [env.unwrapped.backend.truth()["sim_time"] for env in reference.shared.local.envs]
    assert times == expected
    rng = np.random.default_rng(5)
    for _ in range(30):  # and the batch goes on from there, bitwise
        action = rng.uniform(-1, 1, (2, 3))
        a, b = reference.step(action), batched.step(action)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    reference.close(), batched.close()


def test_a_batched_env_renders_what_the_env_one_by_one_renders():
    options = {"render_mode": "rgb_array", "width": 64, "height": 48}
    reference, batched, _ = _compare("XGO/RiderBalance-v1", 2, 15, **options)
    frames, expected = batched.render(), reference.render()
    assert len(frames) == 2 and all(np.array_equal(a, b) for a, b in zip(frames, expected))
    assert frames[0].shape == (48, 64, 3) and frames[0].std() > 0
    reference.close(), batched.close()


def test_a_link_that_times_out_before_the_frame_is_run_to_its_deadline_bitwise():
    reference, batched, _ = _compare("XGO/RiderBalance-v1", 2, 5)
    for envs in (reference, batched):
        envs.set_attr("feedback_timeout", [0.05, 0.01])  # env 1 now times out before its frame
    assert batched.shared.local.in_batch.all()
    for _ in range(5):
        a, b = reference.step(np.zeros((2, 3))), batched.step(np.zeros((2, 3)))
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
        assert _same_infos(a[4], b[4])
    assert b[4]["stale"][1] and not b[4]["stale"][0]  # env 1's steps are stale, as they would be alone
    reference.close(), batched.close()


class _ReadsTheImu(gym.Wrapper):
    """Reads the IMU's registers before each step: bytes the batch's boards do not take."""

    def step(self, action):
        self.env.unwrapped.rider.read("imu")
        return self.env.step(action)


def test_bytes_the_batch_does_not_take_run_the_board_by_itself_and_stay_bitwise():
    makers = [lambda: _ReadsTheImu(gym.make("XGO/RiderBalance-v1", **SHORT)) for _ in range(3)]
    alone, batch = EnvGroup(makers), BatchedEnvGroup(makers)
    assert batch.refusal is None  # an action wrapper, a wrapper that talks to the robot: as they are
    expected, got = alone.reset([4, 5, 6], [None] * 3), batch.reset([4, 5, 6], [None] * 3)
    assert all(np.array_equal(a, b) for a, b in zip(expected[0], got[0]))
    _step_side_by_side(alone, batch, 40, seed=4)
    # Each read took its board out of the batch for the rest of its step; the next step took it back.
    assert batch.in_batch.all()
    assert batch.envs[0].unwrapped.rider.counters.reads >= 40
    alone.close(), batch.close()


def test_a_failure_of_the_batch_ends_every_waiting_step_with_it_and_the_next_step_goes_on(monkeypatch):
    batched = _vector("XGO/RiderBalance-v1", 3, batched=True)
    batched.reset(seed=0)
    batched.step(np.zeros((3, 3)))
    group = batched.shared.local
    run_until = group.batch.run_until

    def diverges(rows, deadlines):
        raise SimulationError("the physics diverged")

    monkeypatch.setattr(group.batch, "run_until", diverges)
    with pytest.raises(SimulationError, match="diverged"):
        batched.step(np.zeros((3, 3)))
    monkeypatch.setattr(group.batch, "run_until", run_until)
    batched.reset(seed=1)  # no step is left half done: the next goes on
    observations, *_ = batched.step(np.zeros((3, 3)))
    assert np.isfinite(observations).all() and group.in_batch.all()
    batched.close()


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"faults": {"drop": 0.01}}, "faults"),
        ({"wire_time": True}, "wire-time"),
        ({"feedback": "polled", "robot_profile": RICH_PROFILE, "observation_set": "documented"}, "stream"),
    ],
)
def test_envs_the_batch_cannot_step_are_stepped_one_by_one(kwargs, reason):
    envs = [gym.make("XGO/RiderBalance-v1", **kwargs) for _ in range(2)]
    assert reason in batch_refusal(envs)
    assert batch_refusal([gym.wrappers.ClipAction(gym.make("XGO/RiderBalance-v1"))]) is None
    mixed = [gym.make("XGO/RiderBalance-v1"), gym.make("XGO/RiderBalance-v1", **RICH)]
    assert batch_refusal(mixed) == "the envs differ in scene or robot profile"
    group = BatchedEnvGroup([EnvMaker("XGO/RiderBalance-v1", kwargs)] * 2)
    group.reset([0, 1], [None, None])
    observations, *_ = group.step_or_reset(np.zeros((2, 3)), [False, False])
    assert group.batch is None and observations.shape == (2, *group.envs[0].observation_space.shape)
    group.close()


# ---------------------------------------------------------------------- the batch's pieces


def _boards(firmwares=("lqr", "lqr", "lqr")):
    """Boards in every state the batch steps: latencies (one longer than two steps), a fractional
    servo delay, no noise, heading hold off, roll balance on with a roll set-point."""
    boards = []
    for k, (latency, servo_delay, noise) in enumerate(
        [(0.0, 0.06, 1.0), (0.03, 0.05, 0.0), (0.05, 0.07, 2.0)]
    ):
        board = VirtualRider(seed=k, profile=RICH_PROFILE, firmware=firmwares[k])
        apply_parameters(
            board, {"latency": latency, "servo_delay": servo_delay, "sensor_noise_scale": noise}, k
        )
        board.reset(yaw=0.3 * k)
        boards.append(board)
    boards[1].receive(encode_write(BY_NAME["heading_hold"].address, b"\x00"))
    boards[2].receive(encode_write(BY_NAME["roll_balance"].address, b"\x01"))
    boards[2].receive(encode_write(BY_NAME["roll"].address, b"\xa0"))
    boards[0].receive(encode_write(BY_NAME["feedback"].address, b"\x01"))
    for board in boards:
        board.feedback_enabled = True
        board.run(0.1)  # the writes above land, whatever the latency
        board.take_output()
    return boards


@pytest.mark.parametrize("firmwares", [("lqr", "lqr", "lqr"), ("stock", "lqr", "stock")])
def test_a_board_batch_runs_bitwise_as_its_boards_and_gives_them_back(firmwares):
    # Stock boards' ticks differ in length; boards run to their own deadlines and stand apart in time.
    boards = _boards(firmwares)
    twins = copy.deepcopy(boards)
    batch = BoardBatch(boards)
    rng = np.random.default_rng(0)
    addresses = [BY_NAME[name].address for name in ("speed", "yaw_rate", "height")]
    stood = 0
    for period in range(150):
        data = rng.integers(1, 256, (3, 3))
        for i, twin in enumerate(twins):
            frames = b"".join(encode_write(a, bytes((int(data[i, k]),))) for k, a in enumerate(addresses))
            assert batch.receive(i, frames) == b""
            twin.receive(frames)
        if period % 10 == 5:  # the stock robot's reads of what its stream lacks, answered as the board
            for register in ("status", "odometry", "pitch_angle"):
                request = encode_read_request(BY_NAME[register].address, BY_NAME[register].size)
                for i, twin in enumerate(twins):
                    twin.receive(request)
                    assert batch.receive(i, request) == twin.take_output() != b""
        if period == 60:
            batch.push(1, 1.5, 0.0)  # topples it: the fallen board's loop
            twins[1].physics.push(1.5, 0.0)
        rows = np.array([0, 2]) if period % 5 == 2 else np.arange(3)  # board 1 stands now and then
        deadlines = batch.time + 0.025
        deadlines[2] -= 0.02 if period % 7 == 3 else 0.0  # too short for board 2's next frame
        sent, out = batch.run_until(rows, deadlines)
        frames = iter(out)
        for i, twin in enumerate(twins):
            if i in rows:
                twin.run_until(deadlines[i])
            expected = twin.take_output()
            assert (next(frames).tobytes() if sent[i] else b"") == expected, (period, i)
            assert twin.time == batch.time[i]
            stood += i in rows and not sent[i]
    assert stood >= 10  # board 2's short waits ended at their deadlines, frameless
    assert not batch.balancing[1] and twins[1].mode is Mode.FALLEN
    with pytest.raises(BatchStateError, match="other than set-points and state reads"):
        batch.receive(0, encode_read_request(BY_NAME["imu"].address, BY_NAME["imu"].size))
    for i, (board, twin) in enumerate(zip(boards, twins)):
        batch.store(i)
        assert board.time == twin.time and np.array_equal(board.physics.data.qpos, twin.physics.data.qpos)
        assert board.feedback() == twin.feedback()  # the stock odometry (0x0B) included
        mine, theirs = board.snapshot(), twin.snapshot()
        for name in FIRMWARE_FIELDS:
            assert np.array_equal(mine[name], theirs[name], equal_nan=True), name
        assert board.wire.pending_writes() == twin.wire.pending_writes()
        for _ in range(25):  # a stored board ticks on by itself exactly as its twin
            board.tick(), twin.tick()
        assert board.take_output() == twin.take_output()
        assert board.charge == twin.charge and board.balance_gains == twin.balance_gains


def test_a_board_the_batch_does_not_step_is_refused_at_load():
    board = VirtualRider(profile=RICH_PROFILE)
    board.receive(encode_write(BY_NAME["action"].address, b"\x01"))  # a motion sequence
    board.run(0.02)
    with pytest.raises(BatchStateError, match="motion"):
        BoardBatch([board])


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_layout_arrays_are_the_layout_frame_for_frame(robot):
    layout = resolve_profile(ROBOTS[robot]).stream
    if layout is None:
        pytest.skip("this robot streams nothing")
    arrays = LayoutArrays(layout)
    rng = np.random.default_rng(1)
    values = rng.uniform(0.0, 1.0, (40, len(FEEDBACK_FIELDS)))  # within every type of every layout
    values[:, :2] = rng.integers(0, 100, (40, 2))
    frames = arrays.frames(values)
    assert [f.tobytes() for f in frames] == [layout.encode_frame(tuple(v)) for v in values]
    assert arrays.check(frames).all()
    header, tail = layout.framing.head_bytes, layout.framing.tail_bytes
    decoded = [layout.decode(f.tobytes()[header:-tail]) for f in frames]
    expected = np.array([[getattr(fb, name) for name in FEEDBACK_FIELDS] for fb in decoded])
    assert np.array_equal(arrays.values(frames), expected, equal_nan=True)
    broken = frames.copy()
    broken[3, -1] ^= 0xFF  # the tail
    broken[5, header] ^= 0x01  # a payload bit: the checksum (bare frames have none)
    assert arrays.check(broken).tolist() == [
        i not in (3, 5) or (i == 5 and not layout.framing.checked) for i in range(40)
    ]


def test_write_frames_are_checked_as_the_board_parses_them():
    boards = [VirtualRider(seed=k, profile=RICH_PROFILE) for k in range(3)]
    batch = BoardBatch(boards)
    writes = [[bytearray(encode_write(BY_NAME[n].address, b"\xa0")) for n in ("speed", "yaw_rate", "height")]
              for _ in range(3)]  # fmt: skip
    writes[1][0][-3] ^= 0x01  # board 1's speed write: a bad checksum
    writes[2][1][3] = 0x05  # board 2's yaw-rate write: a TYPE that is not a write
    for i in range(3):
        for frame in writes[i]:
            batch.receive(i, bytes(frame))
    batch.run_until(np.arange(3), batch.time + 0.02)
    for i in range(3):
        batch.store(i)
    speeds = [board.wire.memory[BY_NAME["speed"].address] for board in boards]
    yaw_rates = [board.wire.memory[BY_NAME["yaw_rate"].address] for board in boards]
    assert speeds == [b"\xa0", b"\x80", b"\xa0"] and yaw_rates == [b"\xa0", b"\xa0", b"\x80"]
    assert [board.counters.frames_received for board in boards] == [3, 2, 2]
