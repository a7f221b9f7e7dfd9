"""The plumbing of long runs (generation, the closed loop): the run lock, stop signals that let
files be finished, and progress bars that count trials and successes."""

from __future__ import annotations

import signal
from pathlib import Path


class run_lock:
    """Holds ``OUT.lock`` for a run, so a second run with the same ``--out`` is refused before it
    touches anything (the lock dies with the process; the file is removed at the end)."""

    def __init__(self, out: Path):
        self.path = out.with_name(out.name + ".lock")

    def __enter__(self):
        import os

        from .log import lock_file

        self.fd = lock_file(self.path, busy="another warpick run is writing these shards now (it holds this "
                            "lock); wait for it to finish or choose another --out")
        os.write(self.fd, f"{os.getpid()}\n".encode())
        return self

    def __exit__(self, *exc):
        import os

        self.path.unlink(missing_ok=True)  # while held: a run that opens it now fails or relocks a new file
        os.close(self.fd)
        return False


class stop_on_signals:
    """Within the block the first SIGTERM or SIGINT raises KeyboardInterrupt, so files get finished;
    later ones are ignored, so that finishing is not cut short. Inside :func:`deferred_signals`
    (a write) the signal waits until the write is done. A SIGINT that the process was started
    ignoring stays ignored."""

    active: stop_on_signals | None = None

    def __init__(self):
        self.raised = self.pending = False
        self.deferring = 0

    def _handler(self, signum, frame):
        if self.raised:
            return
        if self.deferring:
            self.pending = True
            return
        self.raised = True
        raise KeyboardInterrupt

    def __enter__(self):
        self._old = {}
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                if sig == signal.SIGINT and signal.getsignal(sig) is not signal.default_int_handler:
                    continue
                self._old[sig] = signal.signal(sig, self._handler)
            except ValueError:  # not the main thread
                pass
        self._outer, stop_on_signals.active = stop_on_signals.active, self
        return self

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        stop_on_signals.active = self._outer
        return False


class deferred_signals:
    """A block that a stop signal must not cut in half (a pile's records); the signal acts after it."""

    def __enter__(self):
        self.stop = stop_on_signals.active
        if self.stop is not None:
            self.stop.deferring += 1
        return self

    def __exit__(self, exc_type, *exc):
        stop = self.stop
        if stop is None:
            return False
        stop.deferring -= 1
        if exc_type is None and stop.pending and not stop.deferring and not stop.raised:
            stop.pending = False
            stop.raised = True
            raise KeyboardInterrupt
        return False


def progress_bar(total: int, enabled: bool, *, desc: str = "simulate", unit: str = "trial"):
    """A tqdm bar of ``total`` units, or None when progress is off."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit=unit, desc=desc, dynamic_ncols=True)


def tick(bar, success: bool) -> None:
    if bar is None:
        return
    bar.n_success = getattr(bar, "n_success", 0) + int(success)
    bar.update(1)
    rate = bar.format_dict.get("rate") or 0.0
    bar.set_postfix_str(f"success {bar.n_success / bar.n:.0%}, {rate:.2f} trials/s", refresh=False)


class Progress:
    """Sends each finished trial to a progress bar (in this process) or a queue (from a worker)."""

    def __init__(self, sink):
        self.sink = sink

    def __call__(self, success: bool) -> None:
        if self.sink is None:
            return
        if hasattr(self.sink, "put"):
            self.sink.put(success)
        else:
            tick(self.sink, success)


def run_versions() -> dict:
    """The versions of the packages a run's results depend on (the simulator, Warp, the
    decomposition, the mesh and array libraries, the log format): recorded in every shard and part
    of the closed-loop store's keys, since another Newton or Warp release settles and labels the
    same seeded piles differently."""
    from importlib.metadata import version

    return {name: version(name) for name in ("warp-lang", "newton", "coacd", "trimesh", "numpy", "mcap")}
