"""`wmra segment`: BP-AR-HMM segmentation of CSV demonstrations into shared motion primitives.

    wmra segment FILE.csv [FILE.csv ...] [--columns a,b,c] [--model NAME] [--chains N] [--iterations N]
                 [--seed S] [--workers W] [--select joint|loglik|consensus] [--smooth RADIUS] --out RESULT.json
                 [--plot PNG]

Channels: the columns named by --columns, else every column except t, time, label and phase; rows are taken to be
at [learning] rate_hz (a model's minimum duration is in seconds). Any bad input (a missing, empty, non-numeric,
NaN or infinite cell; fewer than 10 data rows; channel names that differ between files) is an error naming the
file, line and column; nothing is written then. The model, chains, iterations, seed and workers default to the
[learning] configuration section (15 x 1500, seed 0, one worker per core); flags override the model's values.
"""

from __future__ import annotations

import contextlib

import json
import logging
import os
from pathlib import Path

from controller.commands.segmentation_options import add_segmentation_options, segmentation_flags

log = logging.getLogger("wmra.segment")

MIN_ROWS = 10


def register(sub, common) -> None:
    p = sub.add_parser("segment", parents=[common], help="segment demonstrations into motion primitives (BP-AR-HMM)",
                       description=__doc__.splitlines()[0])
    p.add_argument("files", nargs="+", metavar="FILE.csv", help="demonstrations: CSV files with a header row")
    p.add_argument("--columns", help="comma-separated channel columns (default: all but t, time, label, phase)")
    add_segmentation_options(p)
    p.add_argument("--out", required=True, metavar="RESULT.json", help="where to write the result")
    p.add_argument("--plot", metavar="PNG", help="also write the segmentation figure")
    p.add_argument("--resume", metavar="RESULT.json",
                   help="go on from a previous result of the same files and seed for --iterations more")
    p.set_defaults(func=run)


def read_demonstrations(files: list[str], columns: list[str] | None):
    """Read every file's channels; the channel names must agree; at least MIN_ROWS data rows each."""
    from learning.tabular import read_numeric_csv

    names0 = None
    series = []
    for f in files:
        names, data = read_numeric_csv(f, columns=columns)
        if data.shape[0] < MIN_ROWS:
            raise ValueError(f"{f}: {data.shape[0]} data rows; segmentation needs at least {MIN_ROWS}")
        if names0 is None:
            names0 = names
        elif names != names0:
            raise ValueError(f"{f}: channels ({', '.join(names)}) differ from {files[0]} ({', '.join(names0)})")
        series.append(data)
    return names0, series


def run(args, config) -> int:
    from learning.textfiles import replaced_on_success
    from controller.learning_options import segmentation_choice
    from learning.segmentation import segment
    from learning.segmentation.models import model_named

    columns = [c.strip() for c in args.columns.split(",")] if args.columns else None
    if columns is not None and (not all(columns) or len(set(columns)) != len(columns)):
        raise ValueError(f"--columns: empty or repeated column name in {args.columns!r}")
    model, overrides = segmentation_choice(config, **segmentation_flags(args))
    out = Path(args.out)
    plot = Path(args.plot) if args.plot else None
    for target, flag in ((out, "--out"), (plot, "--plot")):
        if target is not None and not target.parent.is_dir():
            raise ValueError(f"{flag} {target}: folder {target.parent} does not exist")
    names, series = read_demonstrations(args.files, columns)
    resume = None
    if args.resume:
        from learning.textfiles import read_json

        try:
            resume = read_json(args.resume)
        except ValueError as e:     # names the file, and the line where the text is not UTF-8 or not JSON
            raise ValueError(f"--resume {e}") from None
        if not isinstance(resume, dict) or "chains" not in resume:
            raise ValueError(f"--resume {args.resume}: not a wmra segment result (no 'chains')")
        if resume.get("files") != list(args.files):
            raise ValueError(f"--resume {args.resume}: it segmented other files ({resume.get('files')})")
        if args.chains is None:
            overrides["chains"] = len(resume["chains"])
        if args.seed is None:
            overrides["seed"] = int(resume.get("seed", overrides["seed"]))
        if args.model is None and isinstance(resume.get("model"), str):
            model = resume["model"]
    settings = model_named(model).settings(config.settings.learning.rate_hz, **overrides)
    if model_named(model).still is not None:
        log.warning("segment: model %s leaves still samples out only where it knows the hand and the fingers "
                    "(wmra learn on demonstrations); these columns are segmented whole", model)
    log.info("segment: %d files, %d channels (%s), model %s, %d chains x %d iterations, seed %d, %s workers",
             len(series), len(names), ", ".join(names), model, settings.chains, settings.iterations, settings.seed,
             settings.workers or os.cpu_count())
    result = segment(series, settings, progress=log.info, resume=resume)
    result.files = list(args.files)
    content = result.to_json_dict()
    content["channels"] = names
    content["model"] = model
    # both files written to temporary files first, so that an error leaves nothing behind
    with replaced_on_success(out) as tmp_out, (replaced_on_success(plot) if plot is not None
                                                else contextlib.nullcontext()) as tmp_plot:
        if tmp_plot is not None:
            from learning.segmentation.plot import plot_segmentation
            plot_segmentation(series, result.labels, tmp_plot, titles=list(args.files), channel_names=names)
        tmp_out.write_text(json.dumps(content) + "\n")
    log.info("segment: %d primitives, log joint %.1f, log likelihood %.1f (chain %d); wrote %s%s",
             result.n_primitives, result.log_joint, result.log_likelihood, result.best_chain, out,
             f" and {plot}" if plot else "")
    if args.json:
        print(json.dumps({k: content[k] for k in ("files", "n_primitives", "log_likelihood", "log_joint",
                                                  "best_chain", "seed", "segments")}))
    return 0
