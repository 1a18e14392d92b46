#!/usr/bin/env python
"""Export to a ROS 2 lab: recordings as rosbag2 (MCAP) bags, the calibration as easy_handeye2 files and a launch file.

  export_ros.py session DIR --out BAG      a calibration session (samples.jsonl + images + session.json)
  export_ros.py trials DIR --out BAG       recorded approach-and-grasp runs (trials.jsonl + trial_NN/*.png)
  export_ros.py calibration --calibration-dir CAL --out DIR
                                           CAL's handeye.yaml / registration.yaml as easy_handeye2 .calib files
                                           and a launch file with tf2_ros static_transform_publisher nodes

A bag holds the images (/wrist/image_raw, /stereo/left|right/image_raw) with their camera_info, /joint_states
(ur_robot_driver's joint names), the flange pose on /tf (base_link -> tool0), the samples' or runs' records as JSON
(std_msgs/String on /seagrasp/detections and /seagrasp/records) and, with --calibration-dir, the calibration on
/tf_static (tool0 -> wrist_optical_frame, base_link -> stereo_left_optical_frame). The bag is rosbag2 metadata
version 8 plus one MCAP file (any MCAP reader takes the file alone); no ROS installation is needed to write it (the
rosbags package: pip install seagrasp[ros]). import_ros.py reads such bags back. Frame and topic names: the flags
below (REP 103/105 and ur_robot_driver's names by default).

Examples::

    python scripts/export_ros.py session runs/handeye-20261213-150000 --out handeye.bag --calibration-dir cal/
    python scripts/export_ros.py trials seagrasp-trials --out trials.bag --calibration-dir cal/
    python scripts/export_ros.py calibration --calibration-dir cal/ --out ros/   # then: ros2 launch ros/*.launch.py

Exit code 0 when written, 2 on an operator error (one line on stderr: a missing folder, an existing --out).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from robots.cli import OperatorError, OperatorParser, run_operator


def add_name_arguments(p: argparse.ArgumentParser) -> None:
    """The ROS frame and topic names (robots.ros_names.RosNames), shared with import_ros.py."""
    g = p.add_argument_group("ROS names (defaults: REP 103/105, ur_robot_driver)")
    g.add_argument("--base-frame", default="base_link", help="the robot's base frame (default base_link)")
    g.add_argument("--flange-frame", default="tool0", help="the flange frame (default tool0)")
    g.add_argument("--board-frame", default="board", help="the calibration board's frame (default board)")
    g.add_argument("--wrist-camera", default="wrist",
                   help="eye-in-hand camera name: topics /NAME/image_raw, /NAME/camera_info, frame NAME_optical_frame "
                   "(default wrist)")  # fmt: skip
    g.add_argument("--stereo-camera", default="stereo",
                   help="stereo pair name: /NAME/left/image_raw ..., frame NAME_left_optical_frame (default stereo)")
    g.add_argument("--joint-states-topic", default="/joint_states", help="default /joint_states")
    g.add_argument("--tf-topic", default="/tf", help="default /tf")


def names_from_args(args: argparse.Namespace):
    from robots.ros_names import RosNames

    return RosNames(base_frame=args.base_frame, flange_frame=args.flange_frame, board_frame=args.board_frame,
                    wrist=args.wrist_camera, stereo=args.stereo_camera, joint_states=args.joint_states_topic,
                    tf=args.tf_topic)  # fmt: skip


def _parser() -> argparse.ArgumentParser:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("session", "trials", "calibration"), help="what to export")
    p.add_argument("source", type=Path, nargs="?", help="the session or recording folder (session, trials)")
    p.add_argument("--out", type=Path, required=True, help="the new bag directory (session, trials) or output folder")
    p.add_argument("--calibration-dir", type=Path, metavar="CAL",
                   help="calibration folder (handeye.yaml, registration.yaml, stereo/) for /tf_static and camera_info; "
                   "required for 'calibration'")  # fmt: skip
    p.add_argument("--name", default="seagrasp", help="calibration: the easy_handeye2 name prefix (default seagrasp)")
    add_name_arguments(p)
    return p


def _calibration(cal: Path | None) -> dict:
    """What the calibration folder holds: T_flange_cam, T_base_stereo, the stereo pair (each None when absent)."""
    from approach.calibration import CalibrationDir
    from calib.camera import load_stereo_camera_info
    from robots.io import load_pose_yaml

    out = {"T_flange_cam": None, "T_base_stereo": None, "stereo": None}
    if cal is None:
        return out
    if not cal.is_dir():
        raise OperatorError(f"--calibration-dir {cal}: no such folder")
    d = CalibrationDir(cal)
    if d.handeye.is_file():
        out["T_flange_cam"] = load_pose_yaml(d.handeye).T
    if d.registration.is_file():
        out["T_base_stereo"] = load_pose_yaml(d.registration).T
    if d.has_stereo():
        out["stereo"] = load_stereo_camera_info(d.stereo)
    return out


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return run_operator(lambda: _main(args))


def _main(args: argparse.Namespace) -> int:
    names = names_from_args(args)
    cal = _calibration(args.calibration_dir)
    if args.what == "calibration":
        from calib.outputs import write_ros_exports

        if args.calibration_dir is None:
            raise OperatorError("calibration needs --calibration-dir CAL (with handeye.yaml and/or registration.yaml)")
        if cal["T_flange_cam"] is None and cal["T_base_stereo"] is None:
            raise OperatorError(f"--calibration-dir {args.calibration_dir} has neither handeye.yaml nor "
                                "registration.yaml: run calibrate_handeye / register_stereo first")  # fmt: skip
        files = write_ros_exports(
            args.out, T_flange_cam=cal["T_flange_cam"], T_base_stereo=cal["T_base_stereo"], name=args.name,
            base_frame=names.base_frame, flange_frame=names.flange_frame, wrist_frame=names.wrist_frame,
            stereo_frame=names.stereo_frame("left"), board_frame=names.board_frame,
        )  # fmt: skip
        for k, v in files.items():
            print(f"wrote {k}: {v}")
        print(f"publish with: ros2 launch {files['launch']}")
        return 0
    if args.source is None or not args.source.is_dir():
        raise OperatorError(f"{args.what} needs the folder to export (got {args.source})")
    if args.out.exists():
        raise OperatorError(f"--out {args.out} exists; a bag is written into a new directory")
    try:
        import rosbags  # noqa: F401  (optional dependency: say how to get it)
    except ImportError:
        raise OperatorError("writing bags needs the rosbags package: pip install 'seagrasp[ros]'") from None
    if args.what == "session":
        from calib.ros_session import export_session_bag
        from calib.session import Session

        d = args.source if (args.source / "session.json").is_file() else args.source / "session"
        session = Session.open(d)
        stereo_info = None
        if cal["stereo"] is not None:
            from calib.camera import rectify_stereo

            s, r = cal["stereo"], rectify_stereo(cal["stereo"])
            stereo_info = {"left": (s.left, r.R1, r.P1), "right": (s.right, r.R2, r.P2)}
        n = export_session_bag(session, args.out, names, T_flange_cam=cal["T_flange_cam"],
                               T_base_stereo=cal["T_base_stereo"], stereo_info=stereo_info,
                               progress=sys.stderr.isatty())  # fmt: skip
        print(f"wrote {args.out}: {n} messages from {len(session)} samples of the {session.meta.get('kind')} session")
    else:
        from approach.ros_trials import export_trials_bag

        n = export_trials_bag(args.source, args.out, names, T_flange_cam=cal["T_flange_cam"],
                              T_base_stereo=cal["T_base_stereo"], stereo=cal["stereo"],
                              progress=sys.stderr.isatty())  # fmt: skip
        print(f"wrote {args.out}: {n} messages")
    return 0


if __name__ == "__main__":
    sys.exit(main())
