"""The ``grasplog`` command: parses arguments, calls library functions, prints.

Exit codes (DESIGN.md §3): 0 success; 1 a negative result (diff out of tolerance, a
failed check); 2 unusable input or arguments; 3 partial success (``recover`` kept some
but not all messages). Errors print one line, never a traceback (set
``GRASPLOG_DEBUG=1`` to see one).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from grasplog import __version__
from grasplog.configs import shipped_configs
from grasplog.errors import GrasplogError, InputError

if TYPE_CHECKING:
    from grasplog.datasets.confusion import FusionFitReport
    from grasplog.datasets.quality import ClassesFitReport, QualityFitReport

__all__ = ["main"]

EXIT_OK = 0
EXIT_NEGATIVE = 1
EXIT_USAGE = 2
EXIT_PARTIAL = 3

Handler = Callable[[argparse.Namespace], int]


class _Parser(argparse.ArgumentParser):
    """argparse that exits 2 with one line (its default prints usage too)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"grasplog: error: {message} (see `{self.prog} --help`)\n")


def _add(sub: Any, name: str, help_text: str, example: str, handler: Handler) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        name,
        help=help_text,
        description=help_text,
        epilog=f"example:\n  {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.set_defaults(handler=handler)
    return p


def _config_args(p: argparse.ArgumentParser, *, segmenter: bool = True) -> None:
    p.add_argument(
        "--config",
        metavar="FILE",
        help="partial TOML pipeline config (see `grasplog config`), or a shipped one by name: "
        + ", ".join(shipped_configs()),
    )
    p.add_argument(
        "--set",
        dest="assignments",
        metavar="STAGE.PARAM=VALUE",
        action="append",
        default=[],
        help="override one parameter, TOML-typed (repeatable), e.g. --set refine.kernel_px=5",
    )
    if segmenter:
        p.add_argument(
            "--segmenter", metavar="NAME", help="learned (the default), classical or torchscript:PATH"
        )


def _resolve(args: argparse.Namespace, base: dict[str, Any] | None = None) -> Any:
    from grasplog.pipeline.config import apply_overrides

    return apply_overrides(
        base,
        config_file=args.config,
        assignments=args.assignments,
        segmenter=getattr(args, "segmenter", None),
    )


# --------------------------------------------------------------------------- handlers


def _cmd_info(args: argparse.Namespace) -> int:
    from grasplog.replay.info import describe_session

    print(describe_session(args.session, as_json=args.json))
    return EXIT_OK


def _cmd_recover(args: argparse.Namespace) -> int:
    from grasplog.replay.recover import recover_session

    report = recover_session(args.session, args.output)
    print(report.summary())
    return EXIT_OK if report.complete else EXIT_PARTIAL


def _cmd_config(args: argparse.Namespace) -> int:
    config = _resolve(args)
    print(config.to_toml(comments=not args.no_comments), end="")
    return EXIT_OK


def _cmd_plan(args: argparse.Namespace) -> int:
    from grasplog.pipeline.single import plan_frame

    result = plan_frame(
        rgb_path=args.rgb,
        depth_path=args.depth,
        camera_path=args.camera,
        config=_resolve(args),
        out_json=args.out,
        overlay_png=args.overlay,
    )
    if args.out is None:
        print(json.dumps(result, indent=2))
    else:
        n = len(result["objects"])
        print(f"{n} object(s), target {result['target_id']}; wrote {args.out}")
    if args.overlay:
        print(f"overlay: {args.overlay}")
    return EXIT_OK


def _cmd_record(args: argparse.Namespace) -> int:
    from grasplog.recorder.live import RecordOptions, record

    options = RecordOptions(
        output=Path(args.output),
        demo=args.demo,
        source=args.source,
        arm=args.arm,
        camera_mount=args.camera_mount,
        seed=args.seed,
        color_encoding=args.color_encoding,
        duration_s=args.duration_s,
        config=_resolve(args),
        show_progress=True,
    )
    report = record(options)
    print(report.summary())
    return EXIT_OK


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from grasplog.replay.calibrate import calibrate_session

    report = calibrate_session(args.session)
    print(report.summary())
    if args.output:
        Path(args.output).write_text(report.to_json(), encoding="utf-8")
        print(f"wrote {args.output}")
    return EXIT_OK


def _cmd_train(args: argparse.Namespace) -> int:
    if args.what in ("fusion", "quality", "classes"):
        return _train_fit(args)
    import dataclasses

    from grasplog.datasets.training import TrainOptions, init_checkpoint, train_segmenter
    from grasplog.pipeline.learned.model import ModelSpec

    if args.assignments:
        msg = "--set applies to `grasplog train fusion`, `quality` and `classes`; a segmenter's training options are flags (see `grasplog train --help`)"
        raise InputError(msg)

    if args.fine_channels < 0:
        msg = f"--fine-channels must be >= 0 (0 = no fine branch), got {args.fine_channels}; try 8"
        raise InputError(msg)
    if not 1 <= args.embed_layers <= 4:
        msg = f"--embed-layers must be in 1..4, got {args.embed_layers}; try 2"
        raise InputError(msg)
    if args.embed_layers != 1 and args.embed_channels == 0:
        msg = "--embed-layers shapes the embedding branch: add --embed-channels N (try 8)"
        raise InputError(msg)
    if args.embed_coords < 0:
        msg = f"--embed-coords must be >= 0 (0 = off), got {args.embed_coords}; try 16"
        raise InputError(msg)
    if args.embed_coords and args.embed_channels == 0 and args.init is None:
        msg = "--embed-coords adds coordinates to the embedding branch: add --embed-channels N (try 8)"
        raise InputError(msg)
    if args.embed_channels < 0:
        msg = f"--embed-channels must be >= 0 (0 = no embedding branch), got {args.embed_channels}; try 8"
        raise InputError(msg)
    if args.input_width < 64 or args.input_width % 32:
        msg = (
            f"--input-width must be a multiple of 32 and at least 64, got {args.input_width}; try 384 or 512"
        )
        raise InputError(msg)
    if args.fine_core and args.fine_channels == 0:
        msg = "--fine-core predicts the core in the fine branch: add --fine-channels N (try 8)"
        raise InputError(msg)
    if args.depth_scale is not None and not 0.001 <= args.depth_scale <= 1.0:
        msg = f"--depth-scale must be in [0.001, 1] m per unit of the depth channel, got {args.depth_scale}; try 0.1 (the default) or 0.02 for heaps of flat tools"
        raise InputError(msg)
    spec: ModelSpec | None = ModelSpec(
        **({} if args.depth_scale is None else {"depth_scale_m": args.depth_scale}),
        input_width=args.input_width,
        depth_feature=args.depth_feature,
        fine_channels=args.fine_channels,
        fine_core=args.fine_core,
        embed_channels=args.embed_channels,
        embed_layers=args.embed_layers,
        embed_coord_px=args.embed_coords if args.embed_channels else 0.0,  # with --init: set below
    )
    if args.init is not None:
        if (args.input_width, args.depth_feature) != (512, "plane"):
            msg = f"--init {args.init} brings its own network; drop --input-width and --depth-feature when fine-tuning"
            raise InputError(msg)
        # --fine-channels (and --fine-core) grow the init network by a fine branch,
        # --embed-channels by an embedding branch
        spec = None
        if args.fine_channels or args.embed_channels or args.embed_coords or args.depth_scale is not None:
            spec = init_checkpoint(args.init).spec
            if args.depth_scale is not None:
                spec = dataclasses.replace(spec, depth_scale_m=args.depth_scale)
            if args.fine_channels:
                spec = dataclasses.replace(spec, fine_channels=args.fine_channels, fine_core=args.fine_core)
            if args.embed_channels:
                spec = dataclasses.replace(
                    spec, embed_channels=args.embed_channels, embed_layers=args.embed_layers
                )
            if args.embed_coords:
                if not spec.has_embed:
                    msg = f"--embed-coords adds coordinates to an embedding branch, and {args.init} has none: add --embed-channels N (try 8)"
                    raise InputError(msg)
                spec = dataclasses.replace(spec, embed_coord_px=args.embed_coords)
    options = TrainOptions(
        spec=spec,
        init=args.init,
        learning_rate=args.learning_rate,
        output=Path(args.output),
        scenes=2000 if args.scenes is None else args.scenes,
        epochs=args.epochs,
        seed=args.seed,
        threads=2 if args.threads is None else args.threads,
        augment=not args.no_augment,
        replace_background=not args.no_background_replacement,
        instance_weights=args.instance_weights,
        class_weights=not args.no_class_weights,
        vary_camera=args.vary_camera,
        scale_augment=not args.no_scale_augment,
        scale_range=_scale_range(args.scale_range),
        contact_core=args.contact_core,
        center_weight=args.center_weight,
        embed_weight=args.embed_weight,
        embed_push_px=args.embed_push_px,
        crop_px=_crop(args.crop),
        batch_size=args.batch_size,
        presets=_train_presets(args.presets),
        show_progress=True,
        resume=args.resume,
    )
    partial = options.partial_path
    if partial.is_file() and not args.resume:
        print(
            f"note: {partial} (an interrupted run) will be overwritten; add --resume to continue it",
            file=sys.stderr,
        )
    elif args.resume and not partial.is_file():
        print(f"note: no {partial} to resume from; starting afresh", file=sys.stderr)
    try:
        report = train_segmenter(options)
    except KeyboardInterrupt:
        if partial.is_file():
            print(
                f"grasplog: interrupted; the run so far is in {partial}: add --resume to continue it",
                file=sys.stderr,
            )
            return 130
        raise
    print(report.summary())
    return EXIT_OK


def _scale_range(text: str | None) -> tuple[float, float]:
    """The ``--scale-range LOW,HIGH`` pair (TrainOptions checks the bounds)."""
    from grasplog.datasets.training import DEFAULT_SCALE_RANGE

    if text is None:
        return DEFAULT_SCALE_RANGE
    parts = text.split(",")
    try:
        low, high = (float(p) for p in parts)
    except ValueError:
        msg = f"--scale-range expects LOW,HIGH (two numbers), got {text!r}; for example 0.75,2.2"
        raise InputError(msg) from None
    return low, high


def _crop(text: str | None) -> tuple[int, int]:
    """The ``--crop W,H`` pair (TrainOptions checks the sizes)."""
    from grasplog.datasets.training import DEFAULT_CROP_PX

    if text is None:
        return DEFAULT_CROP_PX
    try:
        width, height = (int(p) for p in text.split(","))
    except ValueError:
        msg = f"--crop expects W,H (two whole numbers of input pixels), got {text!r}; for example 320,256"
        raise InputError(msg) from None
    return width, height


def _train_presets(text: str | None) -> tuple[str, ...]:
    """The ``--presets`` list (TrainOptions checks the names)."""
    from grasplog.datasets.training import TRAIN_PRESETS

    if text is None:
        return TRAIN_PRESETS
    return tuple(name.strip() for name in text.split(",") if name.strip())


def _train_fit(args: argparse.Namespace) -> int:
    """``grasplog train fusion``, ``quality`` and ``classes``: fits on a segmenter's output."""
    from grasplog.pipeline.registry import StageContext

    fit: Callable[..., FusionFitReport | QualityFitReport | ClassesFitReport]
    if args.what == "fusion":
        from grasplog.datasets.confusion import fit_fusion_table

        fit, scenes = fit_fusion_table, 1200
    elif args.what == "quality":
        from functools import partial

        from grasplog.datasets.quality import fit_quality_model

        fit, scenes = partial(fit_quality_model, agreement=args.agreement), 3000
    else:
        from grasplog.datasets.quality import fit_class_model

        fit, scenes = fit_class_model, 3000
    if args.agreement and args.what != "quality":
        msg = f"--agreement applies to `grasplog train quality` only, not to `{args.what}`"
        raise InputError(msg)
    report = fit(
        Path(args.output),
        weights=args.weights,
        scenes=scenes if args.scenes is None else args.scenes,
        threads=StageContext().threads if args.threads is None else args.threads,
        assignments=tuple(args.assignments),
        show_progress=True,
    )
    print(report.summary())
    return EXIT_OK


def _cmd_replay(args: argparse.Namespace) -> int:
    from grasplog.replay.engine import ReplayOptions, replay_session

    options = ReplayOptions(
        session=Path(args.session),
        output=Path(args.output) if args.output else None,
        config_file=args.config,
        assignments=tuple(args.assignments),
        segmenter=args.segmenter,
        all_frames=args.all,
        check=args.check,
        tolerances=args.tolerances,
        show_progress=True,
    )
    report = replay_session(options)
    print(report.summary())
    return EXIT_NEGATIVE if args.check and not report.ok else EXIT_OK


def _cmd_diff(args: argparse.Namespace) -> int:
    from grasplog.replay.diff import diff_sessions

    report = diff_sessions(args.golden, args.candidate, tolerances=args.tolerances)
    print(report.to_json() if args.json else report.table())
    if args.rrd:
        from grasplog.view.diffview import save_diff_view

        save_diff_view(report, args.rrd)
        print(f"rerun recording: {args.rrd}")
    return EXIT_OK if report.ok else EXIT_NEGATIVE


def _cmd_golden_accept(args: argparse.Namespace) -> int:
    from grasplog.replay.golden import accept_golden

    result = accept_golden(args.replay, args.golden, force=args.force)
    print(result.summary())
    return EXIT_OK


def _cmd_report(args: argparse.Namespace) -> int:
    from grasplog.replay.report import write_report

    result = write_report(args.session, args.replays, out_dir=args.output, show_progress=True)
    print(result.summary())
    return EXIT_OK


def _cmd_view(args: argparse.Namespace) -> int:
    from grasplog.view.session import view_session

    mode: Literal["save", "spawn", "serve"] = "serve" if args.serve else "spawn" if args.spawn else "save"
    save = args.save or (str(Path(args.session).with_suffix(".rrd")) if mode == "save" else None)
    message = view_session(args.session, mode=mode, save_path=save, port=args.port)
    print(message)
    return EXIT_OK


def _cmd_demo(args: argparse.Namespace) -> int:
    from grasplog.demo import run_demo

    print(run_demo(Path(args.out)))
    return EXIT_OK


def _cmd_import(args: argparse.Namespace) -> int:
    from grasplog.datasets.bags import import_bag
    from grasplog.errors import InputError

    topic_map: dict[str, str] = {}
    for item in args.map:
        src, sep, dst = item.partition("=")
        if not sep or not src or not dst:
            msg = f"--map takes SRC=DST (a bag topic and a session topic), got {item!r}"
            raise InputError(msg)
        topic_map[src] = dst
    report = import_bag(
        args.bag,
        args.output,
        topics=args.topics,
        topic_map=topic_map,
        unmapped="skip" if args.skip_unmapped else "copy",
        show_progress=None,
    )
    print(report.summary())
    return EXIT_OK


def _cmd_export(args: argparse.Namespace) -> int:
    from grasplog.datasets.bags import export_session

    report = export_session(
        args.session, args.output, bag_format=args.format, topics=args.topics, show_progress=None
    )
    print(report.summary())
    return EXIT_OK


# --------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="grasplog",
        description="Record, replay and analyse vision-guided robot grasping sessions.",
        epilog="example:\n  grasplog record --demo -o demo.mcap && grasplog info demo.mcap",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"grasplog {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    p = _add(
        sub,
        "record",
        "record a live or simulated session, every stage logged",
        "grasplog record --demo -o demo.mcap",
        _cmd_record,
    )
    p.add_argument("-o", "--output", required=True, metavar="SESSION.mcap")
    p.add_argument("--demo", action="store_true", help="the seed papers' experiments on the simulated cell")
    p.add_argument(
        "--source", default="synthetic", help="synthetic, folder:DIR or realsense (default synthetic)"
    )
    p.add_argument(
        "--arm", default="tm5_900", help="tm5_900, tm5_700 or open_manipulator_p (default tm5_900)"
    )
    p.add_argument(
        "--camera-mount", default="fixed", choices=("fixed", "hand"), help="eye-to-hand or eye-in-hand"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="scenario seed (the demo is byte-reproducible for a seed)"
    )
    p.add_argument(
        "--color-encoding", default="raw", choices=("raw", "jpeg"), help="record colour losslessly or as JPEG"
    )
    p.add_argument(
        "--duration-s", type=float, default=None, help="stop after this many seconds (live sources)"
    )
    _config_args(p)

    p = _add(
        sub,
        "info",
        "topics, types, counts, rates, duration, drops, metadata",
        "grasplog info demo.mcap",
        _cmd_info,
    )
    p.add_argument("session")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")

    p = _add(
        sub,
        "recover",
        "rewrite a damaged session keeping every intact message",
        "grasplog recover broken.mcap -o fixed.mcap",
        _cmd_recover,
    )
    p.add_argument("session")
    p.add_argument("-o", "--output", required=True)

    p = _add(
        sub,
        "plan",
        "run the pipeline on one frame",
        "grasplog plan --rgb c.png --depth d.png --camera cam.json --out r.json --overlay o.png",
        _cmd_plan,
    )
    p.add_argument("--rgb", required=True, help="colour image (PNG/JPEG)")
    p.add_argument("--depth", required=True, help="16-bit PNG (scaled by depth_scale_m) or .npy in metres")
    p.add_argument(
        "--camera", required=True, help="CAMERA.json with width, height, fx, fy, cx, cy, depth_scale_m"
    )
    p.add_argument("--out", default=None, help="write RESULT.json here (default: print it)")
    p.add_argument("--overlay", default=None, help="write masks, grasps and the target drawn on the image")
    _config_args(p)

    p = _add(
        sub,
        "config",
        "print the full default pipeline config as TOML",
        "grasplog config > pipeline.toml",
        _cmd_config,
    )
    p.add_argument("--no-comments", action="store_true")
    _config_args(p)

    p = _add(
        sub,
        "calibrate",
        "solve camera → world → base from calibration-square placements",
        "grasplog calibrate demo.mcap -o calib.json",
        _cmd_calibrate,
    )
    p.add_argument("session")
    p.add_argument("-o", "--output", default=None)

    p = _add(
        sub,
        "train",
        "train a learned stage on generated scenes",
        "grasplog train segmenter --scenes 2000 --epochs 8 -o seg.pt",
        _cmd_train,
    )
    p.add_argument(
        "what",
        choices=("segmenter", "fusion", "quality", "classes"),
        help="segmenter: the learned segmenter's weights; fusion: the shape-confusion table classify.fused weighs a segmenter's classes against; quality: the mask-quality model that scores the heap pass's instances; classes: the class model that gives them their subcategories (quality and classes need --set segment.heap_weights=...)",
    )
    p.add_argument("-o", "--output", required=True)
    p.add_argument(
        "--scenes",
        type=int,
        default=None,
        help="training scenes (segmenter, default 2000), validation scenes (fusion, default 1200) or fitting scenes (quality, classes: default 3000)",
    )
    p.add_argument(
        "--weights",
        default=None,
        help="fusion, quality, classes: the segmenter whose masks are classified or scored (shipped name or file; default: the learned stage's default weights)",
    )
    p.add_argument(
        "--set",
        dest="assignments",
        action="append",
        default=[],
        metavar="STAGE.PARAM=VALUE",
        help="fusion, quality, classes: segment/classify parameter overrides the table or model is fitted with (recorded in it)",
    )
    p.add_argument("--epochs", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads (segmenter: default 2; fusion, quality, classes: default the pipeline's, 1, as the masks must be the pipeline's)",
    )
    p.add_argument(
        "--input-width", type=int, default=512, help="network input width in px (multiple of 32; default 512)"
    )
    p.add_argument("--no-augment", action="store_true", help="ablation: no augmentation")
    p.add_argument(
        "--no-background-replacement", action="store_true", help="ablation: keep the rendered backgrounds"
    )
    p.add_argument(
        "--depth-feature",
        choices=("plane", "median"),
        default="plane",
        help="depth channel: height above the fitted table plane (default) or median depth minus depth (segmenter-v3)",
    )
    p.add_argument(
        "--depth-scale",
        type=float,
        default=None,
        metavar="M",
        help="metres of height per unit of the depth channel (default 0.1; heaps of flat tools differ by a few mm: try 0.02); with --init, rescales the init's input weights to match",
    )
    p.add_argument(
        "--fine-channels",
        type=int,
        default=0,
        help="channels of a foreground branch at the input resolution that cuts the masks (0 = none; try 8); with --init, adds one to weights without it",
    )
    p.add_argument(
        "--fine-core",
        action="store_true",
        help="with --fine-channels: the fine branch predicts the core too and instances grow from it at the input resolution",
    )
    p.add_argument(
        "--embed-channels",
        type=int,
        default=0,
        help="channels of a pixel-embedding branch trained with the discriminative loss (0 = none; try 8), decoded by segment.embed_split; with --init, adds one to weights without it",
    )
    p.add_argument(
        "--embed-layers",
        type=int,
        default=1,
        help="with --embed-channels: separable 3x3 layers of the embedding branch, the k-th dilated 2^k (default 1); with --init, a branch of another shape than the init's starts afresh",
    )
    p.add_argument(
        "--embed-coords",
        type=float,
        default=0.0,
        metavar="PX",
        help="add each output pixel's (x, y) divided by PX to the first two embedding channels (a semi-convolutional embedding; 0 = off, try 16): same-looking objects differ by place; with --init, keeps the init's embedding weights",
    )
    p.add_argument(
        "--instance-weights",
        action="store_true",
        help="weigh the loss by instance size and mask boundary (small objects and edges count more)",
    )
    p.add_argument(
        "--no-scale-augment",
        action="store_true",
        help="augment without rescaling: an object's size in pixels stays a cue to its kind",
    )
    p.add_argument(
        "--scale-range",
        default=None,
        metavar="LOW,HIGH",
        help="range of the scale augmentation's factor (default 0.75,1.3; above 1 zooms in)",
    )
    p.add_argument(
        "--contact-core",
        action="store_true",
        help="core target 0 where objects touch (occluded side), so touching thin tools get a seed each",
    )
    p.add_argument(
        "--center-weight",
        type=float,
        default=1.0,
        metavar="W",
        help="weight of the centre heatmap and offset losses (default 1; the centre representation's terms)",
    )
    p.add_argument(
        "--embed-weight",
        type=float,
        default=1.0,
        metavar="W",
        help="weight of the embedding loss (default 1; networks with an embedding branch)",
    )
    p.add_argument(
        "--crop",
        default=None,
        metavar="W,H",
        help="training crop in network input pixels (default 192,160); a zoomed heap needs larger crops to hold whole tools",
    )
    p.add_argument(
        "--batch-size",
        type=int,
        default=8,
        help="samples per optimiser step (default 8; halve it with crops of twice the area)",
    )
    p.add_argument(
        "--embed-push-px",
        type=int,
        default=0,
        metavar="R",
        help="push apart only the objects whose masks come within R output pixels of each other (a local push; default 0: every pair)",
    )
    p.add_argument(
        "--vary-camera",
        action="store_true",
        help="draw the camera pose per scene (tilted up to 65°, 0.45-0.70 m away) instead of the cell's default view",
    )
    p.add_argument(
        "--init",
        default=None,
        metavar="WEIGHTS",
        help="fine-tune: start from these weights (shipped name or file) instead of a random network",
    )
    p.add_argument(
        "--learning-rate",
        type=float,
        default=3e-3,
        help="peak AdamW learning rate (cosine decay; default 3e-3, lower when fine-tuning)",
    )
    p.add_argument(
        "--presets",
        default=None,
        metavar="P1,P2,...",
        help="scene presets cycled through by scene index (default isolated,touching,stacked,tools; repeat one to weigh it more)",
    )
    p.add_argument(
        "--no-class-weights",
        action="store_true",
        help="with --instance-weights: leave the class terms unweighted (keeps big objects' classes)",
    )
    p.add_argument(
        "--agreement",
        action="store_true",
        help="quality: also fit on each instance's agreement with the heap's other looks and decodings (needs a second look or extra decodings)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run from OUTPUT's .partial.pt (same options); the weights come out bit-identical",
    )

    p = _add(
        sub,
        "replay",
        "rerun the pipeline offline from a session",
        "grasplog replay demo.mcap -o replay.mcap --check",
        _cmd_replay,
    )
    p.add_argument("session")
    p.add_argument("-o", "--output", default=None)
    p.add_argument(
        "--all", action="store_true", help="run on every colour frame, not only those with recorded outputs"
    )
    p.add_argument("--check", action="store_true", help="diff against the session's own recorded outputs")
    p.add_argument("--tolerances", default=None, metavar="T.toml", help="tolerance policy for --check")
    _config_args(p)

    p = _add(
        sub,
        "diff",
        "compare a candidate session with a golden, name the first divergence",
        "grasplog diff golden.mcap replay.mcap",
        _cmd_diff,
    )
    p.add_argument("golden")
    p.add_argument("candidate")
    p.add_argument("--tolerances", default=None, metavar="T.toml")
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--rrd", default=None, metavar="OUT.rrd", help="golden and candidate side by side in Rerun"
    )

    p = _add(
        sub,
        "golden",
        "manage golden sessions",
        "grasplog golden accept replay.mcap --as tests/golden/demo",
        _cmd_golden_accept,
    )
    gsub = p.add_subparsers(dest="golden_command", metavar="ACTION", parser_class=_Parser, required=True)
    g = _add(
        gsub,
        "accept",
        "promote a reviewed replay to golden (shows the diff first)",
        "grasplog golden accept replay.mcap --as tests/golden/demo",
        _cmd_golden_accept,
    )
    g.add_argument("replay")
    g.add_argument("--as", dest="golden", required=True, metavar="GOLDEN")
    g.add_argument("--force", action="store_true", help="accept even when the input hash changed")

    p = _add(
        sub,
        "report",
        "the papers' tables, plots, CSV and HTML from sessions",
        "grasplog report demo.mcap replay.mcap -o report/",
        _cmd_report,
    )
    p.add_argument("session")
    p.add_argument("replays", nargs="*")
    p.add_argument("-o", "--output", required=True)

    p = _add(
        sub,
        "view",
        "the session in Rerun with a blueprint",
        "grasplog view demo.mcap --save demo.rrd",
        _cmd_view,
    )
    p.add_argument("session")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--save", default=None, metavar="OUT.rrd")
    mode.add_argument("--spawn", action="store_true", help="open a Rerun viewer")
    mode.add_argument(
        "--serve", action="store_true", help="serve the recording to a web viewer (Ctrl-C stops)"
    )
    p.add_argument("--port", type=int, default=None, help="gRPC port of --serve (default: rerun's 9876)")

    p = _add(
        sub,
        "demo",
        "record, replay, diff, report and view the demo scenario",
        "grasplog demo --out demo-out",
        _cmd_demo,
    )
    p.add_argument("--out", default="demo-out")

    p = _add(
        sub,
        "import",
        "import a ROS 1 .bag or a rosbag2 (sqlite3/mcap) into a session",
        "grasplog import recording.bag -o session.mcap --map /head/rgb/image=/camera/color/image_raw",
        _cmd_import,
    )
    p.add_argument("bag", help="a ROS 1 .bag file or a rosbag2 directory")
    p.add_argument("-o", "--output", required=True, metavar="SESSION.mcap")
    p.add_argument("--topics", nargs="+", default=None, metavar="T", help="import only these bag topics")
    p.add_argument(
        "--map",
        action="append",
        default=[],
        metavar="SRC=DST",
        help="send bag topic SRC to session topic DST (repeatable), over the default mapping",
    )
    p.add_argument(
        "--skip-unmapped",
        action="store_true",
        help="skip topics no grasplog topic takes (default: copy them through with their definitions)",
    )

    p = _add(
        sub,
        "export",
        "export a session as a rosbag2 (mcap or sqlite3 storage) or a ROS 1 bag",
        "grasplog export session.mcap -o session_bag --format rosbag2",
        _cmd_export,
    )
    p.add_argument("session")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="new rosbag2 directory, or X.bag")
    p.add_argument(
        "--format",
        default="rosbag2",
        choices=("rosbag2", "rosbag2-sqlite3", "rosbag1"),
        help="rosbag2 with mcap storage (default), rosbag2 with sqlite3, or a ROS 1 .bag",
    )
    p.add_argument("--topics", nargs="+", default=None, metavar="T", help="export only these session topics")
    return parser


def _log_level(name: str) -> int:
    level = logging.getLevelName(name.upper())
    return level if isinstance(level, int) else logging.ERROR


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``grasplog`` console script."""
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    # Refused arm commands and similar per-frame notes are recorded in the session
    # (/arm/command carries the reason); the terminal shows them with GRASPLOG_LOG=INFO.
    logging.basicConfig(
        format="grasplog: %(levelname)s: %(name)s: %(message)s",
        level=_log_level(os.environ.get("GRASPLOG_LOG", "ERROR")),
    )
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "handler", None) is None:
        parser.print_help()
        return EXIT_USAGE
    try:
        return int(args.handler(args))
    except GrasplogError as err:
        print(f"grasplog: error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("grasplog: interrupted", file=sys.stderr)
        return 130
    except (OSError, ValueError) as err:
        if os.environ.get("GRASPLOG_DEBUG"):
            raise
        print(f"grasplog: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as err:
        if os.environ.get("GRASPLOG_DEBUG"):
            raise
        print(
            f"grasplog: internal error: {type(err).__name__}: {err} (rerun with GRASPLOG_DEBUG=1 for a traceback)",
            file=sys.stderr,
        )
        return EXIT_USAGE
