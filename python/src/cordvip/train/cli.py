"""`cordvip-train`: one command per run.

    cordvip-train synthetic-data --out D.zarr
    cordvip-train pretrain --data D.zarr --out runs/pre [--preset small] [--method cordvip]
    cordvip-train train    --data D.zarr --out runs/pol --pretrained runs/pre/encoder.pt
    cordvip-train export   --checkpoint runs/pol/checkpoint.pt --out bundle/
    cordvip-train reference --checkpoint runs/pol/checkpoint.pt --bundle bundle/ --out ref.json
    cordvip-train ddim-fixture --out ddim.json

Every size has a flag; a run whose sizes differ from its preset is recorded as preset "custom".
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from cordvip.train.bench import eager_inference_timing
from cordvip.train.config import METHODS, PRESETS, RunConfig, preset_configs
from cordvip.train.dataset.synthetic import write_synthetic_dataset
from cordvip.train.dataset.zarr_store import (
    DatasetError,
    read_hand_sampling_mode,
    read_scene_crop,
)
from cordvip.train.export import DEFAULT_OPSET, BundleError, export_bundle
from cordvip.train.reference import write_ddim_fixture, write_reference
from cordvip.train.workspace import CHECKPOINT_FILE, Workspace, load_checkpoint_payload

EXIT_USAGE = 64  # EX_USAGE: a bad flag, dataset or file, reported in one line


def int_list(text: str) -> tuple[int, ...]:
    return tuple(int(v) for v in text.split(",") if v)


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, type=Path, help="zarr dataset (authors' layout)")
    parser.add_argument("--out", required=True, type=Path, help="run folder")
    parser.add_argument("--method", choices=METHODS, default="cordvip")
    parser.add_argument("--preset", choices=PRESETS, default="small")
    parser.add_argument("--resume", action="store_true", help="continue OUT/checkpoint.pt")
    parser.add_argument("--seed", type=int, help="training seed (default: the authors' 42)")
    parser.add_argument("--device", help="cpu (default) or cuda")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    sizes = parser.add_argument_group("sizes (default: the preset's)")
    sizes.add_argument("--points", type=int, help="points per cloud, all clouds")
    sizes.add_argument("--hand-points", type=int)
    sizes.add_argument("--object-points", type=int)
    sizes.add_argument("--scene-points", type=int)
    sizes.add_argument("--pointnet-dim", type=int)
    sizes.add_argument("--state-embed-dim", type=int)
    sizes.add_argument("--attention-ff-dim", type=int)
    sizes.add_argument("--contact-head-hidden", type=int_list, help="e.g. 2048,1024,1024")
    sizes.add_argument("--coordination-head-hidden", type=int_list, help="e.g. 512,256,64")
    sizes.add_argument(
        "--down-dims", type=int_list, dest="unet_down_dims", help="e.g. 512,1024,2048"
    )
    sizes.add_argument("--n-action-steps", type=int)
    optim = parser.add_argument_group("optimisation (default: the preset's)")
    optim.add_argument("--steps", type=int, help="optimizer steps")
    optim.add_argument("--batch-size", type=int)
    optim.add_argument("--lr", type=float)
    optim.add_argument("--warmup-steps", type=int)
    optim.add_argument("--checkpoint-every", type=int)
    optim.add_argument("--val-ratio", type=float)
    parser.add_argument(
        "--hand-sampling-mode",
        choices=("fps", "fixed"),
        help="how the dataset's hand clouds were made (default: the dataset's record, else fps)",
    )


MODEL_FLAGS = (
    "hand_points", "object_points", "scene_points", "pointnet_dim", "state_embed_dim",
    "attention_ff_dim", "contact_head_hidden", "coordination_head_hidden", "unet_down_dims",
    "n_action_steps",
)  # fmt: skip
TRAIN_FLAGS = (
    "steps", "batch_size", "lr", "warmup_steps", "checkpoint_every", "val_ratio", "seed", "device",
)  # fmt: skip


def run_config_from_args(args: argparse.Namespace, stage: str) -> RunConfig:
    model, train = preset_configs(args.preset, stage)
    preset_model = dataclasses.replace(model)
    if args.points is not None:
        model.hand_points = model.object_points = model.scene_points = args.points
    model_overrides = {f: getattr(args, f) for f in MODEL_FLAGS if getattr(args, f) is not None}
    model = dataclasses.replace(model, method=args.method, **model_overrides)
    preset_model = dataclasses.replace(preset_model, method=args.method)
    train_overrides = {f: getattr(args, f) for f in TRAIN_FLAGS if getattr(args, f) is not None}
    train = dataclasses.replace(train, **train_overrides)
    if stage == "train":
        train.freeze_encoder = args.freeze_encoder
        train.freeze_frame_encoder = args.freeze_frame_encoder
    recorded = read_hand_sampling_mode(args.data)
    mode = args.hand_sampling_mode or recorded or "fps"
    if recorded is not None and mode != recorded:
        raise DatasetError(
            f"--hand-sampling-mode {mode}, but {args.data} records hand clouds made by {recorded}"
        )
    preset = args.preset if model == preset_model else "custom"
    return RunConfig(
        stage=stage,
        preset=preset,
        model=model,
        train=train,
        hand_sampling_mode=mode,
        scene_crop=read_scene_crop(args.data),
    )


def run_stage(args: argparse.Namespace, stage: str) -> None:
    pretrained = getattr(args, "pretrained", None)
    if args.resume:
        checkpoint = args.out / CHECKPOINT_FILE
        config = RunConfig.from_dict(load_checkpoint_payload(checkpoint)["config"])
        if args.device is not None:
            config.train.device = args.device
        workspace = Workspace(config, args.data, args.out, pretrained, resume=True)
    else:
        config = run_config_from_args(args, stage)
        workspace = Workspace(config, args.data, args.out, pretrained)
    history = workspace.run(progress=not args.no_progress)
    tail = history.train[-10:]
    print(f"{stage}: step {workspace.step}, last-10 mean loss {sum(tail) / len(tail):.5f}")
    print(f"artefacts in {args.out}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cordvip-train", description=__doc__.split("\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)

    pretrain = commands.add_parser("pretrain", help="contact + coordination encoder pretraining")
    add_run_arguments(pretrain)

    train = commands.add_parser("train", help="diffusion policy training")
    add_run_arguments(train)
    train.add_argument(
        "--pretrained",
        type=Path,
        help="encoder.pt of a pretraining run (for a method without one: of a policy run)",
    )
    train.add_argument("--freeze-encoder", action="store_true", help="train the U-Net only")
    train.add_argument(
        "--freeze-frame-encoder",
        action="store_true",
        help="keep the loaded PointNets and train window fusion + U-Net on their features,"
        " computed once per dataset frame (much cheaper per step; the authors fine-tune all)",
    )

    export = commands.add_parser("export", help="write the model bundle (ONNX + manifest)")
    export.add_argument("--checkpoint", required=True, type=Path)
    export.add_argument("--out", required=True, type=Path)
    export.add_argument("--opset", type=int, default=DEFAULT_OPSET)

    reference = commands.add_parser("reference", help="torch reference actions for parity tests")
    reference.add_argument("--checkpoint", required=True, type=Path)
    reference.add_argument("--bundle", required=True, type=Path)
    reference.add_argument("--out", required=True, type=Path)
    reference.add_argument("--seed", type=int, default=0)

    ddim = commands.add_parser("ddim-fixture", help="diffusers DDIM step-by-step outputs")
    ddim.add_argument("--out", required=True, type=Path)
    ddim.add_argument("--seed", type=int, default=0)
    ddim.add_argument("--cases", type=int, default=3)

    bench = commands.add_parser("bench", help="PyTorch eager inference timing (JSON on stdout)")
    bench.add_argument("--checkpoint", required=True, type=Path)
    bench.add_argument("--runs", type=int, default=20)
    bench.add_argument("--warmup", type=int, default=3)
    bench.add_argument("--threads", type=int, default=2, help="torch intra-op threads")
    bench.add_argument("--seed", type=int, default=0)

    synthetic = commands.add_parser("synthetic-data", help="a small synthetic dataset")
    synthetic.add_argument("--out", required=True, type=Path)
    synthetic.add_argument("--episodes", type=int, default=10)
    synthetic.add_argument("--frames", type=int, default=100, help="frames per episode")
    synthetic.add_argument("--points", type=int, default=1024)
    synthetic.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command in ("pretrain", "train"):
            run_stage(args, args.command)
        elif args.command == "export":
            report = export_bundle(args.checkpoint, args.out, args.opset)
            print(f"bundle written to {args.out}; onnxruntime vs torch max abs error:")
            print(json.dumps(report, indent=2))
        elif args.command == "reference":
            fixture = write_reference(args.checkpoint, args.bundle, args.out, args.seed)
            print(
                f"reference for {fixture['model_id']} written to {args.out}"
                f" (onnxruntime pipeline max abs err {fixture['onnxruntime_max_abs_err']:.2e})"
            )
        elif args.command == "bench":
            timing = eager_inference_timing(
                args.checkpoint, args.runs, args.warmup, args.threads, args.seed
            )
            print(json.dumps(timing))
        elif args.command == "ddim-fixture":
            write_ddim_fixture(args.out, args.seed, args.cases)
            print(f"DDIM fixture written to {args.out}")
        else:
            write_synthetic_dataset(args.out, args.episodes, args.frames, args.points, args.seed)
            print(f"synthetic dataset written to {args.out}")
    except (DatasetError, BundleError, ValueError, FileNotFoundError) as err:
        print(f"cordvip-train {args.command}: {err}", file=sys.stderr)
        return EXIT_USAGE
    return 0


if __name__ == "__main__":
    sys.exit(main())
