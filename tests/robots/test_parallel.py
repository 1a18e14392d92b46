"""The batch engine (robots.parallel): the same results in item order on 1 and 2 workers and on a local Ray
cluster, a failing item named in the error, a dead worker reported instead of a hang, no workers left behind.

The item functions live in ``parallel_items.py`` beside this file: spawned workers import it to run them.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from functools import partial
from pathlib import Path

import numpy as np
import parallel_items
import pytest
from parallel_items import dies_at_2, fails_at, fails_at_3, seeded, start_cost

from detect.evaluation.detection import evaluate_dataset, load_dataset
from robots.parallel import BatchItemError, BatchOptions, _task_size, batch_map, shutdown_pools
from robots.sim.dataset import write_dataset

ROOT = Path(__file__).resolve().parents[2]


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _alive(pid: int) -> bool:
    """A process that exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


WORKERS = BatchOptions(workers=2, start_here=False)  # every item on a worker, none in this process


def test_results_in_item_order_same_as_in_process():
    items = list(range(8))
    here = list(batch_map(seeded, items, BatchOptions(workers=1)))
    two = list(batch_map(seeded, items, WORKERS))
    assert [r[0] for r in two] == items  # item order, though the later items finished first
    for a, b in zip(here, two, strict=True):
        assert a[1].tobytes() == b[1].tobytes()  # the item's own seed: bit-identical
    assert {r[2] for r in here} == {os.getpid()}
    assert os.getpid() not in {r[2] for r in two} and len({r[2] for r in two}) == 2


def test_failing_item_is_named_after_the_results_before_it(monkeypatch):
    got = []
    with pytest.raises(ValueError, match=r"bad item 3") as e:  # the item's own exception, as from a loop
        for r in batch_map(fails_at_3, range(8), WORKERS, label=lambda _k, i: f"frame {i}"):
            got.append(r)
    assert got == [0, 1, 2]
    assert "frame 3 failed on a worker" in e.value.__notes__[0] and "fails_at_3" in e.value.__notes__[0]
    got = []
    with pytest.raises(ValueError, match=r"bad item 150") as e:  # fast items: several to a worker task
        for r in batch_map(partial(fails_at, bad=150), range(400), WORKERS, label=lambda _k, i: f"frame {i}"):
            got.append(r)
    assert got == list(range(150)) and "frame 150 failed on a worker" in e.value.__notes__[0]
    thread_errors = []
    monkeypatch.setattr(threading, "excepthook", lambda a: thread_errors.append(repr(a.exc_value)))
    for _ in range(8):  # the feeder thread raced the pool's shutdown in ~1 of 6 maps (InvalidStateError logged)
        with pytest.raises(BatchItemError, match="item 0 failed: .* must pickle"):
            list(batch_map(parallel_items.closure(), range(3), WORKERS))
    assert thread_errors == []  # the unpicklable task failed in this thread, nothing in the pool's threads
    with pytest.raises(ValueError, match="bad item 3") as e:  # the same error in this process
        list(batch_map(fails_at_3, range(5), BatchOptions(workers=1), label=lambda _k, i: f"frame {i}"))
    assert e.value.__notes__ == ["frame 3 failed"]


def test_short_items_travel_several_to_a_task():
    # s, items: 1 until a task has come back; as many as 50 ms hold at the mean item time; at most 16; an eighth
    # of each worker's remaining items near the end; 0 s: one item per task.
    assert _task_size(0.05, 0.0, 0, 1000, 2) == 1
    assert _task_size(0.05, 0.20, 10, 1000, 2) == 2  # 20 ms items
    assert _task_size(0.05, 0.01, 10, 1000, 2) == 16  # 1 ms items: capped
    assert _task_size(0.05, 0.01, 10, 40, 2) == 2  # the tail: 40 // 16
    assert _task_size(0.0, 0.01, 10, 1000, 2) == 1
    assert _task_size(0.05, 1.0, 10, 1000, 2) == 1  # 100 ms items: one at a time


def test_dead_worker_fails_its_item_without_hanging():
    t0 = time.perf_counter()
    got = []
    with pytest.raises(BatchItemError, match="a worker process died") as e:
        got.extend(batch_map(dies_at_2, range(6), BatchOptions(workers=2, in_flight=1, start_here=False)))
    assert set(got) <= {0, 1} and "item 2" in str(e.value)  # the culprit is among the items named in flight
    assert time.perf_counter() - t0 < 30  # seconds: a hang would sit here forever


_SCRIPT = textwrap.dedent(
    """
    import signal, sys, time
    # Ctrl-C as a terminal delivers it: the test runner's process may have left SIGINT ignored or blocked, and a
    # child inherits both across exec (say which, for a failure's message).
    print("SIGINT at start:", signal.getsignal(signal.SIGINT), "blocked:", signal.SIGINT in signal.pthread_sigmask(
        signal.SIG_BLOCK, []), file=sys.stderr, flush=True)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from robots.parallel import BatchOptions, batch_map
    from parallel_items import pid_then_sleep
    for pid in batch_map(pid_then_sleep, range(40), BatchOptions(workers=2, in_flight=1, start_here=False)):
        print(pid, flush=True)
    """
)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_run_leaves_no_workers(sig, tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(Path(__file__).parent)]),
           "SEAGRASP_TEST_BARRIER": str(tmp_path)}  # fmt: skip
    p = subprocess.Popen([sys.executable, "-c", _SCRIPT], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    pids = [int(p.stdout.readline()), int(p.stdout.readline())]  # both workers are running an item of 30 s now
    assert pids[0] != pids[1]  # the barrier: one item in each worker
    pids.append(int(Path(f"/proc/{pids[0]}/stat").read_text().rsplit(")", 1)[1].split()[1]))  # the fork server
    assert pids[2] != p.pid and all(_alive(pid) for pid in pids)
    p.send_signal(sig)
    try:
        p.wait(timeout=20)
    except subprocess.TimeoutExpired:  # say what was still running and what the script said, then clean up
        alive = [pid for pid in pids if _alive(pid)]
        p.kill()
        err = p.communicate(timeout=10)[1].decode(errors="replace")[-3000:]
        for pid in alive:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        pytest.fail(f"the script did not end within 20 s of {sig.name}; alive (workers, fork server): {alive}; "
                    f"its stderr:\n{err}")
    deadline = time.monotonic() + 10  # s: the orphaned workers notice their parent is gone, then the server
    while any(_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(pid) for pid in pids)


def test_workers_import_what_this_process_imports(tmp_path):
    """The fork server starts as ``python -c`` in this process's working directory: another copy of a module
    there (another checkout) must not be what the workers run."""
    copy = "def module_file(_i):\n    return 'the copy in the working directory'\n"
    (tmp_path / "parallel_items.py").write_text(copy)
    script = textwrap.dedent(
        """
        import sys
        sys.path.remove("")  # this process imports from PYTHONPATH only, not from the folder it runs in
        from robots.parallel import BatchOptions, batch_map
        from parallel_items import module_file
        print(sorted(set(batch_map(module_file, range(4), BatchOptions(workers=2, start_here=False)))))
        """
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(Path(__file__).parent)])}
    out = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == repr([str(Path(__file__).parent / "parallel_items.py")])


@pytest.fixture(scope="module")
def dataset_here(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """A small table2 dataset written in this process, and its file digests."""
    root = tmp_path_factory.mktemp("here")
    write_dataset(root, "table2", frames=2, seed=4, progress=False, batch=BatchOptions(workers=1))
    return root, _digest(root)


def test_dataset_and_evaluation_same_on_two_workers(dataset_here, tmp_path):
    root, digests = dataset_here
    write_dataset(tmp_path, "table2", frames=2, seed=4, progress=False, batch=WORKERS)
    assert len(digests) == 1 + 1 + 2 * 2  # dataset.json, frames.jsonl, an image and a mask a frame
    assert _digest(tmp_path) == digests
    records = load_dataset(root) * 2  # four frames, two per worker
    here = evaluate_dataset(records, table1=False, progress=False)
    two = evaluate_dataset(records, table1=False, progress=False, batch=WORKERS)
    assert two.table2_csv == here.table2_csv and two.table3_csv == here.table3_csv
    for key in ("iou", "distance", "score"):  # bit-identical per frame (nan where nothing was detected)
        np.testing.assert_array_equal([getattr(f, key) for f in two.frames], [getattr(f, key) for f in here.frames])


@pytest.mark.slow
def test_ray_local_cluster_same_bytes(dataset_here, tmp_path):
    _, digests = dataset_here
    ray = pytest.importorskip("ray", reason="Ray not installed (pip install 'seagrasp[ray]')")
    ray.cloudpickle.register_pickle_by_value(parallel_items)  # Ray's workers do not see this test folder
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        opt = BatchOptions(ray_address="auto")
        write_dataset(tmp_path, "table2", frames=2, seed=4, progress=False, batch=opt)
        assert _digest(tmp_path) == digests
        with pytest.raises(ValueError, match="bad item 3") as e:
            list(batch_map(fails_at_3, range(6), opt, label=lambda _k, i: f"frame {i}"))
        assert "frame 3 failed on a worker" in e.value.__notes__[0]
    finally:
        ray.shutdown()
        ray.cloudpickle.unregister_pickle_by_value(parallel_items)


def test_short_map_runs_here_while_the_workers_start():
    shutdown_pools()  # a new pool of spawned workers: they take longer to start than these two items (0.3 s)
    got = list(batch_map(seeded, range(2), BatchOptions(workers=2, start_method="spawn")))
    assert [r[0] for r in got] == [0, 1] and {r[2] for r in got} == {os.getpid()}


def test_forked_workers_start_without_importing_again():
    # A worker's CPU time at its first item is its start-up: a spawned one has imported numpy, OpenCV and the
    # engine itself (0.3-0.5 s here), one forked from the fork server has them already (a few ms).
    first: dict[str, list[float]] = {}
    for method in ("forkserver", "spawn"):
        shutdown_pools()
        seen: dict[int, float] = {}
        opt = BatchOptions(workers=2, start_here=False, start_method=method)
        for pid, cpu_s in batch_map(start_cost, range(8), opt):
            seen.setdefault(pid, cpu_s)
        first[method] = sorted(seen.values())
    assert first["forkserver"] and first["spawn"]  # the workers that took an item (one may take them all)
    assert max(first["forkserver"]) < 0.05 < 0.15 < min(first["spawn"]), first


def test_script_flags_refuse_zero_workers(tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import make_dataset
    finally:
        sys.path.pop(0)
    assert make_dataset.main(["table2", "--out", str(tmp_path / "d"), "--workers", "0"]) == 2
    assert "--workers 0" in capsys.readouterr().err


def test_default_worker_count_follows_seagrasp_workers(monkeypatch):
    monkeypatch.setenv("SEAGRASP_WORKERS", "3")
    assert BatchOptions().n_workers == 3 and BatchOptions(workers=2).n_workers == 2
    monkeypatch.delenv("SEAGRASP_WORKERS")
    assert BatchOptions().n_workers == len(os.sched_getaffinity(0))
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv("SEAGRASP_WORKERS", bad)
        with pytest.raises(ValueError, match="SEAGRASP_WORKERS"):
            _ = BatchOptions().n_workers
