"""`SharedRecord`: a fixed-size record of float64 values in shared memory, for one writer and readers in other
processes, none of which ever waits.

Two slots are written in turn; `latest` names the one completed last. Each slot carries a version at both ends
(odd while it is being written) and a CRC-32 of its values' bytes. A reader takes the latest slot if its copy is
whole (versions equal and even, CRC right), else the other one, which then holds the write before. So a writer
that loses its CPU in the middle of a write (on a loaded machine it can be away for milliseconds) costs a reader
one period's age, never a stale record: with one slot, every read in that time failed and the reader kept what it
had read last, in one test run a state 0.3 s old. The CRC also refuses a copy torn on a machine that reorders
memory accesses, where the versions alone would not, and it is exact, as a floating-point sum would not be for NaN.

Layout: [latest, slot 0: version, values (size), crc, version, slot 1: the same].
"""

from __future__ import annotations

import multiprocessing
import zlib

import numpy as np


def _crc(values: np.ndarray) -> float:
    return float(zlib.crc32(values.tobytes()))


class SharedRecord:
    def __init__(self, size: int, raw=None) -> None:
        self.size = int(size)
        self._slot_len = self.size + 3
        self.raw = raw if raw is not None else multiprocessing.get_context("spawn").RawArray(
            "d", 1 + 2 * self._slot_len)
        self._v = np.frombuffer(self.raw, dtype=np.float64)
        self._slots = (self._v[1:1 + self._slot_len], self._v[1 + self._slot_len:])

    def __reduce__(self):
        # Travels to a process being started (multiprocessing shares the RawArray then, and only then).
        return SharedRecord, (self.size, self.raw)

    def write(self, values: np.ndarray) -> None:
        values = np.ascontiguousarray(values, dtype=np.float64)
        if values.shape != (self.size,):
            raise ValueError(f"a shared record holds {self.size} values, got {values.shape}")
        index = 1 - int(self._v[0])
        slot = self._slots[index]
        version = slot[-1] + 1.0  # the closing version: the opening one after a whole write, still even after damage()
        slot[0] = version
        slot[-1] = version
        slot[1:1 + self.size] = values
        slot[1 + self.size] = _crc(values)
        slot[-1] = version + 1.0
        slot[0] = version + 1.0
        self._v[0] = index

    def damage(self, which: str = "latest", how: str = "unfinished") -> None:
        """Fault injection for tests and diagnostics: leave the latest or the previous slot as a torn write would,
        "unfinished" (begun and never ended: its opening version odd) or "changed" (a value altered under intact
        versions: only the CRC sees it). The next write to that slot repairs it."""
        if which not in ("latest", "previous") or how not in ("unfinished", "changed"):
            raise ValueError(f"damage: which is 'latest' or 'previous', how 'unfinished' or 'changed'; got "
                             f"{which!r}, {how!r}")
        latest = int(self._v[0])
        slot = self._slots[latest if which == "latest" else 1 - latest]
        if how == "unfinished":
            slot[0] = slot[-1] + 1.0
        else:
            slot[1] = -slot[1]  # the sign bit flipped: other bytes for every value, 0.0 and NaN included

    def read(self, attempts: int = 3) -> np.ndarray | None:
        """A copy of the latest whole record (or the one before, while the latest is being overwritten); None
        before the first write, or if the writer lapped the reader on every attempt."""
        for _ in range(attempts):
            latest = int(self._v[0])
            for index in (latest, 1 - latest):
                slot = self._slots[index]
                version = slot[0]
                if version == 0 or version % 2:
                    continue
                copy = slot.copy()
                if copy[0] != version or copy[-1] != version:
                    continue
                values = copy[1:1 + self.size]
                if _crc(values) == copy[1 + self.size]:
                    return values
        return None
