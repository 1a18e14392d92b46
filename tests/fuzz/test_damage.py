"""Damaged files: sessions, trial records, YAML and PCD truncated at random bytes, a garbage line inserted, a line
duplicated, two writers at once, a kill during an atomic write. Asserted: no sample lost, no silent partial solve
(a damaged file raises ``ValueError`` naming file and line), no input modified by a read."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from approach.trials._replay import read_trial_records
from calib.session import Session
from detect.pcd import PCDCloud, read_pcd, write_pcd
from robots.frames import make_T
from robots.io import append_line, atomic_write_bytes, load_pose_yaml, load_yaml, save_pose_yaml

ROOT = Path(__file__).resolve().parents[2]


def _digest(d: Path) -> dict[str, str]:
    return {
        str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.rglob("*")) if p.is_file()
    }


def _session(d: Path, n: int = 6) -> Session:
    s = Session.create(d, "handeye", {"water": "air", "poses": n})
    for k in range(n):
        s.append({"T_base_flange": np.eye(4), "k": k}, {"camera": np.full((4, 5, 3), k, np.uint8)})
    s.close()
    return s


@pytest.mark.parametrize("seed", range(6))
def test_session_truncated_at_a_random_byte_loses_only_the_torn_sample(tmp_path, seed):
    d = tmp_path / "s"
    _session(d)
    path = d / "samples.jsonl"
    data = path.read_bytes()
    cut = int(np.random.default_rng(seed).integers(1, len(data)))
    path.write_bytes(data[:cut])
    whole = data[:cut].count(b"\n")
    before = _digest(d)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        s = Session.open(d, "handeye")
    assert [x["k"] for x in s.samples] == list(range(whole))
    assert (len(w) == 1) == (not data[:cut].endswith(b"\n"))  # a torn tail is reported
    assert _digest(d) == before, "reading modified the session"
    assert s.append({"k": "new"}) == whole  # the writer cuts the torn tail, nothing else
    again = Session.open(d)
    assert [x["k"] for x in again.samples] == [*range(whole), "new"]
    s.close()


@pytest.mark.parametrize("damage", ["garbage", "duplicate", "blank", "not-an-object"])
def test_session_damaged_inside_refuses_naming_file_and_line(tmp_path, damage):
    d = tmp_path / "s"
    _session(d)
    path = d / "samples.jsonl"
    lines = path.read_bytes().splitlines(keepends=True)
    extra = {"garbage": b"#@!garbage\n", "duplicate": lines[2], "blank": b"\n", "not-an-object": b"[1, 2]\n"}[damage]
    path.write_bytes(b"".join([*lines[:3], extra, *lines[3:]]))
    before = _digest(d)
    with pytest.raises(ValueError, match="samples.jsonl") as e:
        Session.open(d, "handeye")
    assert ("line 4" in str(e.value)) or ("index 2 appears twice" in str(e.value))
    assert _digest(d) == before, "a refused read modified the session"


def test_a_second_recorder_is_refused_while_the_first_records(tmp_path):
    d = tmp_path / "s"
    _session(d, 2)
    # The other recorder, as Session does it: an exclusive flock on DIR/session.lock (a bare child starts fast).
    code = (
        "import fcntl, os, sys; fd = os.open(sys.argv[1] + '/session.lock', os.O_RDWR | os.O_CREAT); "
        "fcntl.flock(fd, fcntl.LOCK_EX); print('locked', flush=True); sys.stdin.readline()"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-c", code, str(d)], stdout=subprocess.PIPE, stdin=subprocess.PIPE, env=env)
    try:
        assert p.stdout.readline().strip() == b"locked"
        with pytest.raises(ValueError, match="another process"):
            Session.open(d, "handeye", record=True)
        reader = Session.open(d, "handeye")  # reading stays possible
        with pytest.raises(ValueError, match="another process"):
            reader.append({"k": 9})
    finally:
        p.communicate(b"\n", timeout=30)
    s = Session.open(d, "handeye", record=True)  # the first recorder ended: the lock is free
    assert s.append({"k": 2}) == 2
    s.close()


def test_resume_settings_refuse_contradicting_flags(tmp_path):
    s = _session(tmp_path / "s", 3)
    defaults = {"water": "air", "poses": 20}
    assert s.resume_settings({"water": "air", "poses": 20}, defaults, may_change=("poses",)) == {
        "water": "air",
        "poses": 3,
    }
    with pytest.raises(ValueError, match="--water coastal"):
        s.resume_settings({"water": "coastal", "poses": 20}, defaults)
    assert s.resume_settings({"water": "air", "poses": 8}, defaults, may_change=("poses",))["poses"] == 8


@pytest.mark.parametrize("seed", range(3))
def test_trial_records_torn_garbage_and_duplicate(tmp_path, seed):
    path = tmp_path / "trials.jsonl"
    for k in range(5):
        append_line(path, json.dumps({"trial": k, "views": []}))
    data = path.read_bytes()
    cut = int(np.random.default_rng(seed).integers(len(data) // 2, len(data) - 1))
    path.write_bytes(data[:cut])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rows = read_trial_records(path)
    assert [r["trial"] for r in rows] == list(range(data[:cut].count(b"\n")))
    assert path.read_bytes() == data[:cut], "reading modified trials.jsonl"
    append_line(path, json.dumps({"trial": 99, "views": []}))  # a writer cuts the torn tail first
    assert [r["trial"] for r in read_trial_records(path)][-1] == 99
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join([lines[0], b"oops\n", *lines[1:]]))
    with pytest.raises(ValueError, match="line 2"):
        read_trial_records(path)
    path.write_bytes(b"".join([lines[0], lines[0], *lines[1:]]))
    with pytest.raises(ValueError, match="trial 0 is recorded twice"):
        read_trial_records(path)


def test_pose_yaml_truncated_or_tagged_raises_naming_the_file(tmp_path):
    T = make_T(np.eye(3), [0.1, 0.2, 0.3])
    path = save_pose_yaml(tmp_path / "he.yaml", T, "tool0", "camera", method="refined")
    data = path.read_bytes()
    rng = np.random.default_rng(0)
    for cut in sorted(set(rng.integers(0, len(data), 25).tolist())):
        p = tmp_path / f"cut{cut}.yaml"
        p.write_bytes(data[:cut])
        try:
            got = load_pose_yaml(p)
        except ValueError as e:
            assert p.name in str(e)
            continue
        np.testing.assert_allclose(got.T, T, atol=1e-12)  # only a cut in the trailing extras can load, and right
    bad = tmp_path / "tag.yaml"
    bad.write_text("a: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(ValueError, match="tag.yaml"):
        load_yaml(bad)
    bad.write_text("a: [1, 2\nb: }\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_yaml(bad)


@pytest.mark.parametrize("data", ["binary", "ascii"])
def test_pcd_truncated_at_random_bytes_raises_or_reads_whole(tmp_path, data):
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(200, 3)).astype(np.float32)
    cloud = PCDCloud({"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}, 200, 1)
    path = tmp_path / "c.pcd"
    write_pcd(path, cloud, data)
    raw = path.read_bytes()
    for cut in sorted(set(rng.integers(0, len(raw) - 1, 20).tolist())):
        p = tmp_path / "cut.pcd"
        p.write_bytes(raw[:cut])
        with pytest.raises(ValueError, match="cut.pcd"):
            read_pcd(p)
    p.write_bytes(raw.replace(b"WIDTH 200", b"WIDTH -200"))
    with pytest.raises(ValueError, match="WIDTH"):
        read_pcd(p)


def test_kill_during_atomic_writes_loses_no_version_and_temps_are_cleaned(tmp_path):
    code = (
        "import sys; from robots.io import atomic_write_bytes\n"
        "for k in range(100000): atomic_write_bytes(sys.argv[1], (f'{k:08d}' * 25000).encode())\n"
    )
    target = tmp_path / "f.bin"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-c", code, str(target)], env=env)
    deadline = time.monotonic() + 30
    while not target.exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    body = target.read_bytes()
    assert body == body[:8] * 25000, "the target holds a partial version"  # one whole version, never a mix
    # A stale temp of the dead writer (a kill mid-write leaves one) goes at the next write into the folder.
    stale = tmp_path / f".f.bin.{p.pid}.0123abcd.tmp"
    stale.write_bytes(b"partial")
    atomic_write_bytes(tmp_path / "other.txt", b"x")
    assert not stale.exists()
    assert not [q for q in tmp_path.iterdir() if q.name.endswith(".tmp")]


def test_a_sample_missing_a_field_is_named_not_a_traceback(tmp_path):
    """A line that is valid JSON but lacks what the solver needs (edited by hand, written by an old version)."""
    from calib.board import board_to_dict, parse_board
    from calib.session import handeye_inputs_from_session, solve_registration_session
    from robots.camera import CameraIntrinsics
    from robots.io import intrinsics_to_dict

    intr = CameraIntrinsics(np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]]), 640, 480)
    meta = {"board": board_to_dict(parse_board("9x6", 0.03)), "intrinsics": intrinsics_to_dict(intr)}
    s = Session.create(tmp_path / "he", "handeye", meta)
    s.append({"detected": True, "T_base_flange": np.eye(4), "T_cam_board": np.eye(4), "corners": [[1, 2]], "ids": [0]})
    s.append({"detected": True, "T_base_flange": np.eye(4), "corners": [[1, 2]], "ids": [0]})  # no T_cam_board
    with pytest.raises(ValueError, match=r"sample 1 is damaged \(no field 'T_cam_board'\)"):
        handeye_inputs_from_session(s)
    r = Session.create(tmp_path / "reg", "registration", {"T_flange_cam": np.eye(4)})
    r.append({"detected": True, "T_base_flange": np.eye(4), "T_cam_board": np.eye(4), "T_stereo_board": [1, 2]})
    with pytest.raises(ValueError, match="sample 0 is damaged"):
        solve_registration_session(r)
