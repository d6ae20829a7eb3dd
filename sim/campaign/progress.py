"""Campaign progress with an estimate of the time left.

On a terminal (stderr is a TTY): a ``tqdm`` bar (rate, elapsed, ETA, and the running counts of
collisions and errors). Otherwise (a log, CI): one plain line about every 10% of the flights or
every ``LOG_EVERY_S`` seconds, whichever comes first, e.g.
``campaign: 12/40 flights (30%), 45 s elapsed, about 105 s left, collided 0, errors 0``.
The estimate is the mean time per flight finished in this session times the flights left.
"""

from __future__ import annotations

import shutil
import sys
import time

LOG_EVERY_S = 30.0


def _duration(s: float) -> str:
    s = max(0.0, s)
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


class Progress:
    def __init__(self, total: int, *, stream=None, label: str = "campaign", tty: bool | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.total = int(total)
        self.label = label
        self.done = 0
        self.collided = 0
        self.errors = 0
        self.t0 = time.monotonic()
        self._last_log = self.t0
        self._last_frac = 0.0
        self.tty = self.stream.isatty() if tty is None else tty
        self._bar = None
        if self.tty and self.total > 0:
            from tqdm import tqdm

            tqdm.monitor_interval = 0  # no monitor thread: the local pool forks its workers after this
            wide = shutil.get_terminal_size((0, 0)).columns > 0  # a terminal that says 0 columns: a fixed width
            self._bar = tqdm(total=self.total, file=self.stream, unit="flight", desc=label, dynamic_ncols=wide,
                             ncols=None if wide else 100, nrows=None if wide else 20, smoothing=0.05, leave=True)

    def eta_s(self) -> float | None:
        if self.done == 0:
            return None
        return (time.monotonic() - self.t0) / self.done * (self.total - self.done)

    def line(self) -> str:
        el = time.monotonic() - self.t0
        eta = self.eta_s()
        left = "estimating the time left" if eta is None else f"about {_duration(eta)} left"
        pct = 100.0 * self.done / self.total if self.total else 100.0
        return (f"{self.label}: {self.done}/{self.total} flights ({pct:.0f}%), {_duration(el)} elapsed, {left}, "
                f"collided {self.collided}, errors {self.errors}")

    def update(self, row: dict) -> None:
        self.done += 1
        self.collided += bool(row.get("collided"))
        self.errors += bool(row.get("error"))
        if self._bar is not None:
            self._bar.set_postfix(collided=self.collided, errors=self.errors, refresh=False)
            self._bar.update(1)
            return
        now = time.monotonic()
        frac = self.done / self.total if self.total else 1.0
        if self.done == self.total or frac - self._last_frac >= 0.1 - 1e-12 or now - self._last_log >= LOG_EVERY_S:
            self._last_log, self._last_frac = now, frac
            print(self.line(), file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
