"""The progress of a batch: a tqdm bar on a terminal, log lines every 10 % (or 30 s) otherwise."""

from __future__ import annotations

import math
import sys
import time


class BatchProgress:
    """A tqdm bar on a terminal (samples done / total, failed and collisions in the postfix), else log lines."""

    def __init__(
        self, total: int, done: int, failed: int, collisions: int, enabled: bool | None, label: str = "batch"
    ) -> None:
        from tqdm import tqdm

        self.label = label
        self.total, self.done, self.failed, self.collisions = total, done, failed, collisions
        tty = sys.stderr.isatty() if enabled is None else enabled
        self.bar = tqdm(total=total, initial=done, unit="sample", desc=label, dynamic_ncols=True) if tty else None
        self.t0 = self.t_last = time.monotonic()
        self.start_done = done
        self.next_frac = (math.floor(10 * done / total) + 1) / 10 if total else 1.0
        self._postfix()

    def _postfix(self) -> None:
        if self.bar is not None:
            self.bar.set_postfix(failed=self.failed, collisions=self.collisions, refresh=False)

    def update(self, samples: int, failed: int, collisions: int) -> None:
        self.done += samples
        self.failed += failed
        self.collisions += collisions
        if self.bar is not None:
            self._postfix()
            self.bar.update(samples)
            return
        now = time.monotonic()
        if self.total and (self.done / self.total >= self.next_frac - 1e-12 or now - self.t_last >= 30.0):
            while self.next_frac <= self.done / self.total + 1e-12:
                self.next_frac += 0.1
            self.t_last = now
            rate = (self.done - self.start_done) / max(now - self.t0, 1e-9)
            left = (self.total - self.done) / rate if rate > 0 else math.inf
            eta = f"{left:.0f} s left" if math.isfinite(left) else "time left unknown"
            print(
                f"{self.label}: {self.done}/{self.total} samples ({100 * self.done / self.total:.0f} %), "
                f"{self.failed} failed, {self.collisions} collisions, {rate:.2f} samples/s, {eta}",
                file=sys.stderr,
                flush=True,
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
