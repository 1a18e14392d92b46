"""Real cameras: fresh time-stamped frames from ``OpenCVCamera`` (a recording and a simulated live device), the size
and format checks, the side-by-side split, and opening a camera from a ``--camera`` spec.

Frames encode their index as 8 black/white blocks (robust to MJPG compression), so a test reads which frame it got.
"""

from __future__ import annotations

import collections
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from robots.camera import (
    Camera,
    CameraError,
    CameraIntrinsics,
    Frame,
    OpenCVCamera,
    SideBySideStereoCamera,
    StereoCamera,
    StereoPair,
    close_camera,
    nominal_intrinsics,
    open_camera,
    open_stereo_camera,
)

W, H, N_FRAMES, FPS = 160, 120, 40, 30.0
BLOCK = 20  # px per bit block


def _frame_image(i: int, w: int = W, h: int = H) -> np.ndarray:
    img = np.full((h, w, 3), 128, np.uint8)
    for b in range(8):
        img[:BLOCK, b * BLOCK : (b + 1) * BLOCK] = 255 if (i >> b) & 1 else 0
    return img


def _index(image: np.ndarray) -> int:
    bits = [image[BLOCK // 2, b * BLOCK + BLOCK // 2].mean() > 128 for b in range(8)]
    return sum(int(v) << b for b, v in enumerate(bits))


def _write_video(path: Path, n: int = N_FRAMES, w: int = W, h: int = H) -> Path:
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (w, h))
    assert vw.isOpened()
    for i in range(n):
        vw.write(_frame_image(i, w, h))
    vw.release()
    return path


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write_video(tmp_path_factory.mktemp("cam") / "frames.avi")


# ------------------------------------------------------------------------------------------------ a recording


def test_a_recording_gives_its_frames_in_order_each_read_after_the_request(video: Path) -> None:
    with OpenCVCamera(str(video)) as cam:
        assert isinstance(cam, Camera)
        assert not cam.live
        assert cam.intrinsics.size == (W, H)  # nominal intrinsics of the delivered size
        stamps, indices = [], []
        for _ in range(10):
            t_req = time.monotonic()
            f = cam.grab()
            assert t_req <= f.timestamp <= time.monotonic()  # captured (decoded) after the request
            assert f.image.shape == (H, W, 3) and f.image.dtype == np.uint8
            stamps.append(f.timestamp)
            indices.append(_index(f.image))
    assert indices == list(range(10))  # the first grab is frame 0, read at the grab (not at open)
    assert np.all(np.diff(stamps) > 0)


def test_grab_after_a_future_time_waits_for_it(video: Path) -> None:
    with OpenCVCamera(str(video)) as cam:
        after = time.monotonic() + 0.05
        assert cam.grab(after=after).timestamp >= after


def test_the_end_of_a_recording_is_a_camera_error(tmp_path: Path) -> None:
    with OpenCVCamera(str(_write_video(tmp_path / "short.avi", n=2))) as cam:
        cam.grab()
        cam.grab()
        with pytest.raises(CameraError, match="end of the recording"):
            cam.grab()


def test_a_size_the_device_does_not_deliver_is_refused_naming_both(video: Path) -> None:
    with pytest.raises(CameraError, match="asked for 320x120 .* delivers 160x120"):
        OpenCVCamera(str(video), width=320)
    with pytest.raises(CameraError, match="asked for 160x240 .* delivers 160x120"):
        OpenCVCamera(str(video), height=240)
    OpenCVCamera(str(video), width=W, height=H).close()  # what it delivers is accepted


def test_a_format_the_device_does_not_deliver_is_refused_naming_both(video: Path) -> None:
    with pytest.raises(CameraError, match="'YUYV' but it delivers 'MJPG'"):
        OpenCVCamera(str(video), fourcc="YUYV")
    OpenCVCamera(str(video), fourcc="MJPG").close()
    with pytest.raises(ValueError, match="four characters"):
        OpenCVCamera(str(video), fourcc="MJPEG")


def test_intrinsics_of_another_resolution_are_refused(video: Path) -> None:
    with pytest.raises(CameraError, match="delivers 160x120 .* intrinsics are for 640x480"):
        OpenCVCamera(str(video), nominal_intrinsics(640, 480))


def test_a_missing_device_is_a_camera_error() -> None:
    with pytest.raises(CameraError, match="cannot open camera"):
        OpenCVCamera(str(Path("/nonexistent/video.avi")))


# ------------------------------------------------------------------------------------------------ a live device


class FakeLiveCapture:
    """A ``cv2.VideoCapture`` stand-in for a live device: frame k is exposed at ~``t0 + k / fps`` whether or not
    anyone reads, delivered ``delivery_s`` later into a driver buffer of ``buffers`` frames (full: the new frame is
    dropped, as V4L2 with no free buffer); ``read()`` returns the oldest buffered frame, blocking until one comes.
    ``exposed[k]`` is frame k's exposure time on ``time.monotonic()``'s clock."""

    def __init__(self, fps: float = 50.0, delivery_s: float = 0.01, buffers: int = 4, stop_after: int | None = None):
        self.fps, self.delivery_s = fps, delivery_s
        self.exposed: dict[int, float] = {}
        self._buf: collections.deque[int] = collections.deque()
        self._buffers = buffers
        self._cond = threading.Condition()
        self._open = True
        self._stop_after = stop_after
        self.paused = threading.Event()  # set: no more frames
        self._thread = threading.Thread(target=self._produce, daemon=True)
        self._thread.start()

    def _produce(self) -> None:
        t0 = time.monotonic()
        k = 0
        while self._open and (self._stop_after is None or k < self._stop_after) and not self.paused.is_set():
            time.sleep(max(t0 + k / self.fps + self.delivery_s - time.monotonic(), 0.0))
            with self._cond:
                self.exposed[k] = (
                    time.monotonic() - self.delivery_s
                )  # exactly delivery_s, even when this thread is late
                if len(self._buf) < self._buffers:
                    self._buf.append(k)
                self._cond.notify_all()
            k += 1

    def isOpened(self) -> bool:  # noqa: N802 (cv2's name)
        return self._open

    def read(self) -> tuple[bool, np.ndarray | None]:
        with self._cond:
            if not self._cond.wait_for(lambda: self._buf or not self._open, 1.0) or not self._buf:
                return False, None
            k = self._buf.popleft()
        return True, _frame_image(k)

    def get(self, prop: int) -> float:
        return {
            cv2.CAP_PROP_FRAME_COUNT: -1.0,
            cv2.CAP_PROP_FRAME_WIDTH: W,
            cv2.CAP_PROP_FRAME_HEIGHT: H,
            cv2.CAP_PROP_FOURCC: cv2.VideoWriter_fourcc(*"YUYV"),
        }.get(prop, 0.0)

    def set(self, prop: int, value: float) -> bool:
        return False

    def release(self) -> None:
        with self._cond:
            self._open = False
            self._cond.notify_all()


def test_the_fake_device_shows_the_problem_a_read_after_a_pause_is_from_before_it() -> None:
    fake = FakeLiveCapture()
    time.sleep(0.3)  # the buffer fills with frames exposed before the request
    t_req = time.monotonic()
    _, image = fake.read()
    assert fake.exposed[_index(image)] < t_req - 0.1
    fake.release()


def test_a_live_grab_returns_a_frame_exposed_after_the_request() -> None:
    fake = FakeLiveCapture(delivery_s=0.01)
    # latency_s covers the device's 10 ms exposure-to-delivery delay and 50 ms of reader-thread lateness on a loaded box
    with OpenCVCamera(fake, latency_s=0.06) as cam:
        assert cam.live and cam.intrinsics.size == (W, H)
        last_index, last_stamp = -1, -np.inf
        for pause in (0.0, 0.3, 0.05, 0.0, 0.2):
            time.sleep(pause)
            t_req = time.monotonic()
            f = cam.grab()
            k = _index(f.image)
            assert fake.exposed[k] >= t_req  # the fix: never a buffered or in-flight picture
            assert f.timestamp >= t_req
            assert k > last_index and f.timestamp > last_stamp
            last_index, last_stamp = k, f.timestamp
    assert not cam._thread.is_alive()


def test_grab_after_a_past_time_may_return_a_frame_already_read() -> None:
    fake = FakeLiveCapture()
    with OpenCVCamera(fake, latency_s=0.06, timeout_s=0.5) as cam:
        t_stop = time.monotonic()  # e.g. the moment the arm stopped
        time.sleep(0.3)  # ~15 frames arrive meanwhile
        fake.paused.set()  # and then no more: only a frame already read can answer
        time.sleep(0.05)
        f = cam.grab(after=t_stop)
        assert f.timestamp >= t_stop and fake.exposed[_index(f.image)] >= t_stop


def test_a_device_that_stops_delivering_is_a_camera_error() -> None:
    fake = FakeLiveCapture(stop_after=5)
    with OpenCVCamera(fake, latency_s=0.02, timeout_s=0.5) as cam:
        time.sleep(0.2)
        t0 = time.monotonic()
        with pytest.raises(CameraError, match="stopped delivering|no picture captured after the request"):
            cam.grab()
        assert time.monotonic() - t0 < 1.6  # the fake's 1 s read timeout, or timeout_s


def test_live_format_checks_use_what_the_device_reports() -> None:
    with pytest.raises(CameraError, match="'MJPG' but it delivers 'YUYV'"):
        OpenCVCamera(FakeLiveCapture(), fourcc="MJPG")
    with pytest.raises(CameraError, match="asked for 640x480 .* delivers 160x120"):
        OpenCVCamera(FakeLiveCapture(), width=640, height=480)


# ------------------------------------------------------------------------------------------------ stereo


class HalvesCamera:
    """A Camera whose pictures are 2W x H: left half all 10, right half all 200."""

    def __init__(self) -> None:
        self.intrinsics = nominal_intrinsics(2 * W, H)
        self.closed = 0

    def grab(self) -> Frame:
        img = np.empty((H, 2 * W, 3), np.uint8)
        img[:, :W], img[:, W:] = 10, 200
        return Frame(img, time.monotonic())

    def close(self) -> None:
        self.closed += 1


def test_side_by_side_splits_one_picture_into_halves_with_one_timestamp() -> None:
    left, right = nominal_intrinsics(W, H), nominal_intrinsics(W, H)
    cam = HalvesCamera()
    sbs = SideBySideStereoCamera(cam, left, right)
    assert isinstance(sbs, StereoCamera)
    pair = sbs.grab()
    assert pair.left.image.shape == pair.right.image.shape == (H, W, 3)
    assert np.all(pair.left.image == 10) and np.all(pair.right.image == 200)
    assert pair.left.image.flags.c_contiguous and pair.right.image.flags.c_contiguous
    assert pair.left.timestamp == pair.right.timestamp == pair.timestamp
    sbs.close()
    assert cam.closed == 1


def test_side_by_side_refuses_halves_that_do_not_tile_the_picture() -> None:
    with pytest.raises(CameraError, match="delivers 320x120 .* 200x120 and 160x120"):
        SideBySideStereoCamera(HalvesCamera(), nominal_intrinsics(200, H), nominal_intrinsics(W, H))


def test_a_side_by_side_recording_opens_as_a_stereo_camera(tmp_path: Path) -> None:
    path = _write_video(tmp_path / "sbs.avi", n=3, w=2 * W)
    cam = open_stereo_camera(str(path), nominal_intrinsics(W, H), nominal_intrinsics(W, H))
    pair = cam.grab()
    assert _index(pair.left.image) == 0 and pair.right.image.shape == (H, W, 3)
    close_camera(cam)
    with pytest.raises(CameraError, match="both halves' intrinsics"):
        open_stereo_camera(str(path), nominal_intrinsics(W, H))


def test_a_pair_of_cameras_grabs_left_then_right() -> None:
    a, b = HalvesCamera(), HalvesCamera()
    pair = StereoPair(a, b)
    assert isinstance(pair, StereoCamera)
    f = pair.grab()
    assert f.timestamp == f.left.timestamp <= f.right.timestamp
    pair.close()
    assert a.closed == b.closed == 1


# ------------------------------------------------------------------------------------------------ specs

LAB_MODULE = """
import time
import numpy as np
from robots.camera import Frame, nominal_intrinsics

class LabCamera:
    def __init__(self, intrinsics=None, width=64, gain=1.0):
        self.intrinsics = intrinsics or nominal_intrinsics(width, 48)
        self.gain = gain

    def grab(self):
        return Frame(np.zeros((48, self.intrinsics.width, 3), np.uint8), time.monotonic())

class NoGrab:
    def __init__(self, intrinsics=None):
        self.intrinsics = intrinsics

class MonoAnyKeywords(LabCamera):
    def __init__(self, **kwargs):
        super().__init__()

class Picky:
    def __init__(self):
        pass
"""


@pytest.fixture
def lab_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    (tmp_path / "lab_cameras_for_test.py").write_text(LAB_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    return "lab_cameras_for_test"


def test_a_path_spec_opens_an_opencv_camera(video: Path) -> None:
    cam = open_camera(str(video), width=W, fourcc="MJPG")
    assert isinstance(cam, OpenCVCamera) and _index(cam.grab().image) == 0
    close_camera(cam)


def test_an_index_spec_opens_that_device() -> None:
    with pytest.raises(CameraError, match="cannot open camera 57"):  # no /dev/video57 on a test machine
        open_camera("57")


def test_an_unknown_file_and_sim_are_refused_with_what_to_do() -> None:
    with pytest.raises(CameraError, match="no such file, and not a device index"):
        open_camera("no_such_video.avi")
    with pytest.raises(CameraError, match="robots.sim.driven_camera:DrivenSimCamera"):
        open_camera("sim")


def test_a_class_spec_constructs_the_labs_camera_with_keywords(lab_module: str) -> None:
    K = CameraIntrinsics(np.array([[50.0, 0, 40], [0, 50.0, 24], [0, 0, 1]]), 80, 48)
    cam = open_camera(f"{lab_module}:LabCamera", K, width=80, gain=2.0)
    assert cam.intrinsics is K and cam.gain == 2.0  # type: ignore[attr-defined]
    assert cam.grab().image.shape == (48, 80, 3)
    close_camera(cam)  # no close(): nothing happens


def test_a_bad_class_spec_says_what_is_wrong(lab_module: str) -> None:
    with pytest.raises(CameraError, match="NoGrab is not a robots.camera.Camera: it lacks grab"):
        open_camera(f"{lab_module}:NoGrab")
    with pytest.raises(CameraError, match="must accept these keyword arguments"):
        open_camera(f"{lab_module}:Picky")
    with pytest.raises(CameraError, match="has no class 'Nope'"):
        open_camera(f"{lab_module}:Nope")
    with pytest.raises(CameraError, match="cannot import module 'no_such_lab_module'"):
        open_camera("no_such_lab_module:Camera")
    with pytest.raises(CameraError, match="StereoCamera: it lacks left_intrinsics, right_intrinsics"):
        open_stereo_camera(f"{lab_module}:MonoAnyKeywords")


@pytest.mark.parametrize(
    ("K", "size", "dist", "match"),
    [
        (np.zeros((3, 3)), (640, 480), np.zeros(5), "K"),
        (np.diag([np.nan, 500.0, 1.0]), (640, 480), np.zeros(5), "K"),
        (np.diag([500.0, 500.0, 1.0]), (-640, 480), np.zeros(5), "width"),
        (np.diag([500.0, 500.0, 1.0]), (640, 0), np.zeros(5), "height"),
        (np.diag([500.0, 500.0, 1.0]), (640, 480), np.zeros(3), "dist"),
        (np.diag([500.0, 500.0, 1.0]), (640, 480), [0, 0, 0, np.nan], "dist"),
    ],
)
def test_intrinsics_refuse_zero_nan_k_bad_size_and_distortion(K, size, dist, match) -> None:
    """Issue 17: a camera_info with a zero or NaN K, a negative width or three distortion values was accepted."""
    with pytest.raises(ValueError, match=match):
        CameraIntrinsics(K, *size, np.asarray(dist, dtype=np.float64))
