"""Videos of policies: the policy and the reference controller side by side on the same seed of a scenario
family, each frame captioned with the command, the measured speed, the tilt and any push.

One frame per environment step (20 ms), so the videos play at the robot's own 50 Hz. They are
written as H.264 mp4 through imageio's ffmpeg plugin.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from xgo_gym.errors import RenderError
from xgo_gym.evaluation.suite import Policy, family_env, reference_policy, run_episode

#: Frames per second: one per 20 ms step.
FPS = 50
#: Each policy's half of the frame, pixels (multiples of 16, as H.264 encoders want).
FRAME_SIZE = (320, 240)
#: How long a push stays announced in the caption, s.
PUSH_CAPTION_SECONDS = 0.6


def caption(frame: np.ndarray, lines: list[str], alert: str | None = None) -> np.ndarray:
    """The frame with the lines written over its top left, and an alert (a push) below them in red."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    y = 4
    for line in lines:
        draw.text((6, y), line, fill=(255, 255, 255), stroke_width=2, stroke_fill=(0, 0, 0))
        y += 13
    if alert:
        draw.text((6, y + 2), alert, fill=(255, 60, 40), stroke_width=2, stroke_fill=(0, 0, 0))
    return np.asarray(image)


def record_episode(
    env_id: str,
    name: str,
    policy: Policy | None,
    seed: int,
    family: str,
    steps: int,
    env_kwargs: dict | None = None,
    size: tuple[int, int] = FRAME_SIZE,
) -> list[np.ndarray]:
    """The captioned frames of one evaluation episode (the same episode :func:`run_episode`
    scores: same seed, same family); ``policy`` ``None`` is the task's reference controller."""
    width, height = size
    env = family_env(env_id, family, steps, env_kwargs, render_mode="rgb_array", width=width, height=height)
    act = policy or reference_policy(env)
    frames: list[np.ndarray] = []
    push: dict = {"until": -1.0, "text": ""}

    def on_step(obs, action, reward, info) -> None:
        t = float(info["sim_time"])
        if "push_impulse" in info:
            push["until"] = t + PUSH_CAPTION_SECONDS
            push["text"] = f"push {float(np.linalg.norm(info['push_impulse'])):.2f} N s"
        tilt = math.degrees(math.hypot(float(info["pitch"]), float(info["roll"])))
        lines = [
            f"{name}   t {t:5.2f} s",
            f"command {info['command'][0]:+.2f} m/s  {info['command'][1]:+.2f} rad/s",
            f"speed {info['speed']:+.2f} m/s  tilt {tilt:4.1f} deg",
        ]
        frames.append(caption(env.render(), lines, push["text"] if t <= push["until"] else None))

    try:
        run_episode(env, act, seed, family, on_step=on_step)
    finally:
        env.close()
    return frames


def side_by_side(left: list[np.ndarray], right: list[np.ndarray]) -> list[np.ndarray]:
    """Frames of two episodes next to each other; the one that ended first (a fall) holds its
    last frame."""
    count = max(len(left), len(right))

    def at(frames: list[np.ndarray], i: int) -> np.ndarray:
        return frames[min(i, len(frames) - 1)]

    return [np.concatenate([at(left, i), at(right, i)], axis=1) for i in range(count)]


def write_video(frames: list[np.ndarray], path: Path, fps: int = FPS) -> Path:
    """Write frames as an mp4 (H.264); a :class:`RenderError` if there is nothing or no encoder."""
    if not frames:
        raise RenderError(f"no frames to write to {path}")
    try:
        import imageio.v2 as imageio

        with imageio.get_writer(
            str(path), fps=fps, codec="libx264", quality=7, macro_block_size=16
        ) as writer:
            for frame in frames:
                writer.append_data(frame)
    except (ImportError, OSError, RuntimeError) as exc:
        raise RenderError(f"cannot write the video {path}: {exc} (pip install 'imageio[ffmpeg]')") from None
    return Path(path)


def family_videos(
    env_id: str,
    candidate: tuple[str, Policy],
    families,
    seed: int,
    steps: int,
    out: Path,
    env_kwargs: dict | None = None,
) -> list[Path]:
    """One video per family: the reference controller (left) and the candidate (right) on the family's first
    evaluation seed. Returns the files written (``video_<family>.mp4`` in ``out``)."""
    name, policy = candidate
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for family in families:
        reference = record_episode(env_id, "reference", None, seed, family, steps, env_kwargs)
        trained = record_episode(env_id, name, policy, seed, family, steps, env_kwargs)
        written.append(write_video(side_by_side(reference, trained), out / f"video_{family}.mp4"))
    return written


def link_videos(report: Path, videos: list[Path]) -> None:
    """Append the videos to a report's markdown, one link per family."""
    if not videos:
        return
    lines = ["", "## Videos (reference controller left, policy right, the family's first seed)", ""]
    lines += [f"- [{v.stem.removeprefix('video_')}]({v.name})" for v in videos]
    with open(report, "a") as f:
        f.write("\n".join(lines) + "\n")
