"""``venibot train``: train semi-ResNeXt-Unet (mean teacher) or a baseline on a dataset file.

Single process::

    venibot train --data data/sim.npz --method mean_teacher --sup-budget 600 --budget 600 --out runs/mt

Distributed (DDP, gloo on CPU / nccl on GPU)::

    torchrun --standalone --nproc_per_node 2 -m app train --data ... --out runs/mt_ddp
    venibot train --nproc 2 ...        # the same, launched for you
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

#: ``app.segmentation.augment.AUGMENTATIONS`` keys, spelled out so the parser needs no torch (tested).
AUGMENT_CHOICES = ("paper", "robust")

#: ``app.segmentation.training.SELECT_CHOICES``, spelled out likewise (tested).
SELECT_CHOICES = ("dice", "frame_dice")

METHODS = ("supervised", "mean_teacher", "pseudo_label", "pi_model", "temporal_ensemble")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("train", help="train the segmentation network (mean teacher or a baseline)")
    p.add_argument(
        "--data",
        required=True,
        nargs="+",
        help="dataset .npz (venibot dataset simulate/phantom/import); several are pooled",
    )
    p.add_argument("--method", choices=METHODS, default="mean_teacher", help="training method (default mean_teacher)")
    p.add_argument("--budget", type=int, required=True, help="iterations (optimizer steps) of --method")
    p.add_argument(
        "--sup-budget", type=int, default=None, help="iterations of the supervised initialisation (semi methods)"
    )
    p.add_argument("--init", default=None, help="start from these weights (safetensors) instead of a supervised run")
    p.add_argument("--init-role", default=None, help="role to take from --init (default: its primary)")
    p.add_argument("--out", required=True, help="output folder (checkpoint, CSV logs, final.safetensors)")
    p.add_argument("--val", default=None, help="validation dataset .npz (default: the labeled training frames)")
    p.add_argument("--test", default=None, help="test dataset .npz scored at the end (test_metrics.json)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt if present")
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda, cuda:1)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch-size", type=int, default=8, help="labeled images per step (default 8)")
    p.add_argument("--unlabeled-batch-size", type=int, default=8, help="unlabeled images per step (default 8)")
    p.add_argument("--switch-iter", type=int, default=None, help="supervised: BCE -> focal at this iteration")
    p.add_argument("--switch-dsc", type=float, default=None, help="supervised: or once validation DSC reaches this")
    p.add_argument("--eval-every", type=int, default=100, help="validate every N iterations (default 100)")
    p.add_argument("--checkpoint-every", type=int, default=50, help="checkpoint every N iterations (default 50)")
    p.add_argument(
        "--lr-focal",
        type=float,
        default=5e-4,
        help="Adam lr of the focal phase and of the semi-supervised methods (default 5e-4, the issue's)",
    )
    p.add_argument(
        "--anneal-iters",
        type=int,
        default=0,
        help="cosine-anneal that lr to 1%% over the last N iterations (default 0: constant, the paper's)",
    )
    p.add_argument(
        "--augment",
        choices=AUGMENT_CHOICES,
        default="paper",
        help="augmentation set: paper (Table II, default) or robust (wider gain, speckle blur)",
    )
    p.add_argument(
        "--detect-weight",
        type=float,
        default=0.0,
        help="add this weight times a frame-level detection loss (vein or not, from the highest "
        "logit) to the focal term on labeled frames (default 0: the paper's loss)",
    )
    p.add_argument(
        "--select",
        choices=SELECT_CHOICES,
        default="dice",
        help="validation score that picks the kept iteration and role: dice (over vein frames, default) "
        "or frame_dice (over all frames, a false positive on a vein-free frame scoring 0)",
    )
    p.add_argument(
        "--hard-fraction",
        type=float,
        default=0.0,
        help="share of each labeled batch drawn in proportion to the frame's last detection loss "
        "(hard-example sampling; default 0: uniform, the paper's)",
    )
    p.add_argument(
        "--rampup-iters",
        type=int,
        default=0,
        help="semi-supervised methods: ramp the semi-supervised weight up over the first N iterations "
        "(Laine & Aila's exp(-5(1-t)^2); default 0: the paper's constant weight)",
    )
    p.add_argument("--ema-alpha", type=float, default=0.99, help="mean teacher EMA alpha (default 0.99)")
    p.add_argument("--lambda1", type=float, default=1.0, help="weight of the supervised loss")
    p.add_argument("--lambda2", type=float, default=1.0, help="weight of the semi-supervised loss")
    p.add_argument("--no-bf16", action="store_true", help="train in float32 (no bfloat16 autocast / channels_last)")
    p.add_argument("--export", default=None, help="also write the kept model(s) to this safetensors file")
    p.add_argument("--fp16", action="store_true", help="--export in float16 if it costs <= 0.005 validation DSC")
    p.add_argument("--nproc", type=int, default=None, help="launch N DDP processes through torchrun")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _relaunch(nproc: int) -> int:
    argv = sys.argv[1:]
    cleaned, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a == "--nproc":
            skip = True
            continue
        if a.startswith("--nproc="):
            continue
        cleaned.append(a)
    # Drop global options before the sub-command name; keep everything after it.
    i = cleaned.index("train")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}", "-m", "app"]
    return subprocess.call(cmd + cleaned[i:])


def run(args: argparse.Namespace) -> int:
    from app.errors import ConfigError

    if args.nproc and "RANK" not in os.environ:
        if args.nproc < 1:
            raise ConfigError(f"--nproc must be >= 1, got {args.nproc}")
        return _relaunch(args.nproc)

    import numpy as np
    import torch

    from app.imaging.dataset import load_dataset
    from app.segmentation.training import Method, TrainData, init_distributed, train_method
    from app.segmentation.weights import read_weights

    if args.budget < 1:
        raise ConfigError(f"--budget must be >= 1 iteration, got {args.budget}")
    if args.threads is not None:
        if args.threads < 1:
            raise ConfigError(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    method = Method(args.method)
    if method.semi and args.init is None and not args.sup_budget:
        raise ConfigError(f"{method.value} starts from a supervised model: pass --init WEIGHTS or --sup-budget N")
    rank, world = init_distributed(args.device)
    device = args.device
    if device.startswith("cuda") and world > 1:
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', rank))}"

    sets = [load_dataset(path) for path in args.data]
    shapes = {s.frames.shape[1:] for s in sets}
    if len(shapes) > 1:
        raise ConfigError(f"--data files have different frame sizes {sorted(shapes)}; pool sets of one size")
    lab_f = np.concatenate([s.frames[s.labeled] for s in sets])
    lab_m = np.concatenate([s.masks[s.labeled] for s in sets])
    unl_f = np.concatenate([s.frames[~s.labeled] for s in sets])
    val_f = val_m = val_g = None
    if args.val:
        v = load_dataset(args.val)
        val_f, val_m, val_g = v.frames, v.masks, v.volunteer
    data = TrainData(lab_f, lab_m, unl_f, val_f, val_m, val_g)
    init_state = None
    if args.init:
        states, info = read_weights(args.init)
        role = args.init_role or info.primary
        if role not in states:
            raise ConfigError(f"--init {args.init} has no role {role!r}; it holds {list(info.roles)}")
        init_state = states[role]
    overrides = {
        "batch_size": args.batch_size,
        "unlabeled_batch_size": args.unlabeled_batch_size,
        "switch_iter": args.switch_iter,
        "switch_dsc": args.switch_dsc,
        "eval_every": args.eval_every,
        "checkpoint_every": args.checkpoint_every,
        "ema_alpha": args.ema_alpha,
        "lr_focal": args.lr_focal,
        "anneal_iters": args.anneal_iters,
        "augment": args.augment,
        "detect_weight": args.detect_weight,
        "select": args.select,
        "hard_fraction": args.hard_fraction,
        "rampup_iters": args.rampup_iters,
        "lambda1": args.lambda1,
        "lambda2": args.lambda2,
        "seed": args.seed,
        "bf16": not args.no_bf16,
    }
    try:
        result, sup = train_method(
            method,
            data,
            args.out,
            budget_iters=args.budget,
            sup_budget_iters=args.sup_budget,
            init_state=init_state,
            resume=args.resume,
            device=device,
            progress=not args.no_progress,
            config_overrides=overrides,
        )
    except ValueError as exc:  # TrainConfig validation
        raise ConfigError(f"bad training option: {exc}") from None
    if rank != 0:
        return 0
    report = {
        "method": method.value,
        "weights": result.weights_path,
        "primary": result.primary,
        "val": result.val,
        "iterations": result.iterations,
        "train_wall_s": round(result.wall_s, 1),
        "world_size": world,
        "param_checksums": result.param_checksums,
        "bf16": result.bf16,  # requested (no --no-bf16) and native on this CPU
        "step_time_s_median": _median_step_time(args.out, method.value, sup is not None),
        "peak_rss_mb": _peak_rss_mb(),
    }
    if sup is not None:
        report["supervised"] = {"weights": sup.weights_path, "val": sup.val, "train_wall_s": round(sup.wall_s, 1)}
    if args.test:
        report["test"] = _test(result, args.test, device)
        out_dir = os.path.dirname(result.weights_path) if result.weights_path else args.out
        with open(os.path.join(out_dir, "test_metrics.json"), "w") as f:
            json.dump(report["test"], f, indent=2, default=float)
    if args.export:
        report["export"] = _export(result, data, args, report.get("test"), device)
    print(json.dumps(report, indent=2, default=float))
    return 0


def _peak_rss_mb() -> float:
    import resource

    # ru_maxrss is in KiB on Linux: the peak resident memory of this process so far.
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)


def _median_step_time(out: str, method: str, nested: bool) -> float | None:
    import csv
    import statistics

    path = os.path.join(out, method, "train_log.csv") if nested else os.path.join(out, "train_log.csv")
    try:
        with open(path, newline="") as f:
            times = [float(r["step_time_s"]) for r in csv.DictReader(f)]
    except (OSError, KeyError, ValueError):
        return None
    return round(statistics.median(times), 4) if times else None


def _model(state):
    from app.segmentation.model import SemiResNeXtUnet

    m = SemiResNeXtUnet()
    m.load_state_dict(state)
    return m.eval()


def _test(result, test_path: str, device: str) -> dict:
    """Score every kept role on a test set: the paper's metrics plus vein-free false positives."""
    from app.imaging.dataset import load_dataset
    from app.segmentation.training import evaluate_model

    t = load_dataset(test_path)
    out = {"dataset": test_path, "frames": len(t)}
    for role, state in result.models.items():
        ev, _ = evaluate_model(_model(state), t.frames, t.masks, t.volunteer, device=device)
        o = ev.overall
        out[role] = {
            "dice": o.dice.mean,
            "dice_std": o.dice.std,
            "failure_rate": o.failure_rate,
            "centroid_error_detected_px": o.centroid_error_detected_px.mean,
            "centroid_error_px": o.centroid_error_px.mean,
            "false_positive_rate": o.false_positive_rate,
            "n_vein_frames": o.n_vein_frames,
            "n_vein_free_frames": o.n_vein_free_frames,
        }
    return out


def _export(result, data, args, test: dict | None, device: str) -> dict:
    """Write the kept model(s); in fp16 only when that costs <= 0.005 validation DSC."""
    from app.segmentation.training import evaluate_model
    from app.segmentation.weights import load_models, save_weights

    frames, masks, groups = data.validation()
    ordered = {result.primary: result.models[result.primary]}
    ordered.update({r: s for r, s in result.models.items() if r != result.primary})
    info = {"method": result.method.value, "val": result.val, "iterations": result.iterations,
            "data": args.data, "test": test, "command": " ".join(["venibot", *sys.argv[1:]])}  # fmt: skip
    decision = {"fp16_requested": bool(args.fp16)}
    fp16 = False
    if args.fp16:
        tmp = args.export + ".fp16-check.safetensors"
        save_weights(tmp, ordered, primary=result.primary, fp16=True)
        half = load_models(tmp)[result.primary]
        os.remove(tmp)
        d32 = evaluate_model(_model(result.models[result.primary]), frames, masks, groups, device=device)[0]
        d16 = evaluate_model(half, frames, masks, groups, device=device)[0]
        delta = float(d32.overall.dice.mean - d16.overall.dice.mean)
        fp16 = abs(delta) <= 0.005
        decision.update(val_dice_fp32=d32.overall.dice.mean, val_dice_fp16=d16.overall.dice.mean, delta=delta)
        del half
    decision["stored_dtype"] = "float16" if fp16 else "float32"
    info["export"] = decision
    save_weights(args.export, ordered, primary=result.primary, fp16=fp16, info=info)
    decision["path"] = args.export
    decision["size_bytes"] = os.path.getsize(args.export)
    return decision
