# Import a LeRobot dataset of XGO Rider episodes back into hardware-evaluation recordings.
"""Turn a LeRobot dataset (v3.0, as ``train/export_dataset.py --format lerobot`` writes it) back
into recordings, ``episode_NNN.npz`` + ``episode_NNN.json`` as the hardware evaluation writes
them, for the tools that read recordings (``export_dataset.py --recordings``, replay, plots).

    python train/import_dataset.py DATASET_FOLDER --out recordings_imported
"""

from __future__ import annotations

import argparse
from pathlib import Path

from xgo_gym.errors import XgoError
from xgo_gym.hardware import save_recording
from xgo_gym.lerobot import read_dataset


def main(argv: list[str] | None = None) -> list[Path]:
    """Import; returns the written recordings' npz paths."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("root", help="the LeRobot dataset's folder (the one holding meta/ and data/)")
    parser.add_argument("--out", required=True, help="folder for the recordings (new, or empty)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    try:
        recordings = read_dataset(args.root)
        if out.exists() and any(out.glob("episode_*")):
            raise XgoError(f"{out} already holds recordings: import into a new or empty folder")
        out.mkdir(parents=True, exist_ok=True)
        paths = [save_recording(out / f"episode_{i:03d}", r) for i, r in enumerate(recordings)]
    except XgoError as exc:
        raise SystemExit(f"import_dataset: {exc}") from None
    steps = sum(len(r["time"]) for r in recordings)
    print(f"{len(paths)} recording(s), {steps} steps, in {out}")
    return paths


if __name__ == "__main__":
    main()
