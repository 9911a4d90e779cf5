"""How early the control loop wakes before each deadline, learned from how late this machine wakes it.

A sleep-paced loop starts each period when the kernel wakes it, and that is later than asked by a varying amount:
the timer's own slack, the idle CPU's way back from its sleep state and, in a virtual machine, the host
scheduling the halted virtual CPU again. On the 2-core development VM a SCHED_FIFO Python thread with nothing
else running wakes 0.19 ms late at the median, 0.5 ms at p99 and several milliseconds now and then; its period
jitter p99 ranged from 0.45 to 2.2 ms over repeated 10 s runs (README, controller section). A bare-metal PC wakes
within tens of microseconds.

So the loop sleeps until `margin` before the deadline and spins (awake, holding the GIL) for the rest. The margin
is a high quantile of the loop's own recent lateness plus a small allowance, bounded by `max_s`: wherever wakes are
prompt the loop spins for a fraction of a millisecond, and only where they are not does it buy its timing with
CPU. The spin holds the GIL, so the loop owns the interpreter when its period starts instead of queueing behind
another thread of the service for it; a zenoh callback that needs the GIL meanwhile gets it within the service's
switch interval (0.5 ms), and the loop serves a stop it brings at once, inside the spin.
"""

from __future__ import annotations

import numpy as np


class WakeMargin:
    """The learned margin (seconds): `quantile` of the last `window` sleep latenesses plus `allowance_s`, capped at
    `max_s` (0 disables spinning), recomputed every `update_every` observations so the per-period cost is a store.

    Starts at `max_s`: a fresh loop, which knows nothing of the machine yet, keeps its timing while it learns.
    """

    def __init__(self, max_s: float, *, quantile: float = 99.5, allowance_s: float = 1e-4, window: int = 1000,
                 update_every: int = 100) -> None:
        if not (max_s >= 0.0 and np.isfinite(max_s)):
            raise ValueError(f"spin margin cap must be a finite number of seconds >= 0, got {max_s!r}")
        self.max_s = float(max_s)
        self.quantile = quantile
        self.allowance_s = allowance_s
        self._lateness = np.zeros(window)
        self._count = 0
        self._update_every = update_every
        self.margin_s = self.max_s

    def observe(self, lateness_s: float) -> None:
        """One sleep's lateness: when it woke minus when it asked to (negative values count as prompt)."""
        if self.max_s == 0.0:
            return
        self._lateness[self._count % self._lateness.size] = max(lateness_s, 0.0)
        self._count += 1
        if self._count % self._update_every == 0:
            seen = self._lateness[:min(self._count, self._lateness.size)]
            learned = float(np.percentile(seen, self.quantile)) + self.allowance_s
            self.margin_s = min(self.max_s, learned)
