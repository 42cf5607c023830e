"""A recording's frames as one MJPG video per camera, to replay them as live cameras.

Run: `.venv/bin/python benchmarks/recording_videos.py RECORDING OUT_DIR [--fps 35]`. Reads a
`drake-swing run --record` directory (drake_swing.hardware.cameras.load_recording) and writes
OUT_DIR/<camera>.avi with every frame in which all cameras delivered an image, so that
`drake-swing run --camera opencv:OUT_DIR/camera_left.avi,OUT_DIR/camera_right.avi` takes them
through OpenCV's capture threads, as it would live cameras' (README "Live run").
"""

import argparse
from pathlib import Path

import cv2

from drake_swing.hardware.cameras import load_recording
from drake_swing.scenario import load_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--fps", type=float, default=35.0)
    args = parser.parse_args()
    cameras = load_scenario().cameras
    names = [c.name for c in cameras]
    frames = load_recording(args.recording, names, [(c.width, c.height) for c in cameras])
    args.out_dir.mkdir(parents=True, exist_ok=True)
    writers = [cv2.VideoWriter(str(args.out_dir / f"{c.name}.avi"),
                               cv2.VideoWriter_fourcc(*"MJPG"), args.fps, (c.width, c.height),
                               False) for c in cameras]
    written = 0
    for frame in frames:
        if any(path is None for path in frame.images):
            continue
        for writer, path in zip(writers, frame.images, strict=True):
            writer.write(cv2.imread(str(args.recording / path), cv2.IMREAD_GRAYSCALE))
        written += 1
    for writer in writers:
        writer.release()
    print(f"{written} frames of {len(frames)} into {args.out_dir}/<camera>.avi")


if __name__ == "__main__":
    main()
