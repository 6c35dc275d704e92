"""Running policies on a real robot safely: preflight, a watchdog, loop timing, recordings.

Nothing here knows whether the link is a real port: the same tools run against the pty-served
virtual Rider, which is how they are tested.

* :func:`preflight` checks firmware, battery and status before anything moves.
* :func:`stop_on_signals` makes Ctrl-C and SIGTERM stop a run the same way.
* :class:`Watchdog` sends neutral set-points whenever the control loop misses its deadline.
* :class:`LoopTimer` measures the achieved rate, overruns and jitter.
* :class:`EpisodeRecorder` writes each episode (timestamps, raw feedback frames, observations,
  actions, link counters) as ``episode_NNN.npz`` plus ``episode_NNN.json``, as soon as it ends,
  so that a crash loses at most the episode in progress, and that one is written on the way out.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from xgo_gym.errors import PreflightError, ReadTimeoutError, RecordingError, XgoError
from xgo_gym.protocol.registers import RiderStatus
from xgo_gym.rider import FEEDBACK_PERIOD, Rider

#: How a Rider's firmware version string starts (the vendor's library tells its robots apart by
#: the first letter: ``R`` Rider, ``M`` and ``L`` its two dogs).
RIDER_FIRMWARE_PREFIX = "R"


def stop_on_signals() -> None:
    """Make SIGINT (Ctrl-C) and SIGTERM raise ``KeyboardInterrupt`` in the main thread, so that a
    script's ``except KeyboardInterrupt`` sends neutral set-points whichever signal stops it.

    SIGINT is set too, not only SIGTERM: a process started in the background (``cmd &`` in a
    non-interactive shell) inherits SIGINT ignored, and would drive on through ``kill -INT``.
    """
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, signal.default_int_handler)


def preflight(
    rider: Rider, min_battery: int = 30, firmware_prefix: str = RIDER_FIRMWARE_PREFIX
) -> dict[str, Any]:
    """Read firmware, battery and status; raise :class:`PreflightError` unless all are fine.

    ``firmware_prefix`` is what the firmware string must start with (``""``: any firmware, for a
    Rider whose version string is unlike the documented ``R-1.2.3`` or that does not answer a read
    of it; the firmware is then ``None``).
    """
    try:
        firmware = rider.read_firmware()
    except ReadTimeoutError:
        if firmware_prefix:
            raise
        firmware = None  # any firmware, even one that does not say which it is
    if firmware is not None and not firmware.strip().startswith(firmware_prefix):
        raise PreflightError(
            f"firmware {firmware!r} is not a Rider's (it should start with {firmware_prefix!r}); "
            "if this robot is a Rider all the same, pass --firmware-prefix '' to accept any firmware"
        )
    battery = rider.read_battery()
    if battery < min_battery:
        raise PreflightError(
            f"battery at {battery} %, below the {min_battery} % this run requires: charge it"
        )
    status = rider.read_status()
    if status != RiderStatus.BALANCING:
        raise PreflightError(f"status 0x{status:02X}: the robot is not balancing; stand it up first")
    return {"firmware": firmware, "battery": battery, "status": status}


class Watchdog:
    """Sends neutral set-points if :meth:`kick` is not called within ``deadline`` seconds.

    A policy that hangs, a garbage collection pause or a stalled host must not leave the robot
    driving on its last set-point: after a trip the watchdog keeps the robot neutral until the
    loop kicks it again.

    Args:
        rider: the client whose link carries the neutral set-points (its writes are thread-safe).
        deadline: seconds allowed between kicks.
    """

    def __init__(self, rider: Rider, deadline: float = 3 * FEEDBACK_PERIOD) -> None:
        self.rider = rider
        self.deadline = deadline
        self.trips = 0
        self._last_kick = time.monotonic()
        self._tripped = False
        self._armed = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="xgo-watchdog", daemon=True)
        self._thread.start()

    def kick(self) -> None:
        """The loop is alive (and, from now on, watched)."""
        self._last_kick = time.monotonic()
        self._tripped = False
        self._armed = True

    def disarm(self) -> None:
        """Stop watching until the next :meth:`kick` (between episodes, during resets)."""
        self._armed = False

    def _run(self) -> None:
        while not self._stop.wait(self.deadline / 4):
            if self._armed and not self._tripped and time.monotonic() - self._last_kick > self.deadline:
                self._tripped = True
                self.trips += 1
                try:
                    self.rider.stop()
                except XgoError:
                    return  # the link is gone; the main loop will find out and report it

    def close(self) -> None:
        """Stop watching."""
        self._stop.set()
        self._thread.join()


@dataclass
class LoopTimer:
    """Step start times of a control loop at a nominal ``period``."""

    period: float = FEEDBACK_PERIOD
    starts: list[float] = field(default_factory=list)

    def tick(self) -> None:
        """A step starts now."""
        self.starts.append(time.monotonic())

    def recent_rate_hz(self, window: int = 25) -> float:
        """The step rate over the last ``window`` steps (0 before two steps)."""
        starts = self.starts[-(window + 1) :]
        span = starts[-1] - starts[0] if len(starts) > 1 else 0.0
        return (len(starts) - 1) / span if span > 0 else 0.0

    def report(self) -> dict[str, float]:
        """Achieved rate, overruns (periods longer than 1.5 nominal) and jitter."""
        if len(self.starts) < 2:
            return {
                "steps": len(self.starts),
                "rate_hz": float("nan"),
                "overruns": 0,
                "jitter_ms": float("nan"),
            }
        periods = np.diff(self.starts)
        return {
            "steps": len(self.starts),
            "rate_hz": float(1.0 / periods.mean()),
            "mean_period_ms": float(periods.mean() * 1e3),
            "max_period_ms": float(periods.max() * 1e3),
            "overruns": int(np.sum(periods > 1.5 * self.period)),
            "jitter_ms": float(periods.std() * 1e3),
        }


class EpisodeRecorder:
    """Records episodes into ``folder`` as ``episode_NNN.npz`` + ``episode_NNN.json`` (or, without
    a folder, only into memory: :meth:`recording`)."""

    def __init__(self, folder: str | Path | None, metadata: dict[str, Any] | None = None) -> None:
        self.folder = None if folder is None else Path(folder)
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
        self.metadata = metadata or {}
        self.episode = 0
        self._rows: dict[str, list] = {}
        self._frames: list[bytes] = []
        self._initial_observation: np.ndarray | None = None

    def start(self) -> None:
        """Begin a new episode."""
        self._rows = _no_rows()
        self._frames = []
        self._initial_observation = None

    def observe_reset(self, observation) -> None:
        """The observation the episode starts from (what its first action was chosen on)."""
        self._initial_observation = np.asarray(observation, dtype=np.float32)

    def step(self, observation, action, reward: float, frame: bytes | None) -> None:
        """Record one step; ``frame`` is the raw feedback frame it observed."""
        rows = self._rows
        rows["time"].append(time.time())
        rows["observation"].append(np.asarray(observation, dtype=np.float32))
        rows["action"].append(np.asarray(action, dtype=np.float32))
        rows["reward"].append(float(reward))
        self._frames.append(frame or b"")

    def recording(self, info: dict[str, Any]) -> dict[str, Any]:
        """The episode so far, as :func:`load_recording` gives it back (``info`` joins the metadata)."""
        rows = self._rows or _no_rows()
        steps = len(rows["time"])
        recording = {
            "time": np.array(rows["time"], dtype=np.float64),
            "observation": np.array(rows["observation"], dtype=np.float32).reshape(steps, -1),
            "action": np.array(rows["action"], dtype=np.float32).reshape(steps, 3),
            "reward": np.array(rows["reward"], dtype=np.float64),
            "raw_frames": list(self._frames),
            "metadata": {**self.metadata, **info, "episode": self.episode, "steps": steps},
        }
        if self._initial_observation is not None:
            recording["initial_observation"] = self._initial_observation
        return recording

    def finish(self, info: dict[str, Any]) -> Path:
        """Write the episode now (also for a partial one); returns the npz path."""
        if self.folder is None:
            raise RecordingError("this recorder keeps episodes in memory: take recording() instead")
        path = save_recording(self.folder / f"episode_{self.episode:03d}", self.recording(info))
        self.episode += 1
        self._rows, self._frames = {}, []
        return path

    @property
    def unsaved(self) -> bool:
        """Whether an episode has steps not yet written."""
        return bool(self._rows.get("time"))


def _no_rows() -> dict[str, list]:
    """An episode's columns before its first step."""
    return {"time": [], "observation": [], "action": [], "reward": []}


def save_recording(stem: str | Path, recording: dict[str, Any]) -> Path:
    """Write a recording (``time``, ``observation``, ``action``, ``reward``, ``raw_frames``,
    ``metadata`` and, if known, ``initial_observation``: the one the first action was chosen on)
    as ``STEM.npz`` + ``STEM.json``, as :class:`EpisodeRecorder` does; returns the npz."""
    stem = Path(stem)
    frames = [bytes(f) for f in recording["raw_frames"]]
    initial = {}
    if recording.get("initial_observation") is not None:
        initial["initial_observation"] = np.asarray(recording["initial_observation"], dtype=np.float32)
    np.savez(
        stem.with_suffix(".npz"),
        time=np.asarray(recording["time"], dtype=np.float64),
        observation=np.asarray(recording["observation"], dtype=np.float32),
        action=np.asarray(recording["action"], dtype=np.float32),
        reward=np.asarray(recording["reward"], dtype=np.float64),
        frames=np.frombuffer(b"".join(frames), dtype=np.uint8),
        frame_lengths=np.array([len(f) for f in frames], dtype=np.int32),
        **initial,
    )
    stem.with_suffix(".json").write_text(json.dumps(recording["metadata"], indent=1, default=_plain))
    return stem.with_suffix(".npz")


def load_recording(path: str | Path) -> dict[str, Any]:
    """An episode written by :class:`EpisodeRecorder`: arrays, raw frames split, metadata."""
    path = Path(path)
    try:
        with np.load(path) as data:
            arrays = {key: data[key] for key in data.files}
        meta = json.loads(path.with_suffix(".json").read_text())
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise XgoError(f"{path} is not a readable recording: {exc}") from None
    offsets = np.concatenate([[0], np.cumsum(arrays["frame_lengths"])])
    raw = arrays["frames"].tobytes()
    arrays["raw_frames"] = [raw[a:b] for a, b in zip(offsets[:-1], offsets[1:])]
    arrays["metadata"] = meta
    return arrays


def _plain(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float) and math.isnan(value):
        return None
    return str(value)


class StatusLine:
    """A live status line for a hardware run: step rate, stale steps, tilt, battery, watchdog trips
    and the episode's progress.

    On a terminal it is one line that rich redraws four times a second and clears when the
    episode ends (the per-episode summary stays). On anything else (a pipe, a log file, CI) there
    are no control characters: a plain line every ``plain_every`` steps instead.
    """

    def __init__(self, episodes: int, steps: int, stream=None, plain_every: int = 250) -> None:
        import sys

        self.episodes, self.steps, self.plain_every = episodes, steps, plain_every
        self.stream = stream if stream is not None else sys.stdout
        self.live = None
        if getattr(self.stream, "isatty", lambda: False)():
            from rich.console import Console
            from rich.live import Live

            console = Console(file=self.stream, highlight=False)
            self.live = Live("", console=console, refresh_per_second=4, transient=True)
            self.live.start()

    def text(
        self, episode: int, step: int, rate_hz: float, stale: int, tilt_deg: float, battery, trips: int
    ) -> str:
        """The status as one line of plain text."""
        battery_text = "?" if battery is None else f"{battery:.0f} %"
        return (
            f"episode {episode + 1}/{self.episodes} step {step}/{self.steps} {rate_hz:.1f} Hz, "
            f"stale {stale}, tilt {tilt_deg:.1f}°, battery {battery_text}, watchdog {trips}"
        )

    def update(
        self, episode: int, step: int, rate_hz: float, stale: int, tilt_deg: float, battery, trips: int
    ) -> None:
        """Show the current state (redrawn on a terminal; every ``plain_every`` steps elsewhere)."""
        line = self.text(episode, step, rate_hz, stale, tilt_deg, battery, trips)
        if self.live is not None:
            from rich.text import Text

            self.live.update(Text(line, no_wrap=True, overflow="ellipsis"))
        elif step % self.plain_every == 0:
            print(line, file=self.stream, flush=True)

    def close(self) -> None:
        """Remove the live line (a terminal) before the summary is printed."""
        if self.live is not None:
            self.live.stop()
            self.live = None
