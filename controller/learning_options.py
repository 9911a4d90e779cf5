"""The learning settings of a run: the [learning] section with the options a caller gives on top (flags of
`wmra segment` and `wmra learn`, the demo's budget). One place turns them into the model's name, its overrides and
`learning.skills.LearnSettings`."""

from __future__ import annotations

from learning.frames import FrameSettings
from learning.settings import LearnSettings


def _at_least(value, low: int, flag: str):
    if value is not None and value < low:
        raise ValueError(f"{flag} must be at least {low} (got {value})")
    return value


def segmentation_choice(config, *, model: str | None = None, chains: int | None = None,
                        iterations: int | None = None, seed: int | None = None, workers: int | None = None,
                        select: str | None = None, smooth: int | None = None) -> tuple[str, dict]:
    """(model name, settings that override it) from the options given (None: the [learning] value or the
    model's) and the [learning] section; the budget is always among the overrides. Raises ValueError naming the
    option that is out of range."""
    learning = config.settings.learning
    workers = _at_least(workers, 0, "--workers")
    overrides = {
        "chains": _at_least(chains, 1, "--chains") or int(learning.chains),
        "iterations": _at_least(iterations, 1, "--iterations") or int(learning.iterations),
        "seed": seed if seed is not None else int(learning.seed),
        "workers": (workers if workers is not None else int(learning.workers)) or None,
        "select": select,
        "smooth_radius": _at_least(smooth, 0, "--smooth"),
    }
    return model or str(learning.model), overrides


def learn_settings(config, *, rate_hz: float | None = None, cluster_distance_m: float = 0.03,
                   dmp_basis: int = 50, **segmentation) -> LearnSettings:
    """`LearnSettings` from the [learning] section and the options given (`segmentation`: those of
    `segmentation_choice`)."""
    learning = config.settings.learning
    model, overrides = segmentation_choice(config, **segmentation)
    return LearnSettings(
        rate_hz=float(rate_hz if rate_hz is not None else learning.rate_hz),
        chains=overrides.pop("chains"), iterations=overrides.pop("iterations"), seed=overrides.pop("seed"),
        workers=overrides.pop("workers"), model=model, channels=tuple(learning.channels),
        segmentation_overrides={k: v for k, v in overrides.items() if v is not None}, dmp_n_basis=dmp_basis,
        frames=FrameSettings(cluster_distance_m=cluster_distance_m))
