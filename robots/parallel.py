"""One batch engine: a pure per-item function mapped over items on every core, or on a Ray cluster, in item order.

Evaluation, dataset generation and trial replay are independent per frame or trial. :func:`batch_map` runs
``fn(item)`` for every item and yields the results **in item order**, as they become available in that order,
so the caller writes each one with the project's atomic writers and appenders (:mod:`robots.io`) exactly as a
loop would. Where the work runs is :class:`BatchOptions`:

- ``workers=1``: in this process, a plain loop (no pickling, no start-up).
- ``workers=N``: ``N`` worker processes, none of which inherits this process's threads, locks or open cameras
  (``fn`` and the items must pickle, so ``fn`` is a module-level function or a ``functools.partial`` of one).
  ``None`` is the machine's cores (the CPU affinity of this process), or ``SEAGRASP_WORKERS`` when it is set
  (a shared machine, a test run). By default (``start_method="forkserver"``, on Linux and macOS) one fresh
  interpreter imports numpy, OpenCV and ``fn``'s modules once (1-3 s of CPU for the detectors and the
  simulated cell) and the workers are forked from it, ready in milliseconds; with ``"spawn"`` every worker is
  a fresh interpreter doing those imports itself, the start-up cost times ``N``. The workers start on the first
  map and serve the next maps of this process until it ends or :func:`shutdown_pools`; until the first of them
  is ready, this process runs the items itself, so a short map is never slower than a loop by much.
- ``ray_address``: one Ray task per item on a cluster (``pip install seagrasp[ray]``): an address such as
  ``"ray://head:10001"`` or ``"head:6379"``; ``"auto"`` joins the cluster running on this machine
  (``ray start --head``) or, when there is none, starts one in this process with ``workers`` CPUs. Every node
  needs seagrasp installed (the same version), as the tasks import ``fn``'s module there.

**Same results**: an item's result depends only on the item (each item carries its own seed, e.g.
``np.random.default_rng([seed, index, code])``), never on which process ran it or what ran before, so the
output files are byte-identical whatever the backend. The engine makes thread use part of that contract:
**library threads are pinned** to ``threads_per_worker`` (default 1) in every worker and, for ``workers=1``,
in this process for the duration of the map: OpenCV through ``cv2.setNumThreads``, BLAS/OpenMP through
``threadpoolctl`` when it is installed and through ``OMP_NUM_THREADS``/``OPENBLAS_NUM_THREADS``/
``MKL_NUM_THREADS`` set in the environment the worker interpreters start with (before they import numpy). Two
workers then use two cores, not four: the OpenBLAS and OpenCV pools only burn CPU on our per-frame sizes.

**Errors**: an exception in ``fn`` reaches the caller as that same exception (type, message), with a note
naming the item (and, from a worker, the worker's traceback), when the stream reaches that item: code that
catches ``ValueError`` around a loop catches it around the map. Results before it have been yielded and
later items are cancelled. :class:`BatchItemError` names the item when there is no exception to pass on: an
exception or result that does not pickle, a Ray task that failed, or a worker process that died (killed,
out of memory): the stream fails instead of hanging, naming the first unfinished item and every item in
flight (one of them took the worker down). Closing the stream early (``break``, an exception in the caller,
Ctrl-C) terminates the workers and waits for them. On Linux a worker also ends when the process that started
it is killed outright (SIGTERM, SIGKILL): each worker watches this process through a ``pidfd`` (Linux 5.3+).
On older kernels a worker has only ``prctl(PR_SET_PDEATHSIG)`` on the process that forked it, which covers
``"spawn"`` (it fires when the *thread* that started the worker ends, so call :func:`batch_map` from a thread
that outlives the stream) but not the fork server, which outlives a killed script while its workers do: use
``start_method="spawn"`` there. No orphaned or zombie processes are left.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import importlib
import multiprocessing
import os
import pickle
import select
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, TypeVar

import cv2
from tqdm import tqdm

try:  # optional: limits BLAS/OpenMP pools already loaded in a process
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover - depends on the environment
    threadpool_limits = None

__all__ = [
    "BatchItemError",
    "BatchOptions",
    "add_batch_arguments",
    "batch_map",
    "batch_options",
    "default_workers",
    "library_threads",
    "shutdown_pools",
]

T = TypeVar("T")
R = TypeVar("R")

_PR_SET_PDEATHSIG = 1  # <sys/prctl.h>
_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


WORKERS_ENV = "SEAGRASP_WORKERS"


def default_workers() -> int:
    """The worker count of ``workers=None``: ``SEAGRASP_WORKERS`` when it is set (an int >= 1: a shared machine,
    a test run whose test workers hold the cores already), else the machine's cores available to this process
    (its CPU affinity where the OS has one). ``ValueError`` when the variable is not an int >= 1."""
    env = os.environ.get(WORKERS_ENV, "").strip()
    if env:
        if not env.isdigit() or int(env) < 1:
            raise ValueError(f"{WORKERS_ENV}={env!r}: set it to a worker count >= 1, or unset it for every core")
        return int(env)
    return _cores()


def _cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


_START_METHODS = tuple(m for m in ("forkserver", "spawn") if m in multiprocessing.get_all_start_methods())


@dataclass(frozen=True)
class BatchOptions:
    """Where and how :func:`batch_map` runs.

    workers : processes (count); ``None``: :func:`default_workers`; ``1``: in this process. With Ray, the CPUs
        of a local cluster started here (``None``: all of them).
    ray_address : a Ray cluster address, ``"auto"`` (module doc), or ``None`` for local processes.
    threads_per_worker : library threads (OpenCV, BLAS) per worker (count); 1 because our per-item work
        is a 640x480 frame or a small cloud, where a second thread costs more than it gains.
    in_flight : worker tasks submitted ahead of the one the stream waits for, per worker (count): bounds memory
        while keeping every worker busy when item times vary.
    task_s : s of CPU work a worker task aims at. A task costs this process and the worker ~0.7 ms of CPU
        (pickling, queues, thread wake-ups: 3-4 % of a 20 ms frame, on a core the workers need), so items
        shorter than ``task_s`` travel several to a task (as many as the workers' measured CPU per item fits,
        at most 16, fewer near the end so that no worker waits for another's last task); longer items, and
        the first tasks of a map, one at a time. 0: one item per task. Ray: one task per item always.
    start_here : while no worker has started yet (seconds for a new pool), run the items in this process;
        False waits for the workers (items that may crash their process, tests of the workers themselves).
    start_method : how workers start (module doc): ``"forkserver"`` (imports once, workers forked from that
        interpreter) or ``"spawn"`` (imports in every worker; the only one on Windows, where it is the default).
    progress : a progress bar on stderr; ``None``: when stderr is a terminal.
    desc : the progress bar's label.
    """

    workers: int | None = None
    ray_address: str | None = None
    threads_per_worker: int = 1
    in_flight: int = 4
    task_s: float = 0.25
    start_here: bool = True
    start_method: str = _START_METHODS[0]
    progress: bool | None = None
    desc: str = "items"

    def __post_init__(self) -> None:
        if self.workers is not None and (not isinstance(self.workers, int) or self.workers < 1):
            raise ValueError(f"workers must be None (all cores) or an int >= 1, got {self.workers!r}")
        if self.threads_per_worker < 1:
            raise ValueError(f"threads_per_worker must be >= 1, got {self.threads_per_worker}")
        if self.in_flight < 1:
            raise ValueError(f"in_flight must be >= 1, got {self.in_flight}")
        if not self.task_s >= 0:
            raise ValueError(f"task_s must be >= 0 s, got {self.task_s}")
        if self.start_method not in _START_METHODS:
            raise ValueError(f"start_method must be one of {_START_METHODS}, got {self.start_method!r}")
        if self.ray_address is not None and not str(self.ray_address).strip():
            raise ValueError("ray_address must be an address, 'auto', or None")

    @property
    def n_workers(self) -> int:
        """The resolved process count (``workers`` or the machine's cores)."""
        return default_workers() if self.workers is None else self.workers

    @property
    def backend(self) -> str:
        """``"inline"``, ``"processes"`` or ``"ray"``: where the items run."""
        if self.ray_address is not None:
            return "ray"
        return "inline" if self.n_workers == 1 else "processes"


class BatchItemError(RuntimeError):
    """An item of a batch failed with no exception of its own to pass on (module doc): ``index`` (position in
    the items), ``label`` (what the caller calls it) and the worker's ``remote_traceback`` (text, may be empty)."""

    def __init__(self, index: int, label: str, message: str, remote_traceback: str = "") -> None:
        self.index = index
        self.label = label
        self.remote_traceback = remote_traceback
        text = f"{label} failed: {message}"
        if remote_traceback:
            text += "\n--- worker traceback ---\n" + remote_traceback.rstrip()
        super().__init__(text)

    def __reduce__(self) -> tuple[Any, ...]:  # picklable across processes
        return (_rebuild_item_error, (self.index, self.label, str(self), self.remote_traceback))


def _rebuild_item_error(index: int, label: str, text: str, tb: str) -> BatchItemError:
    e = BatchItemError.__new__(BatchItemError)
    RuntimeError.__init__(e, text)
    e.index, e.label, e.remote_traceback = index, label, tb
    return e


# --------------------------------------------------------------------------------------------- thread pinning

_pinned_threads: int | None = None  # per process: what the worker initializer (or a Ray task) last set


def _pin_threads(n: int) -> None:
    """Pin this process's library thread pools to ``n`` threads (OpenCV, and BLAS/OpenMP via threadpoolctl)."""
    global _pinned_threads
    if _pinned_threads == n:
        return
    cv2.setNumThreads(n)
    if threadpool_limits is not None:
        threadpool_limits(limits=n)
    _pinned_threads = n


@contextlib.contextmanager
def library_threads(n: int) -> Iterator[None]:
    """``n`` library threads (OpenCV, and BLAS/OpenMP when threadpoolctl is installed) in this process while the
    block runs, the previous settings after it: for work outside :func:`batch_map` whose threads only burn CPU
    (per-frame OpenCV calls on 640x480 images, small least-squares problems)."""
    old_cv = cv2.getNumThreads()
    limiter = threadpool_limits(limits=n) if threadpool_limits is not None else contextlib.nullcontext()
    cv2.setNumThreads(n)
    try:
        with limiter:
            yield
    finally:
        cv2.setNumThreads(old_cv)


@contextlib.contextmanager
def _thread_env(n: int) -> Iterator[None]:
    """The BLAS/OpenMP thread variables set to ``n`` (unless the user set them) while worker interpreters start,
    so that they read them before importing numpy."""
    saved = {k: os.environ.get(k) for k in _THREAD_ENV}
    for k in _THREAD_ENV:
        os.environ.setdefault(k, str(n))
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _exit_when_gone(pidfd: int) -> None:
    select.select([pidfd], [], [])  # readable once that process has ended
    os._exit(1)


def _die_with_parent(parent_pid: int) -> None:
    """End this worker when the process that runs the map (``parent_pid``) dies, however it dies (SIGTERM,
    SIGKILL, a crash: no ``finally`` of ours runs then), so that no worker outlives its run. A forkserver's
    workers are children of the fork server, which lives on while they do, so the map's process is watched
    itself: a daemon thread waits on its pidfd. Without pidfds, Linux's parent-death signal (on the process
    that forked this one)."""
    if hasattr(os, "pidfd_open"):
        try:
            fd = os.pidfd_open(parent_pid)
        except ProcessLookupError:  # it died before this worker got here
            os._exit(1)
        except OSError:  # pragma: no cover - a kernel before 5.3
            pass
        else:
            threading.Thread(target=_exit_when_gone, args=(fd,), daemon=True, name="parent-watch").start()
            return
    if not sys.platform.startswith("linux"):  # pragma: no cover - elsewhere the workers end after their item
        return
    ppid = os.getppid()
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - no prctl
        return
    if os.getppid() != ppid:  # the parent died before prctl took effect
        os._exit(1)


def _init_worker(threads: int, parent_pid: int, safe_path: str | None = None) -> None:
    _die_with_parent(parent_pid)
    _pin_threads(threads)
    # The fork server's PYTHONSAFEPATH (_server_path) is not the item's: an interpreter it starts gets the parent's.
    if safe_path is None:
        os.environ.pop("PYTHONSAFEPATH", None)
    else:
        os.environ["PYTHONSAFEPATH"] = safe_path


# ------------------------------------------------------------------------------------------------ the workers

_OK, _ERR = 0, 1


def _call(fn: Callable[[Any], Any], item: Any, threads: int) -> tuple[int, Any]:
    """Run ``fn(item)`` in a worker; an exception comes back with its traceback text, as the exception itself
    when it pickles and as text when it does not."""
    _pin_threads(threads)
    try:
        return _OK, fn(item)
    except Exception as e:  # noqa: BLE001 - re-raised in the caller as the item's error
        tb = traceback.format_exc()
        try:
            pickle.dumps(e)
        except Exception:  # noqa: BLE001 - an exception that does not pickle travels as text
            return _ERR, (None, f"{type(e).__name__}: {e}", tb)
        return _ERR, (e, f"{type(e).__name__}: {e}", tb)


def _call_chunk(fn: Callable[[Any], Any], items: list[Any], threads: int) -> tuple[list[tuple[int, Any]], float]:
    """:func:`_call` for each of a task's items in turn, up to and including the first that fails, and the
    task's CPU time in s (the caller sizes the next tasks by it: CPU, not wall, so that a loaded machine, which
    stretches the wall time but not the per-task cost, does not shrink the tasks)."""
    t0 = time.process_time()
    outs = []
    for item in items:
        outs.append(_call(fn, item, threads))
        if outs[-1][0] == _ERR:
            break
    return outs, time.process_time() - t0


def _call_pickled(payload: bytes, threads: int) -> tuple[list[tuple[int, Any]], float]:
    """:func:`_call_chunk` of a task pickled by the map's process (``pickle.dumps((fn, items))``)."""
    fn, items = pickle.loads(payload)
    return _call_chunk(fn, items, threads)


def _unwrap(index: int, label: str, out: tuple[int, Any]) -> Any:
    status, value = out
    if status == _ERR:
        exc, message, tb = value
        if exc is None:
            raise BatchItemError(index, label, message, tb)
        exc.add_note(f"{label} failed on a worker; its traceback there:\n{tb.rstrip()}")
        raise exc
    return value


def _here(fn: Callable[[T], R], item: T, index: int, label: str) -> R:
    """``fn(item)`` in this process; an exception is the item's own, with a note naming the item."""
    try:
        return fn(item)
    except Exception as e:
        e.add_note(f"{label} failed")
        raise


def _inline(fn: Callable[[T], R], items: Sequence[T], labels: Callable[[int, T], str], threads: int) -> Iterator[R]:
    with library_threads(threads):
        for i, item in enumerate(items):
            yield _here(fn, item, i, labels(i, item))


def _terminate(ex: ProcessPoolExecutor) -> None:
    """Stop an executor's worker processes now and reap them (no zombies), whatever they are doing."""
    procs = list((getattr(ex, "_processes", None) or {}).values())  # no public handle before Python 3.14
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5)
        if p.is_alive():  # pragma: no cover - SIGTERM ignored
            p.kill()
            p.join()


_PoolKey = tuple[int, int, str]  # (workers, threads, start method)
_pools: dict[_PoolKey, ProcessPoolExecutor] = {}  # a running pool of this process for each key
_warmed: dict[_PoolKey, set[str]] = {}  # the modules each pool's workers have imported


def _warm(modules: tuple[str, ...]) -> int:
    """A worker's first task of a map: import the modules of the map's function (a no-op once imported)."""
    for m in modules:
        importlib.import_module(m)
    return os.getpid()


def _modules_of(fn: Callable[..., Any]) -> tuple[str, ...]:
    while isinstance(fn, functools.partial):
        fn = fn.func
    mod = getattr(fn, "__module__", None)
    return (mod,) if mod and mod != "__main__" else ()


@contextlib.contextmanager
def _server_path(method: str) -> Iterator[None]:
    """``PYTHONPATH`` set to this process's ``sys.path`` while a fork server may start: Python 3.11's fork server
    neither takes the parent's ``sys.path`` nor imports ``__main__``, so a function's module found through a
    path added at run time (a script's folder, a test folder) would not be preloaded, and each forked worker
    would import it (and what it imports) itself, as a spawned one does. ``PYTHONSAFEPATH`` keeps the server
    from putting its working directory first (it starts as ``python -c``): a folder there with another copy of
    a package (another checkout) would otherwise give the workers other code than this process runs. The
    parent's own working-directory entry (``""``) is passed as the folder it names."""
    if method != "forkserver":
        yield
        return
    saved = {k: os.environ.get(k) for k in ("PYTHONPATH", "PYTHONSAFEPATH")}
    os.environ["PYTHONPATH"] = os.pathsep.join(p or os.getcwd() for p in sys.path)
    os.environ["PYTHONSAFEPATH"] = "1"
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _context(method: str, modules: tuple[str, ...]) -> multiprocessing.context.BaseContext:
    """The start method's context; for the fork server, the modules it imports before forking any worker (used
    when it starts: on the first pool of this process, or again after it died)."""
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload([__name__, *_main_module(), *modules])
    return ctx


def _main_module() -> tuple[str, ...]:
    """The running script as a module name the fork server can import (its folder is on ``sys.path``), or the
    module of ``python -m``: each worker runs ``__main__`` again (as ``spawn`` does, guarded by ``if __name__ ==
    "__main__"``), and with its imports preloaded that costs milliseconds."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    if spec is not None and spec.name:
        return (spec.name,)
    path = getattr(main, "__file__", None)
    if path and path.endswith(".py") and os.path.dirname(os.path.abspath(path)) in map(os.path.abspath, sys.path):
        return (os.path.basename(path)[:-3],)
    return ()


def _pool(n: int, threads: int, method: str, modules: tuple[str, ...]) -> tuple[ProcessPoolExecutor, list[Future]]:
    """The pool of ``n`` workers with ``threads`` library threads started by ``method``, started on first use and
    kept for the next maps of this process, and the warm-up tasks importing ``modules`` (one per worker; one
    done: a worker is ready)."""
    key = (n, threads, method)
    ex = _pools.get(key)
    if ex is not None and not getattr(ex, "_broken", False) and not getattr(ex, "_shutdown_thread", False):
        if set(modules) <= _warmed.setdefault(key, set()):
            done: Future = Future()
            done.set_result(0)
            return ex, [done]
        return ex, [ex.submit(_warm, modules) for _ in range(n)]
    safe_path = os.environ.get("PYTHONSAFEPATH")  # this process's, before _server_path sets the server's
    with _thread_env(threads), _server_path(method):  # the workers (and a fork server) start in these submissions
        ex = ProcessPoolExecutor(
            n, mp_context=_context(method, modules), initializer=_init_worker,
            initargs=(threads, os.getpid(), safe_path),
        )  # fmt: skip
        ready = [ex.submit(_warm, modules) for _ in range(n)]
    _pools[key] = ex
    _warmed[key] = set()
    return ex, ready


def _drop_pool(ex: ProcessPoolExecutor) -> None:
    """Terminate a pool (an item failed, the stream was closed early) and forget it."""
    for k, v in list(_pools.items()):
        if v is ex:
            del _pools[k]
            _warmed.pop(k, None)
    _terminate(ex)


def shutdown_pools() -> None:
    """Stop this process's idle worker pools (they also end with the process)."""
    while _pools:
        key, ex = _pools.popitem()
        _warmed.pop(key, None)
        ex.shutdown(wait=True)


def _task_size(target_s: float, spent_s: float, spent_items: int, remaining: int, workers: int) -> int:
    """Items for the next worker task: as many as ``target_s`` holds at the mean CPU per item so far, at most 16
    and at most an eighth of what each worker has left; 1 before any task has come back."""
    if target_s <= 0 or spent_items == 0 or spent_s <= 0:
        return 1
    fits = int(target_s * spent_items / spent_s)
    return max(1, min(fits, 16, remaining // (8 * workers)))


def _processes(
    fn: Callable[[T], R], items: Sequence[T], labels: Callable[[int, T], str], opt: BatchOptions
) -> Iterator[R]:
    n = opt.n_workers
    window = n * opt.in_flight
    key = (n, opt.threads_per_worker, opt.start_method)
    ex, ready = _pool(*key, _modules_of(fn))
    pending: deque[tuple[int, int, Future]] = deque()  # (first item, item count, task)
    spent_s, spent_items = 0.0, 0  # the workers' CPU time on the tasks done so far, and their items
    nxt = 0
    done = False
    try:
        # Until a worker has started and imported fn's modules (seconds), this process runs the items itself.
        with library_threads(opt.threads_per_worker):
            while opt.start_here and nxt < len(items) and not any(f.done() for f in ready):
                yield _here(fn, items[nxt], nxt, labels(nxt, items[nxt]))
                nxt += 1
        unpicklable = False  # a task that did not pickle is the last one submitted
        while pending or (nxt < len(items) and not unpicklable):
            while nxt < len(items) and len(pending) < window and not unpicklable:
                size = _task_size(opt.task_s, spent_s, spent_items, len(items) - nxt, n)
                # Pickled here, not in the executor's feeder thread: a function or item that does not pickle fails
                # its own task in this thread, in item order. The feeder would fail it from its thread, racing the
                # pool's shutdown after that failure (an InvalidStateError logged there for the next task).
                try:
                    task = ex.submit(_call_pickled, pickle.dumps((fn, list(items[nxt : nxt + size]))),
                                     opt.threads_per_worker)  # fmt: skip
                except Exception as e:  # noqa: BLE001 - whatever pickling raised is the task's error
                    task, unpicklable = Future(), True
                    task.set_exception(e)
                pending.append((nxt, size, task))
                nxt += size
            i, size, fut = pending.popleft()
            try:
                outs, task_s = fut.result()
            except BrokenProcessPool as e:  # which of the items in flight killed it is not known
                held = ", ".join(labels(k, items[k]) for j, m, _ in [(i, size, fut), *pending] for k in range(j, j + m))
                msg = f"a worker process died (killed, out of memory, a crash in native code) while {held} were running"
                raise BatchItemError(i, labels(i, items[i]), msg) from e
            except Exception as e:  # the function, the items or the results did not pickle
                last = "" if size == 1 else f"; its task held it and the next {size - 1} items"
                msg = f"{type(e).__name__}: {e} (for workers, fn, its items and results must pickle{last})"
                raise BatchItemError(i, labels(i, items[i]), msg) from e
            _warmed.setdefault(key, set()).update(_modules_of(fn))
            spent_s, spent_items = spent_s + task_s, spent_items + len(outs)
            for k, out in enumerate(outs, start=i):
                yield _unwrap(k, labels(k, items[k]), out)
        done = True
    finally:
        # An item failed, the caller stopped reading, Ctrl-C, or the map ended before any worker was ready (the
        # interpreter would wait at exit for the workers' imports): nothing keeps running.
        if not done or (opt.start_here and not any(f.done() for f in ready)):
            _drop_pool(ex)


def _ray_init(address: str, workers: int | None) -> Any:
    try:
        import ray  # optional dependency: pip install seagrasp[ray]
    except ImportError as e:
        raise ValueError("ray_address needs Ray: pip install 'seagrasp[ray]' (or pip install ray)") from e
    if not ray.is_initialized():
        if address == "auto":
            try:
                ray.init(address="auto", log_to_driver=False)
            except ConnectionError:  # no cluster on this machine: start one here
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    return ray


def _ray(fn: Callable[[T], R], items: Sequence[T], labels: Callable[[int, T], str], opt: BatchOptions) -> Iterator[R]:
    assert opt.ray_address is not None
    ray = _ray_init(opt.ray_address, opt.workers)
    task = ray.remote(num_cpus=1, max_retries=0)(_call)
    fn_ref = ray.put(fn)  # shipped once, not once per item
    window = max(1, int(ray.cluster_resources().get("CPU", 1))) * opt.in_flight
    pending: deque[tuple[int, Any]] = deque()
    nxt = 0
    done = False
    try:
        while pending or nxt < len(items):
            while nxt < len(items) and len(pending) < window:
                pending.append((nxt, task.remote(fn_ref, items[nxt], opt.threads_per_worker)))
                nxt += 1
            i, ref = pending.popleft()
            try:
                out = ray.get(ref)
            except ray.exceptions.RayError as e:  # the task's worker died, the node was lost
                raise BatchItemError(i, labels(i, items[i]), f"its Ray task failed ({type(e).__name__}: {e})") from e
            yield _unwrap(i, labels(i, items[i]), out)
        done = True
    finally:
        if not done:
            for _, ref in pending:
                ray.cancel(ref, force=True)


def batch_map(
    fn: Callable[[T], R],
    items: Iterable[T],
    options: BatchOptions | None = None,
    *,
    label: Callable[[int, T], str] | None = None,
) -> Iterator[R]:
    """Yield ``fn(item)`` for every item, in item order, computed where ``options`` says (module doc).

    Parameters
    ----------
    fn : a pure function of one item; for processes and Ray it must pickle (a module-level function or a
        ``functools.partial`` of one), as must the items and the results.
    items : the items (materialised into a list up front: the engine needs their count and random access).
    options : :class:`BatchOptions`; ``None`` runs in this process.
    label : names item ``i`` in errors (default ``"item {i}"``), e.g. ``lambda i, rec: f"frame {rec.index}"``.

    Returns
    -------
    An iterator of the results in item order. Close it (or let it finish) to release the workers; a ``for``
    loop does.

    Raises
    ------
    Exception
        The exception an item's ``fn`` raised, with a note naming the item (later items are cancelled).
    BatchItemError
        An item whose worker died, whose exception or result does not pickle, or whose Ray task failed.
    ValueError
        ``ray_address`` given without Ray installed.
    """
    opt = options or BatchOptions(workers=1)
    seq = list(items)
    name = label or (lambda i, _item: f"item {i}")
    show = sys.stderr.isatty() if opt.progress is None else opt.progress
    if not seq:
        return
    if opt.backend == "ray":
        it = _ray(fn, seq, name, opt)
    elif opt.backend == "processes" and len(seq) > 1:  # one item: a worker would only add its start-up
        it = _processes(fn, seq, name, opt)
    else:
        it = _inline(fn, seq, name, opt.threads_per_worker)
    bar = tqdm(total=len(seq), desc=opt.desc, unit="item", disable=not show, file=sys.stderr)
    with contextlib.closing(it), bar:
        for r in it:
            bar.update(1)
            yield r


# ----------------------------------------------------------------------------------------------- script flags


def add_batch_arguments(p: Any) -> None:
    """Add ``--workers N`` and ``--ray ADDRESS`` to an argparse parser (read back with :func:`batch_options`)."""
    p.add_argument(
        "--workers", type=int, default=None,
        help=f"worker processes (default: ${WORKERS_ENV} if set, else this machine's cores, {_cores()}; 1: in this "
        "process)",
    )  # fmt: skip
    p.add_argument(
        "--ray", metavar="ADDRESS", default=None,
        help="run on a Ray cluster (pip install 'seagrasp[ray]'): its address, or 'auto' (this machine's cluster, "
        "or a local one started here); results are identical to a local run",
    )  # fmt: skip


def batch_options(args: Any, desc: str, *, progress: bool | None = None) -> BatchOptions:
    """The :class:`BatchOptions` of parsed ``--workers`` / ``--ray`` flags; ``ValueError`` for ``--workers`` < 1."""
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers {args.workers}: need 1 or more")
    return BatchOptions(workers=args.workers, ray_address=args.ray, progress=progress, desc=desc)
