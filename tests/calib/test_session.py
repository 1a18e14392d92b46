"""calib.session and robots.io: append-as-taken, crash recovery (torn last line), resume, the recording lock, atomic
writes (mode, stale temp files), pose YAML round trip. File damage at large: tests/fuzz/test_damage.py."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from calib.session import Session, as_array
from robots.frames import T_from_translation_rotvec, pose_error
from robots.io import atomic_write_bytes, load_pose_yaml, load_yaml, save_pose_yaml


def test_append_and_reopen(tmp_path):
    s = Session.create(tmp_path / "s", "handeye", {"board": {"type": "checkerboard"}})
    img = np.zeros((8, 10, 3), np.uint8)
    img[2, 3] = (1, 2, 3)
    T = np.eye(4)
    for k in range(3):
        assert s.append({"T_base_flange": T, "k": k, "x": np.float64(0.5)}, {"camera": img}) == k
    again = Session.open(tmp_path / "s", "handeye")
    assert len(again) == 3 and again.meta["board"]["type"] == "checkerboard"
    np.testing.assert_array_equal(again.image(again.samples[2], "camera"), img)  # PNG is lossless
    np.testing.assert_allclose(as_array(again.samples[1]["T_base_flange"], (4, 4)), T)


def test_torn_last_line_is_dropped_and_cut(tmp_path):
    """A crash while writing a sample leaves a partial line: reading ignores it (with a warning) and leaves it on
    disk, the next append cuts it and starts on a clean line."""
    s = Session.create(tmp_path / "s", "handeye")
    s.append({"k": 0})
    s.append({"k": 1})
    s.close()
    with open(tmp_path / "s" / "samples.jsonl", "a") as f:
        f.write('{"k": 2, "T_base_flange": [[1, 0')  # the process died here
    torn = (tmp_path / "s" / "samples.jsonl").read_bytes()
    with pytest.warns(RuntimeWarning, match="line 3 is incomplete"):
        again = Session.open(tmp_path / "s")
    assert [x["k"] for x in again.samples] == [0, 1]
    assert (tmp_path / "s" / "samples.jsonl").read_bytes() == torn  # a reader never writes
    again.append({"k": 2})
    lines = (tmp_path / "s" / "samples.jsonl").read_text().splitlines()
    assert len(lines) == 3 and all(line.endswith("}") for line in lines)
    assert [x["k"] for x in Session.open(tmp_path / "s").samples] == [0, 1, 2]


def test_refuses_to_overwrite_and_wrong_kind(tmp_path):
    Session.create(tmp_path / "s", "handeye").append({"k": 0})
    with pytest.raises(ValueError, match="--resume"):
        Session.create(tmp_path / "s", "handeye")
    with pytest.raises(ValueError, match="registration"):
        Session.open(tmp_path / "s", "registration")
    with pytest.raises(ValueError, match="not a recording session"):
        Session.open(tmp_path / "nothing")


def test_pose_yaml_roundtrip(tmp_path):
    T = T_from_translation_rotvec([0.01, -0.02, 0.05], [0.1, -0.2, 0.3])
    p = save_pose_yaml(tmp_path / "he.yaml", T, "tool0", "camera", method="refined", residuals_deg=[0.1, 0.2])
    text = p.read_text()
    assert "x y z w" in text  # the file says the quaternion order
    doc = yaml.safe_load(text)
    assert doc["parent_frame"] == "tool0" and doc["child_frame"] == "camera" and "date" in doc
    back = load_pose_yaml(p)
    e_t, e_r = pose_error(back.T, T)
    assert e_t < 1e-12 and e_r < 1e-9
    assert back["method"] == "refined"
    (tmp_path / "bad.yaml").write_text("translation: {x: 1}\n")
    with pytest.raises(ValueError, match="pose YAML"):
        load_pose_yaml(tmp_path / "bad.yaml")


def test_sessions_of_the_previous_version_read_with_todays_key_names(tmp_path):
    """Samples and metadata written with ``T_base_tool`` / ``T_cam_target`` / ``T_tool_cam`` read as
    ``T_base_flange`` / ``T_cam_board`` / ``T_flange_cam``, and a hand-eye session solves from them."""
    import json

    from calib.board import Checkerboard, board_to_dict
    from calib.session import handeye_inputs_from_session, solve_registration_session
    from calib.synthetic import synthetic_eye_in_hand
    from robots.io import intrinsics_to_dict

    d = synthetic_eye_in_hand(6, np.random.default_rng(3))
    meta = {
        "kind": "handeye",
        "board": board_to_dict(Checkerboard(9, 6, 0.03)),
        "intrinsics": intrinsics_to_dict(d.intrinsics),
    }
    (tmp_path / "images").mkdir()
    (tmp_path / "session.json").write_text(json.dumps(meta))
    lines = [
        {
            "index": k,
            "detected": True,
            "T_base_tool": d.T_base_flange[k].tolist(),
            "T_cam_target": d.T_cam_board[k].tolist(),
            "corners": d.corners[k].tolist(),
            "ids": list(range(54)),
        }
        for k in range(6)
    ]
    (tmp_path / "samples.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    s = Session.open(tmp_path, "handeye")
    assert all("T_base_flange" in x and "T_base_tool" not in x for x in s.samples)
    data = handeye_inputs_from_session(s)
    np.testing.assert_array_equal(data["T_base_flange"], d.T_base_flange)  # exact: JSON floats round-trip
    np.testing.assert_array_equal(data["T_cam_board"], d.T_cam_board)

    # a registration session: T_tool_cam in the metadata
    reg = tmp_path / "reg"
    (reg / "images").mkdir(parents=True)
    (reg / "session.json").write_text(json.dumps({"kind": "registration", "T_tool_cam": np.eye(4).tolist()}))
    rec = {
        "index": 0,
        "detected": True,
        "T_base_tool": np.eye(4).tolist(),
        "T_cam_target": np.eye(4).tolist(),
        "T_stereo_board": np.eye(4).tolist(),
    }
    (reg / "samples.jsonl").write_text(json.dumps(rec) + "\n")
    res = solve_registration_session(Session.open(reg, "registration"))
    np.testing.assert_allclose(res.T_base_stereo, np.eye(4), atol=1e-12)


def test_atomic_write_never_touches_the_umask_and_gives_the_umask_mode(tmp_path, monkeypatch):
    """The file is created 0666 less the process umask by os.open: the umask itself is never set (another
    thread's file created meanwhile would be world-writable)."""
    import os

    mask = os.umask(0o022)
    os.umask(mask)
    monkeypatch.setattr(os, "umask", lambda *a: pytest.fail("atomic_write_bytes changed the umask"))
    p = atomic_write_bytes(tmp_path / "a" / "f.yaml", b"x: 1\n")
    assert p.stat().st_mode & 0o777 == 0o666 & ~mask
    assert [q.name for q in p.parent.iterdir()] == ["f.yaml"]


def test_session_lock_is_shared_in_one_process_and_freed_on_close(tmp_path):
    """A process that reopens its own session to continue it is not locked out by itself; the lock file holds
    the recorder's pid."""
    import os

    s = Session.create(tmp_path / "s", "handeye")
    s.append({"k": 0})
    again = Session.open(tmp_path / "s", record=True)
    assert again.append({"k": 1}) == 1
    assert (tmp_path / "s" / "session.lock").read_text().strip() == str(os.getpid())
    s.close()
    again.close()
    assert [x["k"] for x in Session.open(tmp_path / "s").samples] == [0, 1]


def test_load_yaml_names_the_file_for_invalid_yaml_and_tags(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("a: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(ValueError, match="bad.yaml"):
        load_yaml(p)
    p.write_text("a: [1\n")
    with pytest.raises(ValueError, match=r"bad.yaml: not valid YAML at line \d+"):
        load_pose_yaml(p)
    with pytest.raises(ValueError, match="cannot read"):
        load_yaml(tmp_path / "missing.yaml")
