"""``venibot crossval``: the paper's 5-fold comparison of the six rows on a dataset file.

Example (the protocol on the simulated set)::

    venibot dataset simulate --out data/sim_cv.npz --volunteers 40 --frames 30 --labeled 10 --seed 0
    venibot crossval --data data/sim_cv.npz --sup-budget 300 --budget 150 --out runs/crossval \\
        --report docs/results/crossval.md --threads 1

Re-running the same command resumes: finished rows are skipped, unfinished trainings
continue from their checkpoints.
"""

from __future__ import annotations

import argparse
import math
import time

SEMI_METHODS = ("pseudo_label", "pi_model", "temporal_ensemble", "mean_teacher")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("crossval", help="5-fold cross-validation of mean teacher against the baselines")
    p.add_argument("--data", required=True, help="dataset .npz with 'labeled' volunteers (10 in the paper)")
    p.add_argument("--budget", type=int, required=True, help="iterations of each semi-supervised method")
    p.add_argument("--sup-budget", type=int, required=True, help="iterations of the fully supervised model")
    p.add_argument("--out", default="runs/crossval", help="working folder (checkpoints, per-fold results)")
    p.add_argument("--folds", default=None, help="comma-separated subset of folds, e.g. 1,3 (default all)")
    p.add_argument(
        "--n-folds", type=int, default=5,
        help="groups the labeled volunteers are split into (default 5, the paper's: 5 folds of 2)",
    )  # fmt: skip
    p.add_argument("--methods", default=None, help=f"comma-separated subset of {','.join(SEMI_METHODS)}")
    p.add_argument("--report", default=None, help="also write the Markdown tables here (CSV and PNG beside it)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-every", type=int, default=0, help="validate every N iterations (default: at the end)")
    p.add_argument(
        "--rampup-iters",
        type=int,
        default=0,
        help="ramp the semi-supervised weight up over the first N iterations of each semi-supervised "
        "method (Laine & Aila; default 0: the paper's constant weight)",
    )
    p.add_argument(
        "--lambda2",
        type=float,
        default=1.0,
        help="weight of each semi-supervised method's unlabeled-data term (default 1, the paper's; "
        "0 keeps everything else and drops that term: an ablation)",
    )
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def _int_list(text: str | None, what: str) -> list[int] | None:
    from app.errors import ConfigError

    if not text:
        return None
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"--{what} must be comma-separated integers, got {text!r}") from None


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    import torch

    from app.errors import ConfigError
    from app.imaging.dataset import load_dataset
    from app.segmentation.crossval import load_results, ordering_verdict, run_crossval, write_figure, write_tables
    from app.segmentation.training import Method

    if args.budget < 1 or args.sup_budget < 1:
        raise ConfigError(f"--budget and --sup-budget must be >= 1, got {args.budget} and {args.sup_budget}")
    if not (math.isfinite(args.lambda2) and args.lambda2 >= 0):
        raise ConfigError(f"--lambda2 must be a number >= 0, got {args.lambda2}")
    if args.n_folds < 2:
        raise ConfigError(f"--n-folds must be >= 2, got {args.n_folds}")
    if args.threads is not None:
        torch.set_num_threads(max(1, args.threads))
    methods = None
    if args.methods:
        names = [m.strip() for m in args.methods.split(",") if m.strip()]
        bad = [m for m in names if m not in SEMI_METHODS]
        if bad:
            raise ConfigError(f"--methods {bad} unknown; choose from {SEMI_METHODS}")
        methods = [Method(m) for m in names]
    ds = load_dataset(args.data)
    t0 = time.perf_counter()
    run_crossval(
        ds.frames, ds.masks, ds.volunteer, ds.labeled, args.out,
        budget_iters=args.budget, sup_budget_iters=args.sup_budget, folds=_int_list(args.folds, "folds"),
        methods=methods, seed=args.seed, device=args.device, progress=not args.no_progress,
        config_overrides={"eval_every": args.eval_every, "rampup_iters": args.rampup_iters,
                          "lambda2": args.lambda2},
        n_folds=args.n_folds,
    )  # fmt: skip
    wall = time.perf_counter() - t0
    results = load_results(args.out)
    out = Path(args.out)
    md = write_tables(results, out / "crossval.csv", out / "crossval.md")
    png = write_figure(out, ds.frames, ds.masks, ds.volunteer, ds.labeled, out / "crossval_examples.png",
                       n_folds=args.n_folds)  # fmt: skip
    verdict = ordering_verdict(results)
    if args.report:
        rep = Path(args.report)
        rep.parent.mkdir(parents=True, exist_ok=True)
        write_tables(results, rep.with_suffix(".csv"))
        if png is not None:
            write_figure(out, ds.frames, ds.masks, ds.volunteer, ds.labeled, rep.with_name(rep.stem + "_examples.png"),
                         n_folds=args.n_folds)  # fmt: skip
        rep.with_name(rep.stem + "_tables.md").write_text(md + "\n\nOrdering: " + verdict + "\n")
    print(md)
    print(f"\nordering: {verdict}\nwall time of this invocation: {wall:.0f} s")
    return 0
