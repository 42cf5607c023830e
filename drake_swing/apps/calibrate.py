"""`drake-swing calibrate`: camera intrinsics and fixed-camera poses from chessboard images
(drake_swing.calibration.chessboard), written as a camera file
(drake_swing.calibration.camera_file)."""

import argparse
import sys

from drake_swing.calibration.chessboard import calibrate_to_file


def main(args: argparse.Namespace) -> int:
    """`drake-swing calibrate`: calibrates, writes the camera file, prints each camera."""
    try:
        calibrations = calibrate_to_file(args.images, args.output)
    except ValueError as e:  # bad images, manifest or poses: the message names the file and fix
        print(f"drake-swing calibrate: {e}", file=sys.stderr)
        return 2
    for c in calibrations:
        p_WC = ", ".join(f"{x:.4f}" for x in c.X_WC.translation())
        print(f"{c.name}: {len(c.images_used)} images, fx fy {c.K[0, 0]:.2f} {c.K[1, 1]:.2f}, "
              f"cx cy {c.K[0, 2]:.2f} {c.K[1, 2]:.2f} px, p_WC ({p_WC}) m; reprojection RMS "
              f"Zhang {c.zhang_rms_px:.3f}, Park-Martin chain {c.handeye_rms_px:.3f}, "
              f"refined chain {c.refined_rms_px:.3f} px")
    print(f"camera file: {args.output}")
    return 0
