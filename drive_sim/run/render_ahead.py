"""The next frame rendered beside the drive: in a forked process, or a thread where no
process can be forked.

``run_scenario`` asks for frame k + 1 while the receiver works on frame k. The render is
mostly small numpy operations that hold the GIL (the noise's compiled pass releases
it), and so is the receiver: on a thread the two took turns at the interpreter, and a
default step took 33 ms with both cores half idle (the rig's render 15 ms alone, 31 ms
beside the receiver). A forked process has its own interpreter: it renders into a
shared buffer (one slot, the frame's cameras side by side) and sends the rest (the
lamps' true pixels, the render time) down a pipe; the drive copies the images out
before it asks for the next frame, so the slot is free again and a frame's arrays
belong to the drive alone.

``Drive.render_frame`` is a function of the frame index alone (the noise is seeded by
the frame number), so the forked copy of the drive renders what the drive's own would.
The process is forked before the drive starts threads of its own (the recorder's, the
progress bar's; the renderer's background-noise thread, idle then, is per process id:
the child starts its own); it ignores the signals the drive handles (``drive_sim.run.interrupt``:
the drive stops it) and ends when its pipe closes, so a drive killed outright leaves no
process behind. A thread is used where fork is not available (not Linux), inside a
daemonic process (which may not have children) and for ``frames <= 1``.
"""

from __future__ import annotations

import mmap
import multiprocessing as mp
import signal
import traceback
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from drive_sim.run.interrupt import SIGNALS


def can_fork() -> bool:
    """A child process can be forked here."""
    return "fork" in mp.get_all_start_methods() and not mp.current_process().daemon


class RenderAhead:
    """``request(k)``, then ``result()``: frame k's ``Drive.render_frame(k)``, rendered
    meanwhile in a forked process (``process=True``, the default where ``can_fork``) or on
    a thread. One frame is asked for at a time; ``close`` ends the process or thread."""

    def __init__(self, drive, process: bool | None = None):
        self.drive = drive
        self.process = can_fork() if process is None else bool(process and can_fork())
        self._pending = None
        self._first = None
        if self.process:
            # frame 0 here, before the fork: the child inherits what its first render loads
            # and builds (numba's compiled noise pass, the exposure models' tables), which
            # it would otherwise load again beside the drive's own (0.4 s a drive)
            self._first = (0, drive.render_frame(0))
            cams = drive.rig.cameras
            self._shapes = [(c.name, (int(c.intrinsics.resolution_px[1]), int(c.intrinsics.resolution_px[0]))) for c in cams]
            self._bytes = sum(h * w for _, (h, w) in self._shapes)
            self._slot = mmap.mmap(-1, max(self._bytes, 1))  # anonymous and shared with the forked child
            self._conn, child_conn = mp.Pipe()
            self._child = mp.get_context("fork").Process(target=_serve, args=(drive, child_conn, self._conn, self._slot, self._shapes),
                                                         name="render-ahead", daemon=True)
            self._child.start()
            child_conn.close()
        else:
            self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="render")

    def request(self, k: int) -> None:
        if self._pending is not None:
            raise RuntimeError("RenderAhead: one frame at a time (result() before the next request)")
        if self.process:
            if self._first is not None and self._first[0] == k:
                self._pending = ("ready", self._first[1])
            else:
                self._conn.send(int(k))
                self._pending = int(k)
            self._first = None
        else:
            self._pending = self._thread.submit(self.drive.render_frame, int(k))

    def result(self):
        """The requested frame: (camera -> uint8 image, camera -> {lamp id: (u, v)},
        render time [ms]), or None for a frame the cameras never deliver."""
        pending, self._pending = self._pending, None
        if pending is None:
            raise RuntimeError("RenderAhead: no frame requested")
        if not self.process:
            return pending.result()
        if isinstance(pending, tuple):
            return pending[1]
        try:
            kind, payload = self._conn.recv()
        except EOFError:
            raise RuntimeError(f"the render process ended before frame {pending} (exit code {self._child.exitcode})") from None
        if kind == "error":
            raise RuntimeError(f"rendering frame {pending} failed in the render process:\n{payload}")
        if payload is None:
            return None
        truth_pixels, render_ms = payload
        images, offset = {}, 0
        for name, (h, w) in self._shapes:
            images[name] = np.frombuffer(self._slot, np.uint8, h * w, offset).reshape(h, w).copy()
            offset += h * w
        return images, truth_pixels, render_ms

    def close(self) -> None:
        if self.process:
            if self._child.is_alive():
                try:
                    self._conn.send(None)
                except (BrokenPipeError, OSError):
                    pass
            self._conn.close()
            self._child.join(timeout=5.0)
            if self._child.is_alive():  # still inside a long render: it holds nothing of the drive's
                self._child.kill()
                self._child.join()
            self._slot.close()
        else:
            self._thread.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "RenderAhead":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _serve(drive, conn, drive_end, slot, shapes) -> None:
    """The render process: frame numbers in, frames out, until None or the pipe closes."""
    drive_end.close()  # the fork copied the drive's end too: held here, the pipe would never close
    for s in SIGNALS:  # the drive handles them and stops this process
        signal.signal(s, signal.SIG_IGN)
    # no cv2.setNumThreads here: OpenCV's thread pool does not survive a fork (the call
    # waits forever on the parent's pool); the drive sets one thread before forking
    view = np.frombuffer(slot, np.uint8)
    while True:
        try:
            k = conn.recv()
        except (EOFError, OSError):
            return
        if k is None:
            return
        try:
            reply = ("frame", _render_into(drive, k, view, shapes))
        except Exception:  # noqa: BLE001 -- handed to the drive, which raises it
            reply = ("error", traceback.format_exc())
        try:
            conn.send(reply)
        except (BrokenPipeError, EOFError, OSError):  # the drive stopped (an interruption) while this frame rendered
            return


def _render_into(drive, k: int, view: np.ndarray, shapes):
    """Frame k rendered, its images written into the shared slot: (truth pixels, render
    time [ms]), or None for a frame the cameras never deliver."""
    rendered = drive.render_frame(k)
    if rendered is None:
        return None
    images, truth_pixels, render_ms = rendered
    offset = 0
    for name, (h, w) in shapes:
        img = images[name]
        if img.shape != (h, w) or img.dtype != np.uint8:
            raise ValueError(f"{name}'s frame is {img.shape} {img.dtype}, not ({h}, {w}) uint8")
        view[offset:offset + h * w] = img.reshape(-1)
        offset += h * w
    return truth_pixels, render_ms
