"""The classical two-view steps of a whole drive, computed in a worker thread while the caller does other work.

When `advo run`'s fallback blends every pair (`advo.pipeline.classical.fallback`), the tracker reads every frame. It
needs only the RGB frames, not the disparity, so it can start before the depth net runs.
OpenCV's tracking and RANSAC release the GIL, so the thread runs beside the net on cores the net leaves idle.
The worker tracks with one OpenCV thread, and `SharedCores` gives the net one intra-op thread fewer than the cores
while the worker runs (all of them again once it is done; the worker takes them all, `BackgroundSteps.widen`, once
the caller has nothing left but to wait for it): a thread per core, none spinning on a core another needs. Neither
changes a result (the tracks and the net's outputs do not depend on the thread counts).
"""
from __future__ import annotations

import queue
import threading
import time
from contextlib import contextmanager

import numpy as np

from advo.pipeline.classical.config import ClassicalVOConfig


TRACKER_OPENCV_THREADS = 1  # the worker's OpenCV threads (0: leave OpenCV's count as found)


class _Cancelled(Exception):
    pass


class CancellableFrames:
    """A lazy frame list (``len()`` and ``[i]``) that raises on any read once ``stop`` (a threading.Event) is set:
    a worker reading it ends at its next frame."""

    def __init__(self, frames, stop: threading.Event):
        self.frames, self.stop = frames, stop

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int):
        if self.stop.is_set():
            raise _Cancelled
        return self.frames[i]


class RecentFrames:
    """A lazy frame list (``len()`` and ``[i]``) that keeps its last ``keep`` frames read, for readers in several
    threads: the road's pass reads again, a moment later, the two frames the tracker has just decoded. The frames
    it hands out are read-only (one array serves every reader)."""

    def __init__(self, frames, keep: int = 16):
        from collections import OrderedDict

        self.frames, self.keep = frames, int(keep)
        self._kept: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int):
        with self._lock:
            if i in self._kept:
                return self._kept[i]
        frame = np.asarray(self.frames[i])  # decoded outside the lock: readers decode other frames meanwhile
        frame.flags.writeable = False
        with self._lock:
            self._kept[i] = frame
            while len(self._kept) > self.keep:
                self._kept.popitem(last=False)
        return frame


class _Handed:
    """Steps handed from the tracking thread to the ``then`` thread: iterating waits for each one, ends at `END`,
    and raises `_Cancelled` at `STOPPED` (the tracker failed or was stopped: the consumer ends too)."""

    END, STOPPED = object(), object()

    def __init__(self):
        self.queue: queue.SimpleQueue = queue.SimpleQueue()

    def __iter__(self):
        while (item := self.queue.get()) is not self.END:
            if item is self.STOPPED:
                raise _Cancelled
            yield item


class BackgroundSteps:
    """``estimate(frames, K, conf, progress=False)`` (default: `advo.pipeline.classical.odometry.iter_steps`; any
    iterable of the steps) of ``frames`` (N lazy frames of one camera) with intrinsics K (3, 3), started in a worker
    thread when made. `steps` waits for the N-1 Steps (and raises what the worker raised), `raise_if_failed` raises a
    failure already seen without waiting, `cancel` stops the worker at its next frame, waits for it and drops what it
    made; ``seconds`` is the worker's own time. ``then(frames, steps)``, when given, runs in a second thread on the
    steps as they are made (an iterator: the road's pass, a pair as soon as its step is there, so the two use both
    cores once the depth net is done), its result in `then_result`; the worker waits for it and raises what it
    raised."""

    def __init__(self, frames, K: np.ndarray, conf: ClassicalVOConfig, name: str = "advo-classical-tracking",
                 estimate=None, then=None):
        self.stop = threading.Event()
        self.seconds = 0.0
        self._widen_to = 0  # OpenCV threads the worker takes at its next frame (0: as it is)
        self._result: list | None = None
        self.then_result = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, args=(CancellableFrames(frames, self.stop), K, conf, estimate, then, name),
                                        name=name, daemon=True)
        self._thread.start()

    def _work(self, frames, K, conf, estimate, then, name) -> None:
        from advo.pipeline.classical import odometry

        import cv2

        if TRACKER_OPENCV_THREADS:
            cv2.setNumThreads(TRACKER_OPENCV_THREADS)  # process-wide; the caller's `opencv_threads` restores it
        t0 = time.perf_counter()
        handed, consumer, failed = (_Handed(), None, []) if then is not None else (None, None, None)
        try:
            if handed is not None:
                def consume():
                    try:
                        self.then_result = then(frames, iter(handed))
                    except _Cancelled:
                        pass
                    except BaseException as e:  # handed to the worker, then to the caller
                        failed.append(e)
                        self.stop.set()  # the tracker ends at its next frame: its steps are of no use now
                consumer = threading.Thread(target=consume, name=name + "-then", daemon=True)
                consumer.start()
            result, threads = [], cv2.getNumThreads()
            if estimate is None:  # the tracks read ahead in a thread of their own once the caller's cores are free
                steps = odometry.iter_steps(frames, K, conf, progress=False, cores_free=lambda: self._widen_to > 1)
            else:
                steps = estimate(frames, K, conf, progress=False)
            for step in steps:
                result.append(step)
                if self._widen_to and self._widen_to != threads:  # between frames (safe beside another thread's call)
                    threads = self._widen_to
                    cv2.setNumThreads(threads)
                if handed is not None:
                    handed.queue.put(step)
            if handed is not None:
                handed.queue.put(handed.END)
                consumer.join()
                if failed:
                    raise failed[0]
                if self.stop.is_set():
                    raise _Cancelled
            self._result = result
        except _Cancelled:
            if failed:
                self._error = failed[0]
        except BaseException as e:  # handed to the caller of steps()
            self._error = e
        finally:
            if consumer is not None:
                handed.queue.put(handed.STOPPED)  # unread after END; else the consumer ends at it
                consumer.join()
        self.seconds = round(time.perf_counter() - t0, 3)

    def widen(self, threads: int) -> None:
        """Let the worker track on ``threads`` OpenCV threads from its next frame on (the caller's other work is done:
        its cores are free); with more than one, the frames are also read and tracked in a thread of their own ahead
        of the two-view estimates (`odometry.iter_steps`). The tracks and steps do not depend on either."""
        self._widen_to = int(threads)

    def steps(self) -> list:
        self._thread.join()
        if self._error is not None:
            raise self._error
        if self._result is None:
            raise RuntimeError("BackgroundSteps: cancelled before it finished")
        return self._result

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def raise_if_failed(self) -> None:
        """Raise the worker's error now if it has already failed; never waits (a run need not finish a stage first)."""
        if self._error is not None:
            raise self._error

    def cancel(self) -> None:
        self.stop.set()
        self._thread.join()
        self._result = self.then_result = None  # a long drive's tracks are large: gone with the worker


class SharedCores:
    """A depth predictor (anything with ``predict``; other attributes read through) whose ``predict`` runs with
    torch's intra-op threads at ``cores - 1`` (at least 1) while ``worker`` (a `BackgroundSteps`) runs, and at
    ``cores`` after; ``restore`` puts back the count found when made."""

    def __init__(self, predictor, worker: BackgroundSteps | None, cores: int | None = None):
        import torch

        self._predictor, self._worker = predictor, worker
        self._found = torch.get_num_threads()
        self._cores = int(cores or self._found)

    def __getattr__(self, name):
        return getattr(self._predictor, name)

    def threads(self) -> int:
        """The intra-op threads for the next batch."""
        beside = self._worker is not None and self._worker.running
        return max(1, self._cores - 1) if beside else self._cores

    def predict(self, images):
        self._set_threads()
        return self._predictor.predict(images)

    def calibrate(self, images) -> None:
        """The int8 net follows torch's intra-op threads at each batch (`advo.depth.quantize.CompiledNet`, compiled
        once per count): `threads` while the worker runs, all the cores after it."""
        self._set_threads()
        self._predictor.calibrate(images)

    def _set_threads(self) -> None:
        import torch

        if torch.get_num_threads() != self.threads():
            torch.set_num_threads(self.threads())

    def restore(self) -> None:
        import torch

        torch.set_num_threads(self._found)


@contextmanager
def opencv_threads():
    """Restore OpenCV's thread count on leaving (the worker sets it process-wide)."""
    import cv2

    found = cv2.getNumThreads()
    try:
        yield
    finally:
        cv2.setNumThreads(found)
