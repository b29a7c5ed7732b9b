"""Command line: ``python -m learn train|evaluate|export-features|headroom|diagnose|ablate|report|replot``, with the
policy subcommands of :mod:`learn.cli.policy`, the comparisons of :mod:`learn.cli.compare` and the study's steps of
:mod:`learn.cli.study`.

Each subcommand builds a config and calls one library function. User mistakes print one line,
``error: ...``, to stderr and exit with status 2; other exceptions are bugs and keep their
traceback.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from sonarsim import __version__
from sonarsim.core import argtypes
from sonarsim.core.atomic import check_output_path
from sonarsim.core.errors import run_command

from learn.cli.base import LIBRARY_FLAGS, ConfigFlag, OneLineErrorParser, add_config_flags, config_kwargs, fields_as_flags
from learn.cli.compare import COMPARE_COMMANDS, add_compare_commands, run_compare_command
from learn.core.config import INPUT_TRANSFORMS, AugmentConfig, EncoderArch, EncoderConfig, Fusion, ModelConfig, ModelKind, TrainConfig
from learn.dataset.store import SPLITS
from sonarsim.core.errors import ConfigError
from learn.cli.policy import POLICY_COMMANDS, add_policy_commands, run_policy_command
from learn.core.runtime import default_device
from learn.cli.study import STUDY_COMMANDS, add_study_commands, run_study_command

__all__ = ["build_parser", "main"]

TRAIN_CONVERGENCE_FLAGS: tuple[ConfigFlag, ...] = (
    ConfigFlag("--patience", "patience_epochs", type=argtypes.positive_int, metavar="EPOCHS",
               help="early stopping: stop after this many epochs without a val balanced-accuracy rise above "
                    "--min-delta, keeping the best epoch (absent: run every epoch)"),
    ConfigFlag("--min-delta", "min_delta", type=argtypes.finite_float,
               help="early stopping: smallest rise of the val balanced accuracy that counts"),
    ConfigFlag("--min-epochs", "min_epochs", type=argtypes.non_negative_int, metavar="EPOCHS",
               help="early stopping: never stop on a plateau before this many epochs (default 0)"),
    ConfigFlag("--resume", "resume"),
    ConfigFlag("--class-balanced-loss", "class_balanced_loss"),
    ConfigFlag("--train-split", "train_split", type=str, choices=("train", "train-fit")),
    ConfigFlag("--no-test-eval", "evaluate_test",
               help="do not score the finished model on the test split (its sidecar's test_accuracy is null)"),
    ConfigFlag("--train-targets", "train_targets", type=argtypes.positive_int, metavar="N",
               help="learn from a seeded subset of N targets of the train split (a training-set-size curve; "
                    "absent: all of it); validation keeps its whole split"),
    ConfigFlag("--train-subset-seed", "train_subset_seed", type=argtypes.seed,
               help="seed of the --train-targets subset (nested: a smaller N is a part of a larger one)"),
)
"""train's flags of early stopping, resumption and the policy holdout, each setting one
:class:`learn.core.config.TrainConfig` field (its default and docstring)."""

TRAIN_FIELD_FLAGS = {"epochs": "--epochs", "batch_size": "--batch-size", "lr": "--lr", "weight_decay": "--weight-decay",
                     "workers": "--workers", "save_dtype": "--save-dtype", "max_targets": "--max-targets",
                     "time_limit_s": "--time-limit"}
"""train's other flags that set one TrainConfig field: the field each names in an error, and its flag."""


def _model_list(text: str) -> tuple[str, ...]:
    kinds = [k.value for k in ModelKind]
    values = tuple(v.strip() for v in text.split(","))
    for value in values:
        if value not in kinds:
            raise argparse.ArgumentTypeError(f"unknown model {value!r} (choose from {', '.join(kinds)})")
    if len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"a model is named twice in {text!r}")
    return values


def _seed_list(text: str) -> tuple[int, ...]:
    values = tuple(argtypes.seed(v.strip()) for v in text.split(","))
    if len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"a seed is named twice in {text!r}")
    return values


def _int_tuple(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    return values


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m learn``."""
    formatter = argtypes.HelpFormatter
    parser = OneLineErrorParser(prog="python -m learn",
                     description="Multi-view sonar classifiers and view-selection policies: train, evaluate, export.",
                     formatter_class=formatter)
    parser.add_argument("--version", action="version", version=f"sonarsim {__version__} (learn)")
    commands = parser.add_subparsers(dest="command", required=True,
                                     metavar="{train,train-group,evaluate,export-features,headroom,diagnose,train-policy,evaluate-policy,"
                                             "ablate,report,replot,compare,summary,select-policy,"
                                             "policy-features,preregister}")

    _add_train_parser(commands, formatter)
    _add_train_group_parser(commands, formatter)

    evaluate = commands.add_parser("evaluate", help="accuracy and recall by number of views", formatter_class=formatter,
                                   description="Evaluate a checkpoint on every view subset of a split; prints a "
                                               "table and the confusion matrix, writes JSON and a PNG.")
    evaluate.add_argument("--checkpoint", required=True, help="checkpoint weights (.pt) or sidecar (.json)")
    evaluate.add_argument("--data", required=True, help="dataset store (Zarr directory)")
    evaluate.add_argument("--split", choices=list(SPLITS), default="test", help="split to evaluate")
    evaluate.add_argument("--views", default=None, help="view counts, e.g. 1..6, 2 or 1,3,6 (default: all)")
    evaluate.add_argument("--batch-size", type=argtypes.positive_int, default=64, help="targets per encoder batch")
    evaluate.add_argument("--json", type=argtypes.path_text, default=None,
                          help="output JSON (default: <checkpoint stem>.eval-<split>.json beside the checkpoint)")
    evaluate.add_argument("--fusion", choices=[f.value for f in Fusion], default=None,
                          help="sv only: fusion rule (default: the checkpoint's)")
    evaluate.add_argument("--device", default=default_device(), help="torch device")
    evaluate.add_argument("--seed", type=argtypes.seed, default=0, help="seed of random, numpy and torch (evaluation itself "
                          "is deterministic)")
    evaluate.add_argument("--no-progress", action="store_true", help="no progress bar")

    export = commands.add_parser("export-features", help="per-view features and per-subset predictions (.npz)",
                                 formatter_class=formatter,
                                 description="Write the table a CPU-only survey evaluation needs "
                                             "(layout: learn.classifiers.export_features).")
    export.add_argument("--checkpoint", required=True, help="checkpoint weights (.pt) or sidecar (.json)")
    export.add_argument("--data", required=True, help="dataset store (Zarr directory)")
    export.add_argument("--split", choices=list(SPLITS), default="test", help="split to export")
    export.add_argument("--out", type=argtypes.path_text, required=True, help="output .npz, e.g. assets/gmvatr-avg.test-features.npz")
    export.add_argument("--batch-size", type=argtypes.positive_int, default=64, help="targets per encoder batch")
    export.add_argument("--no-features", action="store_true", help="omit the per-view encoder features")
    export.add_argument("--no-subset-probs", action="store_true", help="omit the per-subset probabilities")
    export.add_argument("--device", default=default_device(), help="torch device")
    export.add_argument("--seed", type=argtypes.seed, default=0, help="seed of random, numpy and torch (export itself is "
                        "deterministic)")
    export.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_policy_commands(commands)
    add_compare_commands(commands)
    add_study_commands(commands)

    _add_headroom_parser(commands, formatter)
    _add_ablate_parser(commands, formatter)
    _add_diagnose_parser(commands, formatter)

    report = commands.add_parser("report", help="tables of a training run's test results (Markdown + JSON)",
                                 formatter_class=formatter,
                                 description="Gather RUN/seedS/ (scripts/train_classifiers.sh, "
                                             "scripts/train_policies.sh) into OUT/learning.md and OUT/learning.json: "
                                             "classifier accuracy by number of views and policies, mean +- SD over "
                                             "seeds, beside the paper.")
    report.add_argument("--run", required=True, help="run folder holding seed0/, seed1/, ...")
    report.add_argument("--out", type=argtypes.path_text, default="results/reproduction", help="folder for learning.md and learning.json")

    replot = commands.add_parser("replot", help="draw training curves again from their CSV logs",
                                 formatter_class=formatter,
                                 description="Write NAME.train-curve.png beside each NAME.train-log.csv "
                                             "(classifier or V-QF logs), e.g. after a run without matplotlib.")
    replot.add_argument("logs", nargs="+", help="NAME.train-log.csv files")
    return parser


def _add_train_parser(commands, formatter) -> None:
    """The `train` subcommand (learn.classifiers.train)."""
    train = commands.add_parser("train", help="train one classifier", formatter_class=formatter,
                                description="Train one classifier; writes NAME.pt, NAME.json (provenance), "
                                            "NAME.train-log.csv and NAME.train-curve.png.")
    train.add_argument("--model", required=True, choices=[k.value for k in ModelKind], help="classifier to train")
    train.add_argument("--data", required=True, help="dataset store (Zarr directory)")
    train.add_argument("--out", type=argtypes.path_text, required=True, help="checkpoint weights file to write, e.g. assets/gmvatr-avg.pt")
    train.add_argument("--seed", type=argtypes.seed, default=TrainConfig.seed, help="seed of random, numpy and torch")
    _add_training_flags(train)


def _add_train_group_parser(commands, formatter) -> None:
    """The `train-group` subcommand (learn.classifiers.train_group)."""
    group = commands.add_parser(
        "train-group", help="train every (model, seed) in one process", formatter_class=formatter,
        description="Train several classifiers in one process, their steps in turn on one device, the store read "
                    "once (learn.classifiers.train_group); writes OUT_DIR/seedS/classifiers/MODEL.pt and the sidecars "
                    "`learn train` writes. A finished run (its .json exists) is skipped; with --resume an "
                    "unfinished one continues from its last epoch.")
    group.add_argument("--models", type=_model_list, required=True, metavar="MODEL,...",
                       help=f"classifiers to train, comma separated ({', '.join(k.value for k in ModelKind)})")
    group.add_argument("--seeds", type=_seed_list, required=True, metavar="SEED,...",
                       help="training seeds, comma separated; every model trains once per seed")
    group.add_argument("--data", required=True, help="dataset store (Zarr directory)")
    group.add_argument("--out-dir", type=argtypes.path_text, required=True,
                       help="folder of the runs: OUT_DIR/seedS/classifiers/MODEL.pt")
    _add_training_flags(group)


def _add_training_flags(train: argparse.ArgumentParser) -> None:
    """The flags of one run that `train` and `train-group` share (a TrainConfig's fields)."""
    defaults = TrainConfig(data_path="", out_path="")
    encoder_defaults = EncoderConfig()
    model_defaults = ModelConfig()
    augment_defaults = AugmentConfig()
    train.add_argument("--epochs", type=argtypes.positive_int, default=defaults.epochs, help="passes over the training split")
    train.add_argument("--time-limit", type=argtypes.finite_float, default=None, metavar="SECONDS",
                       help="stop after the epoch that ends past this wall time, keeping the best epoch so far")
    train.add_argument("--batch-size", type=argtypes.positive_int, default=defaults.batch_size, help="targets per step (all views each)")
    train.add_argument("--lr", type=argtypes.positive_float, default=defaults.lr, help="AdamW learning rate")
    train.add_argument("--weight-decay", type=argtypes.finite_float, default=defaults.weight_decay, help="AdamW weight decay")
    train.add_argument("--constant-lr", action="store_true", help="no cosine decay of the learning rate")
    train.add_argument("--device", default=default_device(), help="torch device")
    train.add_argument("--encoder", choices=[a.value for a in EncoderArch], default=encoder_defaults.arch.value,
                       help="view encoder backbone")
    train.add_argument("--encoder-widths", type=_int_tuple, default=encoder_defaults.stage_widths,
                       help="compact encoder: channels per stage, comma separated")
    train.add_argument("--encoder-blocks", type=_int_tuple, default=encoder_defaults.stage_blocks,
                       help="compact encoder: BasicBlocks per stage, comma separated")
    train.add_argument("--input-transform", choices=list(INPUT_TRANSFORMS), default=encoder_defaults.input_transform,
                       help="what the encoder sees before per-image standardisation: dB against the noise-equivalent "
                            "level, log1p (the shipped checkpoints') or linear intensity")
    train.add_argument("--weights", default=None, help="weights file to initialise the encoder")
    train.add_argument("--knn-k", type=int, default=model_defaults.knn_k, help="view-gcn: neighbours on the angle ring")
    train.add_argument("--fusion", choices=[f.value for f in Fusion], default=model_defaults.fusion.value,
                       help="sv: default fusion stored in the checkpoint")
    train.add_argument("--dropout", type=argtypes.finite_float, default=model_defaults.dropout, help="dropout before the last layer")
    train.add_argument("--augment-ops", type=int, default=augment_defaults.num_ops,
                       help="RandAugment operations per view (0 disables)")
    train.add_argument("--augment-magnitude", type=argtypes.finite_float, default=augment_defaults.magnitude,
                       help="RandAugment magnitude in [0, 1]")
    train.add_argument("--workers", type=argtypes.non_negative_int, default=defaults.workers, help="DataLoader worker processes")
    train.add_argument("--no-preload", action="store_true", help="read images per target instead of preloading")
    train.add_argument("--no-mixed-precision", action="store_true", help="train in float32 on CUDA too")
    train.add_argument("--amp", action="store_true",
                       help="mixed precision in bfloat16 (no gradient scaler) instead of float16; CUDA only")
    train.add_argument("--channels-last", action="store_true",
                       help="channels-last memory layout for the encoder (faster convolutions on CUDA tensor cores)")
    train.add_argument("--save-dtype", choices=["float16", "float32"], default=defaults.save_dtype,
                       help="precision of the saved weights")
    train.add_argument("--cpt-split", choices=["train", "val"], default=defaults.cpt_split,
                       help="imvp: split whose predictions fit the Bayes net")
    train.add_argument("--max-targets", type=argtypes.positive_int, default=None, help="at most this many targets per split (debug)")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_flags(train, TrainConfig, TRAIN_CONVERGENCE_FLAGS)


def _add_headroom_parser(commands, formatter) -> None:
    """The `headroom` subcommand (learn.analysis.headroom)."""
    headroom = commands.add_parser("headroom", help="how much the second view's choice can matter (JSON)",
                                   formatter_class=formatter,
                                   description="Accuracy after a second view chosen by random, the best fixed "
                                               "offset, a probe on the first view's features and the label oracle, "
                                               "over the episodes whose first view is wrong (learn.analysis.headroom).")
    headroom.add_argument("--checkpoint", required=True, help="classifier weights (.pt) or sidecar (.json)")
    source = headroom.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", help="dataset store (Zarr directory)")
    source.add_argument("--features", help="the checkpoint's feature table of one split (.npz from export-features, "
                                           "with encoder features), instead of --data and --split")
    headroom.add_argument("--split", choices=list(SPLITS), default="val",
                          help="split of --data (model decisions: val only)")
    headroom.add_argument("--json", type=argtypes.path_text, required=True, help="output JSON, e.g. results/headroom/headroom.json")
    headroom.add_argument("--batch-size", type=argtypes.positive_int, default=64, help="targets per encoder batch")
    headroom.add_argument("--device", default=default_device(), help="torch device")
    headroom.add_argument("--seed", type=argtypes.seed, default=0, help="seed of the probe's cross-validation folds")
    headroom.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_ablate_parser(commands, formatter) -> None:
    """The `ablate` subcommand (learn.analysis.ablate)."""
    ablate = commands.add_parser("ablate", help="single-view accuracy with shadows or highlights replaced by seabed (JSON)",
                                 formatter_class=formatter,
                                 description="Classify every view of a split alone as it is, with its shadow pixels and "
                                             "with its highlight pixels replaced by draws from its own seabed pixels "
                                             "(learn.analysis.ablate).")
    ablate.add_argument("--checkpoint", required=True, help="classifier weights (.pt) or sidecar (.json)")
    ablate.add_argument("--data", required=True, help="dataset store (Zarr directory, with per-pixel labels)")
    ablate.add_argument("--split", choices=list(SPLITS), default="val", help="split to classify (model decisions: val)")
    ablate.add_argument("--out", required=True, help="output JSON, e.g. results/physics/ablation.json")
    ablate.add_argument("--batch-size", type=argtypes.positive_int, default=64, help="targets per encoder batch")
    ablate.add_argument("--device", default=default_device(), help="torch device")
    ablate.add_argument("--seed", type=argtypes.seed, default=0, help="seed of the replacement draws")
    ablate.add_argument("--no-progress", action="store_true", help="no progress bar")


def _ablate(args: argparse.Namespace) -> None:
    from sonarsim.core.atomic import atomic_write_json
    from sonarsim.core.provenance import provenance_record

    from learn.analysis.ablate import ablation_report, format_ablation

    path = check_output_path(args.out, what="--out")
    result = ablation_report(args.checkpoint, args.data, split=args.split, seed=args.seed, device=args.device,
                             batch_size=args.batch_size, progress=not args.no_progress)
    result.update(provenance_record(device=str(args.device), argv=sys.argv))
    atomic_write_json(path, result)
    print(format_ablation(result))
    print(f"wrote {path}")


def _add_diagnose_parser(commands, formatter) -> None:
    """The `diagnose` subcommand (learn.analysis.diagnose)."""
    diagnose = commands.add_parser(
        "diagnose", help="what choosing the side can be worth, before any policy (JSON)", formatter_class=formatter,
        description="Render every target of a split again with independent speckle-and-motion draws (the scene "
                    "fixed), classify every view and pair with the frozen classifier, and write the oracle, "
                    "class+pose and label-free choosers' gains, the variance split of single-view correctness and "
                    "the V-QF - RAND2 ceiling (learn.analysis.diagnostic; docs/diagnostic.md).")
    diagnose.add_argument("--checkpoint", required=True, help="classifier weights (.pt) or sidecar (.json)")
    diagnose.add_argument("--data", required=True, help="the dataset store it was trained on (Zarr directory)")
    diagnose.add_argument("--split", choices=list(SPLITS), default="val", help="split (model decisions: val only)")
    diagnose.add_argument("--draws", type=argtypes.positive_int, default=4,
                          help="speckle-and-motion draws per heading (>= 2; draw 0 is the store's own)")
    diagnose.add_argument("--out", default="results/diagnostic/diagnostic.json", help="output JSON")
    diagnose.add_argument("--view-count", type=argtypes.positive_float, default=None,
                          help="the policy's average views per episode for the ceiling (default: vqf_average_views "
                               "of --summary)")
    diagnose.add_argument("--summary", default="results/reproduction/summary.json", help="summary JSON read for --view-count")
    diagnose.add_argument("--work", default=None, help="folder of the per-batch feature files that a restarted run "
                                                       "reuses (default: OUT with .parts for .json)")
    diagnose.add_argument("--max-targets", type=argtypes.positive_int, default=None,
                          help="only the first this many targets of the split (tiny runs)")
    diagnose.add_argument("--batch-targets", type=argtypes.positive_int, default=None,
                          help="targets rendered per launch (default: about 1536 views on CUDA, 96 on the CPU)")
    diagnose.add_argument("--resamples", type=argtypes.positive_int, default=2000,
                          help="bootstrap resamples over targets (>= 100)")
    diagnose.add_argument("--device", default=default_device(), help="torch device; rendering runs on it too")
    diagnose.add_argument("--seed", type=argtypes.seed, default=0, help="seed of the folds and the bootstrap")
    diagnose.add_argument("--no-progress", action="store_true", help="no progress bar")


def _diagnose(args: argparse.Namespace) -> None:
    from sonarsim.core.atomic import atomic_write_json
    from sonarsim.core.provenance import provenance_record

    from learn.classifiers.checkpoint import device_description
    from learn.analysis.diagnose import default_view_count, diagnose, format_diagnostic
    from learn.core.runtime import resolve_device

    path = check_output_path(args.out, what="--out")
    if args.draws < 2:
        raise ConfigError(f"--draws must be >= 2 (got {args.draws}): the heading oracle needs held-out draws")
    if args.view_count is not None and args.view_count < 1:
        raise ConfigError(f"--view-count must be >= 1 (got {args.view_count}): average views per episode")
    if args.resamples < 100:
        raise ConfigError(f"--resamples must be >= 100 (got {args.resamples})")
    from learn.cli.compare import check_resamples
    from learn.dataset.store import read_store_info
    from learn.core.limits import check_diagnostic_job

    check_resamples(args.resamples)
    info = read_store_info(args.data)
    check_diagnostic_job(target_count=min(info.target_count, args.max_targets or info.target_count),
                         view_count=info.view_count, draws=args.draws,
                         device_kind="cuda" if str(args.device).startswith("cuda") else "cpu")
    view_count = args.view_count
    if view_count is None:
        try:
            view_count = default_view_count(args.summary)
        except ConfigError as exc:
            raise ConfigError(f"{exc}; pass --view-count V, or --summary FILE with that key") from None
    stem = path.name.removesuffix(".json")
    work = Path(args.work) if args.work else path.with_name(stem + ".parts")
    arrays = check_output_path(path.with_name(stem + ".arrays.npz"), what="the arrays beside --out")
    result = diagnose(args.checkpoint, args.data, split=args.split, draws=args.draws, view_count=view_count,
                      device=args.device, seed=args.seed, work=work, max_targets=args.max_targets,
                      batch_targets=args.batch_targets, resamples=args.resamples, progress=not args.no_progress,
                      arrays=arrays)
    result["config"]["view_count_source"] = "--view-count" if args.view_count is not None else str(args.summary)
    result["provenance"] = provenance_record(device=device_description(resolve_device(args.device)), argv=sys.argv)
    result["arrays"] = str(arrays)
    atomic_write_json(path, result)
    print(format_diagnostic(result))
    print(f"wrote {path} and {arrays}")


def _check_training_args(args: argparse.Namespace) -> None:
    """Refusals of the shared training flags that need the store (size, memory) or each other."""
    from sonarsim.core.limits import check_worker_processes

    from learn.dataset.store import read_store_info
    from learn.core.limits import check_model_memory, check_training_size

    if args.amp and args.no_mixed_precision:
        raise ConfigError("--amp (bfloat16 mixed precision) contradicts --no-mixed-precision; give one of them")
    check_worker_processes(args.workers, "--workers")
    info = read_store_info(args.data)
    if args.time_limit is None:  # a time limit bounds the run itself
        check_training_size(epochs=args.epochs, target_count=min(info.target_count, args.max_targets or info.target_count),
                            view_count=info.view_count)
    try:
        check_model_memory(_encoder_config(args), batch_views=args.batch_size * info.view_count,
                           image_shape=info.image_shape, device=args.device, augment_ops=args.augment_ops)
    except ConfigError as error:
        raise ConfigError(str(error).replace("encoder stage_widths", "--encoder-widths")
                          .replace("x stage_blocks", "x --encoder-blocks").replace("augment num_ops", "--augment-ops")
                          .replace("batch_views", "--batch-size x views")) from None


def _encoder_config(args: argparse.Namespace) -> EncoderConfig:
    return EncoderConfig(arch=EncoderArch(args.encoder), stage_widths=args.encoder_widths,
                         stage_blocks=args.encoder_blocks, input_transform=args.input_transform)


def _training_config(args: argparse.Namespace, *, kind: str, seed: int, out: str) -> TrainConfig:
    """One run's config from the shared training flags."""
    model = ModelConfig(kind=ModelKind(kind), encoder=_encoder_config(args), knn_k=args.knn_k,
                        fusion=Fusion(args.fusion), dropout=args.dropout)
    augment = AugmentConfig(enabled=args.augment_ops > 0, num_ops=args.augment_ops, magnitude=args.augment_magnitude)
    try:
        return TrainConfig(
            data_path=args.data, out_path=out, model=model, augment=augment, epochs=args.epochs,
            batch_size=args.batch_size, lr=args.lr, weight_decay=args.weight_decay,
            cosine_schedule=not args.constant_lr,
            mixed_precision=not args.no_mixed_precision, autocast_dtype="bfloat16" if args.amp else "float16",
            channels_last=args.channels_last, seed=seed, device=args.device, workers=args.workers,
            preload=not args.no_preload, save_dtype=args.save_dtype, encoder_weights=args.weights,
            cpt_split=args.cpt_split, max_targets=args.max_targets, time_limit_s=args.time_limit,
            progress=not args.no_progress, **config_kwargs(args, TRAIN_CONVERGENCE_FLAGS))
    except ConfigError as error:
        raise ConfigError(fields_as_flags(str(error), {**TRAIN_FIELD_FLAGS, **{
            spec.field: spec.flag for spec in TRAIN_CONVERGENCE_FLAGS}})) from None


def _train(args: argparse.Namespace) -> None:
    from learn.classifiers.checkpoint import CHECKPOINT_COMPANIONS
    from learn.classifiers.train import train

    if not args.out.endswith(".pt"):
        raise ConfigError(f"--out must name a .pt weights file (got {args.out})")
    check_output_path(args.out, what="--out", companions=CHECKPOINT_COMPANIONS + (".resume.pt",))
    _check_training_args(args)
    path = train(_training_config(args, kind=args.model, seed=args.seed, out=args.out))
    print(f"wrote {path} and {path.with_suffix('.json').name}")


def _train_group(args: argparse.Namespace) -> None:
    from learn.classifiers.checkpoint import CHECKPOINT_COMPANIONS
    from learn.classifiers.train_group import train_group

    outs = {(model, seed): str(Path(args.out_dir) / f"seed{seed}" / "classifiers" / f"{model}.pt")
            for seed in args.seeds for model in args.models}
    for out in outs.values():
        check_output_path(out, what="--out-dir", companions=CHECKPOINT_COMPANIONS + (".resume.pt",))
    _check_training_args(args)
    configs = [_training_config(args, kind=model, seed=seed, out=out) for (model, seed), out in outs.items()]
    for path in train_group(configs):
        print(f"wrote {path} and {path.with_suffix('.json').name}")


def _evaluate(args: argparse.Namespace) -> None:
    from learn.classifiers.evaluate import evaluate_checkpoint, format_report
    from learn.core.runtime import seed_everything

    seed_everything(args.seed)
    checkpoint = Path(args.checkpoint)
    check_output_path(args.json or checkpoint.with_name(f"{checkpoint.stem}.eval-{args.split}.json"),
                      what="--json" if args.json else "the default --json (beside the checkpoint)",
                      companions=(".confusion.png",))
    result = evaluate_checkpoint(args.checkpoint, args.data, args.split, views=args.views, batch_size=args.batch_size,
                                 device=args.device, json_path=args.json, fusion=args.fusion,
                                 progress=not args.no_progress)
    print(format_report(result))
    print(f"wrote {result['json_path']} and {result['png_path']}")


def _export(args: argparse.Namespace) -> None:
    from learn.classifiers.export_features import export_features
    from learn.core.runtime import seed_everything

    seed_everything(args.seed)
    check_output_path(args.out, what="--out")
    path = export_features(args.checkpoint, args.data, args.out, split=args.split, device=args.device,
                           batch_size=args.batch_size, include_features=not args.no_features,
                           include_subset_probs=not args.no_subset_probs, progress=not args.no_progress)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")


def _headroom(args: argparse.Namespace) -> None:
    from sonarsim.core.atomic import atomic_write_json
    from sonarsim.core.provenance import provenance_record

    from learn.analysis.headroom import format_headroom, headroom_report

    path = check_output_path(args.json, what="--json")
    result = headroom_report(args.checkpoint, args.data, features=args.features, split=args.split, device=args.device,
                             batch_size=args.batch_size, seed=args.seed, progress=not args.no_progress)
    result.update(provenance_record(device=str(args.device), argv=sys.argv))
    atomic_write_json(path, result)
    print(format_headroom(result))
    print(f"wrote {path}")


def _report(args: argparse.Namespace) -> None:
    from learn.analysis.report import write_report

    command = f"python -m learn report --run {args.run} --out {args.out}"
    check_output_path(Path(args.out) / "learning.md", what="--out")
    for path in write_report(args.run, args.out, command=command):
        print(f"wrote {path}")


def _replot(args: argparse.Namespace) -> None:
    from learn.analysis.report import replot_training_curve

    for log in args.logs:
        check_output_path(Path(log).with_name(Path(log).name.removesuffix(".train-log.csv") + ".train-curve.png"))
    for log in args.logs:
        print(f"wrote {replot_training_curve(log)}")


_COMMANDS = {"train": _train, "train-group": _train_group, "evaluate": _evaluate, "export-features": _export, "headroom": _headroom,
             "diagnose": _diagnose, "ablate": _ablate, "report": _report, "replot": _replot}


def console_main() -> None:
    """The console script: :func:`main` under :func:`sonarsim.core.interrupt.run_main` (Ctrl-C at any
    moment: one line, exit 130)."""
    from sonarsim.core.interrupt import run_main

    run_main(main)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (2 for user mistakes)."""
    # torch_geometric scripts a few helpers at import; torch now warns about that on every run.
    warnings.filterwarnings("ignore", message=r".*torch\.jit\.script.*deprecated", category=FutureWarning)
    args = build_parser().parse_args(argv)
    if args.command in POLICY_COMMANDS:
        return run_policy_command(args)
    if args.command in COMPARE_COMMANDS:
        return run_compare_command(args)
    if args.command in STUDY_COMMANDS:
        return run_study_command(args)
    return run_command(_COMMANDS[args.command], args, flags=LIBRARY_FLAGS)
