#!/usr/bin/env python
"""Robustness tally: hostile but realistic inputs at every public entry point and damaged files, counted by area.

Each case ends in one of five ways: a **clear error** (``ValueError`` naming what is wrong), an **honest result**
(one that passes its own validity checks, or a fit that says it is unreliable), a **traceback** (any other
exception), a **silent wrong answer** (a result that fails its checks, or a confident fit of a non-cylinder), or
**data lost** (a damaged or busy file that lost a whole sample, or a read that modified its input). Target: 0
tracebacks, 0 silent wrong answers, 0 lost. The unit tests (``tests/fuzz/``) run a few of these; this runs
hundreds.

Examples:
  python scripts/bench_robustness.py                 # 40 cases per area
  python scripts/bench_robustness.py --cases 100 --seed 3
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from approach.alignment import delta_theta_from_lines
from approach.viewpoint import viewpoint_pose
from calib.camera import load_camera_info, save_camera_info
from calib.handeye import calibrate_hand_eye
from calib.registration import register_stereo
from calib.session import Session
from calib.synthetic import synthetic_eye_in_hand
from detect.cylinder import CylinderCriterion, fit_cylinder
from detect.evaluation.pose import make_non_cylinder_cloud, make_synthetic_cloud
from detect.pcd import PCDCloud, read_pcd, write_pcd
from detect.pipeline import DetectOptions, detect
from detect.stereo import MatcherOptions, compute_disparity
from robots.camera import CameraIntrinsics
from robots.frames import as_T, inv_T, look_at, make_T, transform_points
from robots.io import append_line, atomic_write_bytes, load_pose_yaml, read_json_lines, save_pose_yaml
from robots.kinematics import ArmModel

OUTCOMES = ("clear error", "honest result", "traceback", "silent wrong", "data lost")
SPECIAL = np.array([0.0, 1.0, -1.0, 1e-12, 1e12, np.nan, np.inf, -np.inf])


class Wrong(Exception):
    """A result that fails its validity check."""


class Lost(Exception):
    """A sample lost or an input modified."""


def _hostile(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(0, 2, n)
    mask = rng.random(n) < 0.25
    v[mask] = rng.choice(SPECIAL, int(mask.sum()))
    return v


def _corrupt(A: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, int]:
    B = np.array(A, dtype=np.float64)
    flat = B.reshape(-1, 4, 4)
    k, mode = int(rng.integers(len(flat))), int(rng.integers(0, 6))
    if mode == 1:
        flat[k, 0, 0] = np.nan
    elif mode == 2:
        flat[k, :3, :3] *= 2.0
    elif mode == 3:
        flat[k, 3] = [0, 0, 1, 1]
    elif mode == 4:
        flat[k, :3, 3] = np.inf
    elif mode == 5:
        flat[k, :3, :3] = np.diag([1.0, 1.0, -1.0])
    return B, mode


def _random_T(rng: np.random.Generator) -> np.ndarray:
    return make_T(Rotation.random(random_state=int(rng.integers(2**31))).as_matrix(), rng.normal(0, 1, 3))


# ------------------------------------------------------------------------------------------------ cases
def case_frames(rng, ctx):
    T, mode = _corrupt(_random_T(rng), rng)
    out = inv_T(T)
    if mode:
        raise Wrong(f"inv_T passed a broken pose (mode {mode})")
    if not np.allclose(out @ T, np.eye(4), atol=1e-9):
        raise Wrong("inv_T is not the inverse")
    transform_points(T, rng.normal(size=(4, 3)))
    look_at(_hostile(rng, 3), _hostile(rng, 3))


def case_intrinsics(rng, ctx):
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    if rng.random() < 0.6:  # one entry broken
        K[int(rng.integers(2)), int(rng.integers(3))] = rng.choice(SPECIAL)
    size = int(rng.choice([640, 0, -640, 10**6]))
    intr = CameraIntrinsics(K, size, 480, np.zeros(int(rng.choice([0, 3, 4, 5, 6, 8]))))
    if not (np.all(np.isfinite(intr.K)) and intr.K[0, 0] > 0 and intr.width > 0):
        raise Wrong(f"accepted {intr}")


def case_viewpoint(rng, ctx):
    p, a, s, st = _hostile(rng, 3), _hostile(rng, 3), _hostile(rng, 3), float(_hostile(rng, 1)[0])
    T = viewpoint_pose(p, a, s, st, ray_origin=_hostile(rng, 3) if rng.random() < 0.5 else None)
    as_T(T)


def case_delta_theta(rng, ctx):
    L = _hostile(rng, 6).reshape(2, 3)
    if rng.random() < 0.3:
        L[1] = L[0] if rng.random() < 0.5 else [L[0, 1], -L[0, 0], L[0, 2]]  # coincident or perpendicular
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]]) if rng.random() < 0.5 else None
    d = delta_theta_from_lines(L, K)
    L2 = L / np.linalg.norm(L[:, :2], axis=1, keepdims=True)
    if abs(L2[0, :2] @ L2[1, :2]) < np.cos(np.radians(30)) or not 0 <= d <= 90:
        raise Wrong(f"delta theta {d} from contours that are not a cylinder's")


def case_cylinder(rng, ctx):
    shape = rng.choice(["plane", "sphere", "noise", "range", "cylinder"])
    if shape in ("plane", "sphere", "noise"):
        P = make_non_cylinder_cloud(rng, shape)
    else:
        c = make_synthetic_cloud(rng, n_cylinder=1500, n_plane=500)
        rr = (5.0, 10.0) if shape == "range" else (0.01, 0.1)
        fit = fit_cylinder(c.points, c.normals, criterion=CylinderCriterion(0.005, radius_range=rr), seed=0)
        if shape == "range" and fit.reliable:
            raise Wrong(f"reliable fit r={fit.radius:.2f} m in an impossible radius range")
        if shape == "cylinder" and fit.reliable and abs(fit.radius - c.truth.radius) > 0.005:
            raise Wrong(f"reliable fit off by {abs(fit.radius - c.truth.radius) * 1e3:.1f} mm")
        return
    fit = fit_cylinder(P, None if rng.random() < 0.5 else rng.normal(size=P.shape), seed=0)
    if fit.reliable:
        raise Wrong(f"a {shape} fitted as a reliable cylinder r={fit.radius:.3f} m")


def case_handeye(rng, ctx):
    d = ctx["handeye"]
    A, B = d.T_base_flange, d.T_cam_board
    if rng.random() < 0.5:
        A, mode = _corrupt(A, rng)
    else:
        B, mode = _corrupt(B, rng)
    res = calibrate_hand_eye(A, B, str(rng.choice(["tsai", "park", "refined"])))
    if mode:
        raise Wrong(f"solved on a broken pose (mode {mode})")
    if np.linalg.norm(res.T_flange_cam[:3, 3] - d.T_flange_cam[:3, 3]) > 0.01:
        raise Wrong("hand-eye off by > 10 mm")


def case_registration(rng, ctx):
    d = ctx["handeye"]
    T_stereo_board = np.linalg.inv(ctx["T_base_stereo"]) @ d.T_base_board
    args = [d.T_base_flange, d.T_flange_cam, d.T_cam_board, np.repeat(T_stereo_board[None], len(d.T_cam_board), 0)]
    k = int(rng.choice([0, 2, 3]))
    args[k], mode = _corrupt(args[k], rng)
    res = register_stereo(*args)
    if mode:
        raise Wrong(f"registered a broken pose (mode {mode})")
    as_T(res.T_base_stereo)


def case_kinematics(rng, ctx):
    arm = ctx["arm"]
    if rng.random() < 0.5:
        as_T(arm.fk(_hostile(rng, 6)))
        return
    q = rng.uniform(-2.0, 2.0, 6)
    T, mode = _corrupt(arm.fk(q), rng)
    sol = arm.ik(T, q_near=q + 0.05, rng=np.random.default_rng(0))
    if mode:
        raise Wrong(f"IK solved a broken pose (mode {mode})")
    if not np.allclose(arm.fk(sol), T, atol=1e-6):
        raise Wrong("IK returned a configuration that misses the pose")


def case_detect(rng, ctx):
    shape = [(0, 0, 3), (1, 1, 3), (40, 30, 3), (90, 120, 3), (60, 80), (60, 80, 4)][int(rng.integers(6))]
    img = (rng.random(shape) * 255).astype([np.uint8, np.uint8, np.float32, np.uint16][int(rng.integers(4))])
    det = detect(img)
    if det.present and det.lines is None:
        raise Wrong("present without lines")


def case_detect_options(rng, ctx):
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    if rng.random() < 0.5:
        K[int(rng.integers(2)), int(rng.integers(3))] = rng.choice(SPECIAL)
    radius = float(rng.choice([0.05, 0.0, -0.05, np.nan, np.inf]))
    opts = DetectOptions(radius=radius, K=K, work_width=int(rng.choice([256, 16, -1])))
    if not (opts.radius > 0 and np.isfinite(opts.radius) and opts.K[0, 0] > 0 and np.all(np.isfinite(opts.K))):
        raise Wrong(f"accepted radius {opts.radius}, K {opts.K.tolist()}")


def _digest(d: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(d.rglob("*")):
        if p.is_file() and p.name != "session.lock":
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


def case_session(rng, ctx):
    d = Path(tempfile.mkdtemp(dir=ctx["tmp"]))
    s = Session.create(d / "s", "handeye", {"water": "air"})
    n = int(rng.integers(2, 8))
    for k in range(n):
        s.append({"k": k})
    s.close()
    path = d / "s" / "samples.jsonl"
    data = path.read_bytes()
    lines = data.splitlines(keepends=True)
    how = rng.choice(["truncate", "garbage", "duplicate"])
    if how == "truncate":
        data = data[: int(rng.integers(1, len(data)))]
    elif how == "garbage":
        data = b"".join([*lines[:1], b"\x00garbage\n", *lines[1:]])
    else:
        data = b"".join([*lines, lines[-1]])
    path.write_bytes(data)
    before = _digest(d)
    try:
        got = Session.open(d / "s")
    finally:
        if _digest(d) != before:
            raise Lost("reading modified the session")
    whole = data.count(b"\n")
    if how != "truncate":
        raise Wrong(f"a {how} session opened silently")
    if len(got) != whole:
        raise Lost(f"{whole} whole samples on disk, {len(got)} read")
    got.append({"k": "new"})
    if len(Session.open(d / "s")) != whole + 1:
        raise Lost("an append lost a sample")
    got.close()


def case_trials(rng, ctx):
    path = Path(tempfile.mkdtemp(dir=ctx["tmp"])) / "trials.jsonl"
    for k in range(int(rng.integers(2, 6))):
        append_line(path, json.dumps({"trial": k}))
    data = path.read_bytes()
    cut = data[: int(rng.integers(1, len(data)))]
    path.write_bytes(cut)
    rows, _ = read_json_lines(path)
    if path.read_bytes() != cut:
        raise Lost("reading modified trials.jsonl")
    if len(rows) != cut.count(b"\n"):
        raise Lost("a whole trial record was not read")


def case_yaml(rng, ctx):
    d = Path(tempfile.mkdtemp(dir=ctx["tmp"]))
    T = _random_T(rng)
    p = save_pose_yaml(d / "p.yaml", T, "tool0", "camera", method="x")
    raw = p.read_bytes()
    p.write_bytes(raw[: int(rng.integers(0, len(raw)))] if rng.random() < 0.7 else raw.replace(b"x:", b"!!python/x:"))
    got = load_pose_yaml(p)
    if not np.allclose(got.T, T, atol=1e-6):
        raise Wrong("a damaged pose YAML loaded as another pose")


def case_pcd(rng, ctx):
    d = Path(tempfile.mkdtemp(dir=ctx["tmp"]))
    xyz = rng.normal(size=(100, 3)).astype(np.float32)
    p = d / "c.pcd"
    write_pcd(
        p, PCDCloud({"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}, 100, 1), str(rng.choice(["ascii", "binary"]))
    )
    raw = p.read_bytes()
    p.write_bytes(raw[: int(rng.integers(0, len(raw)))])
    c = read_pcd(p)
    if not np.allclose(c.xyz(), xyz):
        raise Wrong("a truncated PCD read as another cloud")


def case_stereo(rng, ctx):
    h, w = int(rng.integers(1, 80)), int(rng.integers(1, 120))
    L = (rng.random((h, w)) * 255).astype(np.uint8)
    roi = None if rng.random() < 0.3 else [float(v) for v in rng.integers(-20, 100, 4)]
    if roi is not None and rng.random() < 0.2:
        roi[int(rng.integers(4))] = float("nan")
    res = compute_disparity(L, np.roll(L, -2, axis=1), MatcherOptions(block_size=int(rng.choice([5, 9, 15]))), roi=roi)
    if res.disparity.shape != (h, w):
        raise Wrong(f"disparity of shape {res.disparity.shape} for a {w}x{h} frame")


def case_camera_info(rng, ctx):
    d = Path(tempfile.mkdtemp(dir=ctx["tmp"]))
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    p = save_camera_info(d / "c.yaml", CameraIntrinsics(K, 640, 480), "wrist")
    raw = p.read_bytes()
    how = rng.choice(["truncate", "nan", "zero", "width", "dist"])
    if how == "truncate":
        raw = raw[: int(rng.integers(0, len(raw)))]
    elif how == "nan":
        raw = raw.replace(b"600.0", b".nan", 1)
    elif how == "zero":
        raw = raw.replace(b"600.0", b"0.0", 1)
    elif how == "width":
        raw = raw.replace(b"image_width: 640", b"image_width: -640")
    else:
        raw = raw.replace(b"data: [0.0, 0.0, 0.0, 0.0, 0.0]", b"data: [0.0, 0.0, 0.0]")
    p.write_bytes(raw)
    intr = load_camera_info(p)
    if not (np.allclose(intr.K, K) and intr.width == 640):
        raise Wrong(f"a damaged camera_info ({how}) loaded as {intr}")


def case_two_recorders(rng, ctx):
    """A second process records into the session the first records (``--resume`` started twice)."""
    d = Path(tempfile.mkdtemp(dir=ctx["tmp"])) / "s"
    first = Session.create(d, "handeye")
    first.append({"k": 0})
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the second recorder
        os.close(r)
        code = 0
        try:
            second = Session.open(d, "handeye", record=True)
            second.append({"k": "second"})
            code = 3  # it recorded: the lock did not hold
        except ValueError:
            code = 0
        os.write(w, bytes([code]))
        os._exit(0)
    os.close(w)
    code = os.read(r, 1)[0]
    os.close(r)
    os.waitpid(pid, 0)
    first.append({"k": 1})
    first.close()
    got = [x["k"] for x in Session.open(d).samples]
    if code or got != [0, 1]:
        raise Lost(f"two recorders at once: samples {got}")
    raise ValueError("refused")  # the second recorder's outcome: a clear error


def case_kill_atomic(rng, ctx):
    """kill -9 while a process writes a file atomically: the target holds a whole version, the temp goes."""
    d = Path(tempfile.mkdtemp(dir=ctx["tmp"]))
    target = d / "f.bin"
    atomic_write_bytes(target, b"0" * 8 * 20000)
    pid = os.fork()
    if pid == 0:
        k = 1
        while True:
            atomic_write_bytes(target, (f"{k:08d}" * 20000).encode())
            k += 1
    time.sleep(float(rng.uniform(0.0, 0.05)))
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    body = target.read_bytes()
    if body != body[:8] * 20000:
        raise Lost("the target holds a partial version")
    atomic_write_bytes(d / "next.txt", b"x")
    if [q.name for q in d.iterdir() if q.name.endswith(".tmp")]:
        raise Lost("a dead writer's temp file was left")


SCRIPT_CASES = [
    ("calibrate_handeye.py", ["--trials", "-3"]),
    ("calibrate_handeye.py", ["--method", "bogus"]),
    ("calibrate_handeye.py", ["--solve-only", "no-such-session"]),
    ("calibrate_handeye.py", ["--poses", "0"]),
    ("calibrate_eye_to_hand.py", ["--method", "bogus"]),
    ("eval_detection.py", ["x", "--frames", "-2"]),
    ("eval_pose.py", ["--max-frames", "-2"]),
    ("replay_trials.py", ["--replay", "no-such-recording"]),
    ("replay_trials.py", ["-n", "1", "--standoff-m", "-1", "--out", "t"]),
    ("approach_grasp.py", ["--standoff-m", "-1"]),
    ("calibrate_camera.py", ["--views", "0", "--out", "cam"]),
    ("register_stereo.py", ["--solve-only", "no-such-session"]),
]


def run_scripts(tmp: str) -> tuple[Counter[str], list[str]]:
    """Each script with an impossible argument: exit 2, no traceback, nothing left behind."""
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    tally: Counter[str] = Counter()
    notes = []
    for script, args in SCRIPT_CASES:
        cwd = Path(tempfile.mkdtemp(dir=tmp))
        r = subprocess.run([sys.executable, str(root / "scripts" / script), *args], capture_output=True, text=True,
                           cwd=cwd, env=env, timeout=300, stdin=subprocess.DEVNULL)  # fmt: skip
        left = [q.name for q in cwd.iterdir()]
        if "Traceback" in r.stderr:
            tally["traceback"] += 1
            notes.append(f"  scripts {script} {' '.join(args)}: traceback {r.stderr.strip().splitlines()[-1][:120]}")
        elif r.returncode != 2 or left:
            tally["silent wrong"] += 1
            notes.append(f"  scripts {script} {' '.join(args)}: exit {r.returncode}, left {left}")
        else:
            tally["clear error"] += 1
    return tally, notes


AREAS: dict[str, Callable] = {
    "frame helpers": case_frames,
    "intrinsics": case_intrinsics,
    "viewpoint": case_viewpoint,
    "delta theta": case_delta_theta,
    "cylinder fit": case_cylinder,
    "hand-eye": case_handeye,
    "registration": case_registration,
    "kinematics": case_kinematics,
    "detect": case_detect,
    "DetectOptions": case_detect_options,
    "stereo matching": case_stereo,
    "camera_info YAML": case_camera_info,
    "sessions": case_session,
    "two recorders": case_two_recorders,
    "kill during atomic write": case_kill_atomic,
    "trial records": case_trials,
    "pose YAML": case_yaml,
    "PCD": case_pcd,
}


def _run(fn: Callable, rng: np.random.Generator, ctx: dict) -> tuple[str, str]:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fn(rng, ctx)
    except Wrong as e:
        return "silent wrong", str(e)
    except Lost as e:
        return "data lost", str(e)
    except ValueError as e:
        return ("clear error", "") if str(e).strip() else ("traceback", "ValueError without a message")
    except Exception as e:  # noqa: BLE001 - the tally counts them
        return "traceback", f"{type(e).__name__}: {e}"
    return "honest result", ""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", type=int, default=40, help="cases per area (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the cases (default: %(default)s)")
    p.add_argument("--areas", default=None, help="comma-separated subset of: " + ", ".join(AREAS))
    p.add_argument("--no-scripts", action="store_true", help="skip the script cases (a subprocess each, ~2 s)")
    args = p.parse_args(argv)
    if args.cases < 1:
        p.error(f"--cases {args.cases}: need at least 1")
    areas = list(AREAS) if args.areas is None else [a.strip() for a in args.areas.split(",")]
    unknown = [a for a in areas if a not in AREAS]
    if unknown:
        p.error(f"unknown area(s) {unknown}; choose from {list(AREAS)}")
    ctx = {
        "handeye": synthetic_eye_in_hand(10, np.random.default_rng(3)),
        "T_base_stereo": make_T(Rotation.from_rotvec([0.1, -2.0, 0.3]).as_matrix(), [1.0, 0.2, 0.8]),
        "arm": ArmModel.ur5(),
    }
    rows, examples = [], []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        ctx["tmp"] = tmp
        for k, area in enumerate(areas):
            tally: Counter[str] = Counter()
            for i in range(args.cases):
                outcome, why = _run(AREAS[area], np.random.default_rng([args.seed, k, i]), ctx)
                tally[outcome] += 1
                if outcome not in ("clear error", "honest result") and len(examples) < 20:
                    examples.append(f"  {area} case {i}: {outcome}: {why[:150]}")
            rows.append((area, tally))
            print(f"{area}: {sum(tally.values())} cases", file=sys.stderr)
        if not args.no_scripts and args.areas is None:
            tally, notes = run_scripts(tmp)
            rows.append(("scripts (exit 2, one line)", tally))
            examples += notes
    head = "| area | cases | " + " | ".join(OUTCOMES) + " |"
    print(head)
    print("|" + " --- |" * (len(OUTCOMES) + 2))
    total: Counter[str] = Counter()
    for area, tally in rows:
        total.update(tally)
        print(f"| {area} | {sum(tally.values())} | " + " | ".join(str(tally[o]) for o in OUTCOMES) + " |")
    print(f"| **all** | {sum(total.values())} | " + " | ".join(str(total[o]) for o in OUTCOMES) + " |")
    print(f"\n{time.perf_counter() - t0:.1f} s")
    if examples:
        print("\nnot clean:\n" + "\n".join(examples))
    bad = total["traceback"] + total["silent wrong"] + total["data lost"]
    print(f"target 0 tracebacks / 0 silent wrong / 0 lost: {'met' if bad == 0 else 'MISSED'}")
    return 0 if bad == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
