#!/usr/bin/env python
"""Import from a ROS 2 lab: a hand-eye calibration recorded as a rosbag2 bag becomes a session we solve; a bag of
recorded runs (export_ros.py trials) becomes a recording folder we replay.

  import_ros.py handeye BAG --out DIR      eye-in-hand session in DIR/session, then:
                                           calibrate_handeye.py --solve-only DIR
  import_ros.py trials BAG --out DIR       trials.jsonl + pictures in DIR, then: replay_trials.py --replay DIR

A hand-eye bag needs the eye-in-hand camera's images (/wrist/image_raw, or /wrist/image_raw/compressed; the name
is --wrist-camera), its intrinsics (/wrist/camera_info, or --intrinsics camera.yaml) and the flange pose: /tf
(and /tf_static) with a chain base_link -> ... -> tool0 as robot_state_publisher publishes it, or /joint_states
with --robot-model (the arm's kinematics). Record it with the arm standing still at each calibration pose, e.g.
`ros2 bag record -s mcap /wrist/image_raw /wrist/camera_info /joint_states /tf /tf_static`: an image becomes a
sample when the joints stand still (below --max-joint-speed) and the flange moved since the last sample (more than
--min-motion-mm or --min-motion-deg). The board is found in every sample as calibrate_handeye.py finds it
(--board, --square-m; a bag written by export_ros.py names its own board).

Examples::

    python scripts/import_ros.py handeye lab.bag --out runs/ros-handeye --board 9x6 --square-m 0.03
    python scripts/calibrate_handeye.py --solve-only runs/ros-handeye --method park
    python scripts/import_ros.py trials trials.bag --out replay/ && python scripts/replay_trials.py --replay replay/

Exit code 0 when imported (handeye: at least 3 samples with the board), 1 when too few samples saw the board,
2 on an operator error (one line on stderr: no bag, missing topics, an --out that is not empty).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from robots.cli import OperatorError, OperatorParser, OutputFolder, run_operator

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the ROS name flags of the sibling export_ros.py
from export_ros import add_name_arguments, names_from_args  # noqa: E402


def _parser() -> argparse.ArgumentParser:
    p = OperatorParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("handeye", "trials"), help="what the bag holds")
    p.add_argument("bag", type=Path, help="the rosbag2 directory (metadata.yaml + *.mcap or *.db3)")
    p.add_argument("--out", type=Path, required=True, help="the new output folder")
    p.add_argument("--board", default=None, help="handeye: COLSxROWS inner corners or charuco:SXxSY (default: the "
                   "board the bag names)")  # fmt: skip
    p.add_argument("--square-m", type=float, default=None, help="handeye: board square side, m (with --board)")
    p.add_argument("--intrinsics", type=Path, help="handeye: camera_info YAML (default: the bag's camera_info)")
    p.add_argument("--robot-model", default=None,
                   help="handeye: ur3, ur5, ur10, ur3e, ur5e, ur10e, ur16e: flange poses from /joint_states when the "
                   "bag has no tf to the flange")  # fmt: skip
    p.add_argument("--max-joint-speed", type=float, default=0.01, metavar="RAD_S",
                   help="handeye: an image counts when no joint moves faster, rad/s (default 0.01)")
    p.add_argument("--min-motion-mm", type=float, default=2.0, help="handeye: new sample after this flange motion")
    p.add_argument("--min-motion-deg", type=float, default=0.5, help="handeye: ... or this flange rotation")
    add_name_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return run_operator(lambda: _main(args))


def _main(args: argparse.Namespace) -> int:
    try:
        from robots.ros import is_bag
    except ImportError:
        raise OperatorError("reading bags needs the rosbags package: pip install 'seagrasp[ros]'") from None
    if not is_bag(args.bag):
        raise OperatorError(f"{args.bag}: not a rosbag2 directory (no metadata.yaml)")
    names = names_from_args(args)
    folder = OutputFolder(args.out)
    folder.check_writable()
    if args.what == "trials":
        from approach.ros_trials import import_trials_bag

        with folder:
            path = import_trials_bag(args.bag, args.out, names)
        print(f"wrote {path}; replay with: replay_trials.py --replay {args.out}")
        return 0
    from calib.board import parse_board
    from calib.camera import load_camera_info
    from calib.ros_session import BagImportOptions, import_handeye_bag
    from calib.session import handeye_inputs_from_session
    from robots.kinematics import ArmModel

    board = None
    if args.board is not None:
        if args.square_m is None:
            raise OperatorError("--board needs --square-m (the square side in metres)")
        board = parse_board(args.board, args.square_m)
    options = BagImportOptions(max_joint_speed_rad_s=args.max_joint_speed, min_motion_m=args.min_motion_mm / 1000,
                               min_motion_deg=args.min_motion_deg)  # fmt: skip
    intr = load_camera_info(args.intrinsics) if args.intrinsics is not None else None
    model = ArmModel.for_robot(args.robot_model) if args.robot_model else None
    with folder:
        session, st = import_handeye_bag(args.bag, args.out / "session", board, names, intrinsics=intr, model=model,
                                         options=options, progress=sys.stderr.isatty())  # fmt: skip
    print(f"{st.images} images on {names.image_topic('wrist')}: {st.samples} samples ({st.detected} with the board; "
          f"flange poses from {st.pose_source}); skipped {st.moving} taken while moving, {st.repeated} at a pose "
          f"already sampled, {st.no_pose} without a flange pose")  # fmt: skip
    print(f"session {session.directory}")
    if st.detected < 3:
        print(f"only {st.detected} samples saw the board; a hand-eye calibration needs at least 3 (better 15+)",
              file=sys.stderr)  # fmt: skip
        return 1
    handeye_inputs_from_session(session)  # the solver reads it
    print(f"solve with: calibrate_handeye.py --solve-only {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
