"""The contract of a motion: its modes, its target each period, its outcome."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, ClassVar

import numpy as np

from controller.modes import Mode
from drivers.base import ArmState

Jacobian = Callable[[], np.ndarray]   # this period's 6 x n Jacobian, computed on first use


@dataclass(frozen=True)
class Outcome:
    ok: bool
    how: str              # "finished", or why it failed


class Motion:
    """One source of motion commands. `target` runs on the loop thread once per period in one of `modes`."""

    modes: ClassVar[frozenset[Mode]] = frozenset()
    primitive: int | None = None        # the learned primitive being executed (published in the state)
    outcome: Outcome | None = None      # set once the motion has ended by itself

    def target(self, state: ArmState, now: float, jacobian: Jacobian) -> tuple[np.ndarray, np.ndarray | None]:
        raise NotImplementedError
