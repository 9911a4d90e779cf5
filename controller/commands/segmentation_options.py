"""The segmentation options `wmra segment` and `wmra learn` share: the named model and the flags that override it."""

from __future__ import annotations


def add_segmentation_options(p) -> None:
    from learning.segmentation.models import MODELS

    p.add_argument("--model", choices=tuple(MODELS), metavar="NAME",
                   help=f"segmentation model: {', '.join(MODELS)} (default [learning] model)")
    p.add_argument("--chains", type=int, help="segmentation chains (default [learning] chains, 15)")
    p.add_argument("--iterations", type=int, help="iterations per chain (default [learning] iterations, 1500)")
    p.add_argument("--seed", type=int, help="random seed (default [learning] seed, 0)")
    p.add_argument("--workers", type=int, help="worker processes (default [learning] workers; 0: one per core)")
    p.add_argument("--select", choices=("joint", "loglik"),
                   help="chain selection: collapsed joint probability or the paper's final log likelihood "
                        "(default: the model's)")
    p.add_argument("--smooth", type=int, metavar="RADIUS",
                   help="moving-average smoothing radius in rows before scaling (default: the model's)")


def _at_least(value, low: int, flag: str):
    if value is not None and value < low:
        raise ValueError(f"{flag} must be at least {low} (got {value})")
    return value


def segmentation_choice(args, config) -> tuple[str, dict]:
    """(model name, settings that override it) from the flags and the [learning] section; the budget is always
    among the overrides. Raises ValueError naming the flag that is out of range."""
    learning = config["learning"]
    workers = _at_least(args.workers, 0, "--workers")
    overrides = {
        "chains": _at_least(args.chains, 1, "--chains") or int(learning["chains"]),
        "iterations": _at_least(args.iterations, 1, "--iterations") or int(learning["iterations"]),
        "seed": args.seed if args.seed is not None else int(learning["seed"]),
        "workers": (workers if workers is not None else int(learning["workers"])) or None,
        "select": args.select,
        "smooth_radius": _at_least(args.smooth, 0, "--smooth"),
    }
    return args.model or str(learning["model"]), overrides
