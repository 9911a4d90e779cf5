"""The segmentation options `wmra segment` and `wmra learn` share: the named model and the flags that override it."""

from __future__ import annotations


def add_segmentation_options(p) -> None:
    from learning.segmentation.models import MODELS
    from learning.segmentation.settings import SELECT_RULES

    p.add_argument("--model", choices=tuple(MODELS), metavar="NAME",
                   help=f"segmentation model: {', '.join(MODELS)} (default [learning] model)")
    p.add_argument("--chains", type=int, help="segmentation chains (default [learning] chains, 15)")
    p.add_argument("--iterations", type=int, help="iterations per chain (default [learning] iterations, 1500)")
    p.add_argument("--seed", type=int, help="random seed (default [learning] seed, 0)")
    p.add_argument("--workers", type=int, help="worker processes (default [learning] workers; 0: one per core)")
    p.add_argument("--select", choices=SELECT_RULES,
                   help="the sample reported: the highest collapsed joint probability, the paper's final log "
                        "likelihood, or the consensus of every chain's samples (default: the model's)")
    p.add_argument("--smooth", type=int, metavar="RADIUS",
                   help="moving-average smoothing radius in rows before scaling (default: the model's)")


def segmentation_flags(args) -> dict:
    """The shared flags as the options of `controller.learning_options` (None where not given)."""
    return dict(model=args.model, chains=args.chains, iterations=args.iterations, seed=args.seed,
                workers=args.workers, select=args.select, smooth=args.smooth)
