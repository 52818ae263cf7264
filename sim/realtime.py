"""Real-time mode: the sim on the wall clock, its flight controller reading SBUS from a pty.

    rt = RealtimeSim()            # opens a pty; rt.port is the slave path, e.g. /dev/pts/7
    rt.start()                    # runs in a background thread at real time (speed=1)
    ... the mid-level opens rt.port at 100000 baud and writes SBUS frames ...
    rt.stop()

The FC model reads whatever bytes arrived each loop step, stamped with the sim time; the
built-in receiver model is left out (the bytes come from outside). A pty carries no baud
rate or parity, so any serial settings the writer makes are accepted.
"""

from __future__ import annotations

import os
import threading
import time
import tty

from sim.simulator import SimConfig, Simulator


class PtyReader:
    """The master side of a pty as a ByteChannel-like reader (non-blocking read_all)."""

    def __init__(self, master_fd: int | None = None, port: str | None = None) -> None:
        """A new pty, or (master_fd, port) of one opened elsewhere (then not closed here)."""
        self._owned = master_fd is None
        if self._owned:
            master_fd, slave_fd = os.openpty()
            tty.setraw(slave_fd)
            os.set_blocking(master_fd, False)
            port = os.ttyname(slave_fd)
        self.master_fd, self.slave_fd = master_fd, (slave_fd if self._owned else -1)
        self.port = port
        self.bytes_read = 0

    def read_all(self) -> bytes:
        chunks = []
        while True:
            try:
                data = os.read(self.master_fd, 4096)
            except BlockingIOError:
                break
            except OSError:  # slave closed on some platforms
                break
            if not data:
                break
            chunks.append(data)
        out = b"".join(chunks)
        self.bytes_read += len(out)
        return out

    def close(self) -> None:
        if not self._owned:
            return
        for fd in (self.master_fd, self.slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass


class RealtimeSim:
    """speed: sim seconds per wall second (1.0 = real time); chunk_s: sim time run per loop."""

    def __init__(self, config: SimConfig | None = None, seed: int | None = 0, speed: float = 1.0,
                 chunk_s: float = 0.002, keyframe: str | None = None):
        if speed <= 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self.reader = PtyReader()
        self.port = self.reader.port
        self.sim = Simulator(config, seed=seed, fc_input=self.reader, with_receiver=False)
        self.sim.reset(seed, keyframe=keyframe)
        self.speed, self.chunk_s = speed, chunk_s
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.lock = threading.Lock()  # hold it to read sim state consistently
        self.overruns = 0

    def run_for(self, wall_s: float) -> None:
        """Run in the calling thread for wall_s seconds of wall clock."""
        self._loop(time.monotonic() + wall_s)

    def _loop(self, wall_end: float | None) -> None:
        sim = self.sim
        t0_wall = time.monotonic()
        t0_sim = sim.time
        while not self._stop.is_set():
            now_wall = time.monotonic()
            if wall_end is not None and now_wall >= wall_end:
                return
            target = t0_sim + (now_wall - t0_wall) * self.speed
            if target > sim.time + 0.25:  # far behind (CPU starved): skip ahead, count it
                self.overruns += 1
            step_to = min(target, sim.time + 0.25)
            if step_to > sim.time:
                with self.lock:
                    sim.run_until(step_to)
            time.sleep(self.chunk_s / self.speed)

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("RealtimeSim already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, args=(None,), name="cyberpilot-sim", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        self.stop()
        self.reader.close()
        self.sim.close()

    def __enter__(self) -> "RealtimeSim":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
