"""A run's start shared by its controllers: the process forks where their egos part.

:func:`cosim.run.run_controllers` runs one scenario's controllers side by side on one SUMO
while their egos put the same bits into SUMO; :class:`ForkedCopies` is the fork and pipe
mechanism behind it (who forked whom, the results sent back, the copies stopped on failure),
and :func:`can_share_start` says whether this process may fork at all.
"""

from __future__ import annotations

import os
import threading


def can_share_start() -> bool:
    """Whether this process may fork to share a run's start between controllers
    (:func:`run_controllers`): POSIX ``fork``, and no other Python thread (a Dask worker
    runs tasks beside its event loop's threads; a forked copy would inherit their locks)
    but tqdm's monitor (a daemon that wakes every 10 s to look at bars a copy never has)."""
    return hasattr(os, "fork") and all(
        t is threading.main_thread() or type(t).__name__ == "TMonitor" for t in threading.enumerate()
    )


class ForkedCopies:
    """The forked copies of one :func:`run_controllers` run, from the side of one process.

    ``index``: the controllers (their positions in the call) of this process's egos, in the
    order of the run's ``[ego, *others]``; ``children``: (pid, read end of its pipe) of the
    copies this process forked; ``pipe``: in a copy, the write end to the process it was
    forked from (None in the original).
    """

    def __init__(self, n: int) -> None:
        self.index = list(range(n))
        self.children: list[tuple[int, int]] = []
        self.pipe: int | None = None
        self.bridge = None  # the run's EgoBridge, set when it is open
        self.alone_since_s: float | None = None  # when this process's last group of egos became one

    @property
    def is_copy(self) -> bool:
        return self.pipe is not None

    def split(self, egos: list, gaps: list, detected: bool, is_ncap: bool, t_s: float):
        """(ego, others, its smallest gap) this process goes on with after a step: all of ``egos``
        while they put the same bits into SUMO and end the step alike; else, per group that
        agrees, a forked copy (this process keeps the first group). ``t_s``: the simulated
        time at the step's end [s]."""

        def key(e, g):
            st = e.state
            return (
                float(st.position_m[0]).hex(),
                float(st.speed_mps[0]).hex(),
                detected and g <= 0.0,
                bool(e.has_braked[0]) if is_ncap else False,
            )

        keys = [key(e, g) for e, g in zip(egos, gaps)]
        if all(k == keys[0] for k in keys[1:]):
            return egos[0], egos[1:], gaps[0]
        groups: dict[tuple, list[int]] = {}
        for pos, k in enumerate(keys):
            groups.setdefault(k, []).append(pos)
        parts = list(groups.values())
        keep = parts[0]
        for part in parts[1:]:
            r, w = os.pipe()
            pid = os.fork()
            if pid == 0:  # the copy: goes on with this group alone
                os.close(r)
                self._become_copy(w)
                keep = part
                break
            os.close(w)
            self.children.append((pid, r))
        self.index = [self.index[p] for p in keep]
        if len(keep) == 1:
            self.alone_since_s = t_s
        kept = [egos[p] for p in keep]
        return kept[0], kept[1:], gaps[keep[0]]

    def _become_copy(self, pipe: int) -> None:
        for _, r in self.children:  # the original's other copies are not this one's
            os.close(r)
        self.children = []
        self.pipe = pipe
        try:  # die with the process this was forked from (Linux), e.g. a batch worker stopped on Ctrl-C
            import ctypes
            import signal

            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
        if self.bridge is not None:
            self.bridge.forked_copy()

    def collect(self) -> dict:
        """The copies' results {controller position: RunResult}, once each has ended; a copy
        that failed or died gives none (its controllers run again alone)."""
        import pickle

        got: dict = {}
        children, self.children = self.children, []
        for pid, r in children:
            with os.fdopen(r, "rb") as f:
                data = f.read()  # to the copy's end (its write end closed)
            _, status = os.waitpid(pid, 0)
            if status == 0 and data:
                results, _error = pickle.loads(data)
                got.update(results or {})
        return got

    def abandon(self) -> None:
        """Stop and reap the copies (the original failed: nobody reads their results)."""
        import signal

        for pid, r in self.children:
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except OSError:
                pass
            os.close(r)
        self.children = []

    def exit(self, results: dict | None, error: BaseException | None = None) -> None:
        """In a copy: send ``results`` (or the error) to the process it was forked from and end
        this process at once (``os._exit``: no atexit handler, no buffered output of the
        original's, no clean-up of what the original still uses)."""
        import pickle

        code = 0 if error is None else 1
        try:
            data = pickle.dumps((results, None if error is None else f"{type(error).__name__}: {error}"))
            with os.fdopen(self.pipe, "wb") as f:
                f.write(data)
        except BaseException:  # noqa: BLE001 - nothing may escape a copy
            code = 1
        os._exit(code)
