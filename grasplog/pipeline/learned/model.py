"""The learned segmenter's network: a small bottom-up instance segmenter in plain torch.

Design (measured on this machine; see ``benchmarks/segmenter_speed.py``): the colour
frame and its depth (mapped onto the colour grid) are resized to ``input_width`` pixels
wide (512 by default, 0.8 of a 640×480 frame; segmenter-v2 used 384: the forward pass
costs 34 ms at 512 against 18 ms at 384 on one core, and training steps cost the same,
since they run on fixed-size crops), five input channels (RGB, depth above the table,
depth valid), a MobileNet-like encoder of depthwise-separable convolutions down to 1/32,
an FPN-like decoder back to 1/2 of the input, and one 1×1 head
that predicts, per output pixel (Panoptic-DeepLab style, decoded in
:mod:`grasplog.pipeline.learned.inference`):

- ``fg``: foreground logit (object vs table/background);
- ``center``: object-centre heatmap logit;
- ``offset``: 2 channels, (dx, dy) from the pixel to its object's centre, in output
  pixels divided by ``offset_scale``;
- ``subcategory``: logits over :data:`SUBCATEGORY_CLASSES` (seed 000's seven types);
- ``kind``: logits over the object kinds of the synthetic cell (``spec.kinds``);
- ``core`` (``head == "core"`` only): logit of the pixel's distance to its object's edge,
  divided by the object's largest such distance (1 on the medial axis, 0 at the edge and
  on the background). Thresholding it gives one seed per object even where objects touch
  or overlap, which a small network learns far more easily than the centre offsets.
- ``embed`` (``embed_channels > 0`` only): a pixel embedding trained with the
  discriminative loss (De Brabandere et al. 2017): the pixels of one object lie close
  together, two objects' means lie apart, whatever their shape, so that the pieces of a
  covered tool and two tools crossing at their middles can be told apart where the core
  and the centre votes cannot (``benchmarks/segmenter_ceiling.py``).

This module imports torch at import time; only the learned stages import it, and only
when they are built.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Final

import torch
import torch.nn.functional as F  # noqa: N812 - the conventional alias
from torch import nn

from grasplog.errors import ModelError
from grasplog.types import SUBCATEGORIES, Subcategory

__all__ = [
    "DEFAULT_KINDS",
    "DEPTH_FEATURES",
    "HEADS",
    "SUBCATEGORY_CLASSES",
    "ModelSpec",
    "SegmenterNet",
    "build_model",
    "fuse_for_inference",
    "split_outputs",
]

#: Output heads a network can have (:attr:`ModelSpec.head`).
HEADS: Final[tuple[str, ...]] = ("centers", "core")

#: What the depth channel measures (:attr:`ModelSpec.depth_feature`).
DEPTH_FEATURES: Final[tuple[str, ...]] = ("median", "plane")

#: The seven subcategories of seed 000, in head order.
SUBCATEGORY_CLASSES: Final[tuple[Subcategory, ...]] = SUBCATEGORIES

#: Object kinds of the synthetic cell (DESIGN.md §4) predicted into ``Detection.class_name``.
DEFAULT_KINDS: Final[tuple[str, ...]] = (
    "pen",
    "ruler",
    "hex_key",
    "tape_roll",
    "puck",
    "nut",
    "washer",
    "bottle",
    "mug",
    "knife",
    "scissors",
    "wrench",
    "screwdriver",
    "screw",
)


@dataclass(frozen=True, slots=True)
class ModelSpec:
    """Architecture and class lists of a segmenter network (stored in its weights file).

    Attributes:
        input_width: Width (px) the colour frame is resized to before the network.
        widths: Channels of the stem and the four encoder stages (strides 2, 4, 8, 16, 32).
        decoder_channels: Channels of the decoder at strides 4-16.
        head_channels: Channels of the decoder at stride 2 (the output resolution).
        subcategories: Subcategory class names, in head order.
        kinds: Object-kind class names, in head order.
        offset_scale: Offsets are predicted in output pixels divided by this.
        depth_scale_m: The depth channel is (table depth - depth) / this (m).
        head: ``centers`` (centre heatmap + offsets, segmenter-v2) or ``core``
            (the same plus the distance-to-edge channel, decoded from it).
        fine_channels: Channels of the fine foreground branch at the input resolution
            (0 = none). Its one-channel foreground logit is folded into the output by
            a 2×2 space-to-depth (4 more channels at the output resolution), so that
            masks are cut at twice the output resolution: the holes of nuts and
            washers and the width of hex keys and screws are 1-3 output pixels.
        fine_core: With a fine branch and a core head, the fine branch predicts the
            distance-to-edge channel too, and instances are grown from its seeds at the
            input resolution: tools one or two output pixels wide are three or four
            input pixels wide, wide enough for a valley where two of them touch.
        embed_channels: Channels of the pixel-embedding branch at the output resolution
            (0 = none): ``embed_layers`` depthwise-separable 3×3 layers of its own (the
            k-th dilated 2^k) and a 1×1 projection, trained with the discriminative loss.
        embed_layers: Separable layers of the embedding branch (1 for segmenter-v13 and
            heap-v1).
        embed_coord_px: With an embedding branch, > 0 adds the output pixel's (x, y),
            divided by this, to the first two embedding channels (a semi-convolutional
            embedding, Novotny et al. 2018): two objects that look the same, such as two
            wrenches of one heap, then differ by where they are, and the network only has
            to learn each pixel's way to a common point of its object. 0 = off
            (segmenter-v13, heap-v1).
        depth_feature: ``plane``: the depth channel is the height above the fitted table
            plane (the classical segmenter's RANSAC fit), the same for any camera tilt;
            ``median``: the median depth minus the depth (segmenter-v2/-v3), which is
            only a height when the camera looks straight down.
    """

    input_width: int = 512
    widths: tuple[int, int, int, int, int] = (16, 24, 48, 96, 128)
    decoder_channels: int = 64
    head_channels: int = 32
    subcategories: tuple[str, ...] = SUBCATEGORY_CLASSES
    kinds: tuple[str, ...] = DEFAULT_KINDS
    offset_scale: float = 16.0
    depth_scale_m: float = 0.1
    head: str = "core"
    depth_feature: str = "plane"
    fine_channels: int = 0
    fine_core: bool = False
    embed_channels: int = 0
    embed_layers: int = 1
    embed_coord_px: float = 0.0

    def __post_init__(self) -> None:
        if self.head not in HEADS:
            msg = f"model head must be one of {', '.join(HEADS)}, got {self.head!r}"
            raise ModelError(msg)
        if self.fine_channels < 0:
            msg = f"model fine_channels must be >= 0, got {self.fine_channels}"
            raise ModelError(msg)
        if self.embed_channels < 0:
            msg = f"model embed_channels must be >= 0, got {self.embed_channels}"
            raise ModelError(msg)
        if not 1 <= self.embed_layers <= 4:
            msg = f"model embed_layers must be in 1..4, got {self.embed_layers}"
            raise ModelError(msg)
        if not (self.embed_coord_px == 0.0 or (self.embed_coord_px > 0.0 and self.embed_channels >= 2)):
            msg = f"model embed_coord_px must be 0 (off) or > 0 with embed_channels >= 2, got {self.embed_coord_px} with embed_channels {self.embed_channels}"
            raise ModelError(msg)
        if self.fine_core and not (self.fine_channels > 0 and self.head == "core"):
            msg = f"model fine_core needs a fine branch (fine_channels > 0) and the core head, got fine_channels {self.fine_channels}, head {self.head!r}"
            raise ModelError(msg)
        if self.depth_feature not in DEPTH_FEATURES:
            msg = (
                f"model depth_feature must be one of {', '.join(DEPTH_FEATURES)}, got {self.depth_feature!r}"
            )
            raise ModelError(msg)

    @property
    def in_channels(self) -> int:
        return 5

    @property
    def has_core(self) -> bool:
        """Whether the network predicts the distance-to-edge channel."""
        return self.head == "core"

    @property
    def has_fine(self) -> bool:
        """Whether the network has the fine (input-resolution) foreground branch."""
        return self.fine_channels > 0

    @property
    def has_embed(self) -> bool:
        """Whether the network has the pixel-embedding branch."""
        return self.embed_channels > 0

    @property
    def fine_outputs(self) -> int:
        """Channels of the fine branch at the input resolution (foreground, and core)."""
        return (1 + int(self.fine_core)) if self.has_fine else 0

    @property
    def out_channels(self) -> int:
        fine = 4 * self.fine_outputs
        return 4 + int(self.has_core) + len(self.subcategories) + len(self.kinds) + self.embed_channels + fine

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples become lists). ``fine_core``, ``embed_channels``,
        ``embed_layers`` and ``embed_coord_px`` are left out at their defaults, so that
        weights without them keep the bytes of files made before they existed."""
        return {
            f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
            for f in dataclasses.fields(self)
            if not (f.name == "fine_core" and not self.fine_core)
            and not (f.name == "embed_channels" and not self.has_embed)
            and not (f.name == "embed_layers" and self.embed_layers == 1)
            and not (f.name == "embed_coord_px" and self.embed_coord_px == 0.0)
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelSpec:
        """The spec stored in a weights file; unknown keys are an error."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            msg = f"the weights file's model spec has unknown key(s) {', '.join(unknown)}; it was written by a newer grasplog, upgrade it"
            raise ModelError(msg)
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        values.setdefault("head", "centers")  # files written before the core head existed
        values.setdefault("depth_feature", "median")  # ... and before the plane feature
        values.setdefault("fine_channels", 0)  # ... and before the fine branch
        values.setdefault("fine_core", False)  # ... and before its core channel
        values.setdefault("embed_channels", 0)  # ... and before the embedding branch
        values.setdefault("embed_layers", 1)  # ... and before it could be deeper
        values.setdefault("embed_coord_px", 0.0)  # ... and before its coordinate channels
        try:
            return cls(**values)
        except TypeError as err:
            msg = f"the weights file's model spec is invalid ({err}); retrain with `grasplog train segmenter`"
            raise ModelError(msg) from err


def _separable(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    """Depthwise 3×3 (dilated ``dilation``) + pointwise 1×1, each with batch norm and ReLU."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_in, 3, stride, dilation, dilation=dilation, groups=c_in, bias=False),
        nn.BatchNorm2d(c_in),
        nn.ReLU(inplace=True),
        nn.Conv2d(c_in, c_out, 1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


def _up_add(x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False) + skip


def _coordinates(like: torch.Tensor, px_per_unit: float) -> torch.Tensor:
    """1×C×h×w: the pixel's x and y (pixel centres, divided by ``px_per_unit``) in the
    first two channels of ``like``'s shape, zero in the others."""
    _, c, h, w = like.shape
    ys = (torch.arange(h, dtype=like.dtype) + 0.5) / px_per_unit
    xs = (torch.arange(w, dtype=like.dtype) + 0.5) / px_per_unit
    grid = torch.stack([xs[None, :].expand(h, w), ys[:, None].expand(h, w)])
    return F.pad(grid, (0, 0, 0, 0, 0, c - 2))[None]


class SegmenterNet(nn.Module):
    """Encoder-decoder of :class:`ModelSpec`; ``forward`` maps N×5×H×W to N×C×H/2×W/2.

    H and W must be multiples of 32. With a fine branch the last 4 channels are the
    input-resolution foreground logit, space-to-depth by 2 (:func:`split_outputs` undoes it).
    """

    def __init__(self, spec: ModelSpec) -> None:
        super().__init__()
        self.spec = spec
        w0, w1, w2, w3, w4 = spec.widths
        d, h = spec.decoder_channels, spec.head_channels
        self.stem = nn.Sequential(
            nn.Conv2d(spec.in_channels, w0, 3, 2, 1, bias=False), nn.BatchNorm2d(w0), nn.ReLU(inplace=True)
        )
        self.enc1 = nn.Sequential(_separable(w0, w1, 2), _separable(w1, w1))
        self.enc2 = nn.Sequential(_separable(w1, w2, 2), _separable(w2, w2))
        self.enc3 = nn.Sequential(_separable(w2, w3, 2), _separable(w3, w3), _separable(w3, w3))
        self.enc4 = nn.Sequential(_separable(w3, w4, 2), _separable(w4, w4))
        self.lat4 = nn.Conv2d(w4, d, 1)
        self.lat3 = nn.Conv2d(w3, d, 1)
        self.lat2 = nn.Conv2d(w2, d, 1)
        self.lat1 = nn.Conv2d(w1, d, 1)
        self.dec3 = _separable(d, d)
        self.dec2 = _separable(d, d)
        self.dec1 = _separable(d, d)
        self.reduce = nn.Conv2d(d, h, 1)
        self.lat0 = nn.Conv2d(w0, h, 1)
        self.dec0 = _separable(h, h)
        n_fine = 4 * spec.fine_outputs
        self.head = nn.Conv2d(h, spec.out_channels - n_fine - spec.embed_channels, 1)
        if spec.has_embed:
            layers = [_separable(h, h, dilation=2**k) for k in range(spec.embed_layers)]
            self.embed_head = nn.Sequential(*layers, nn.Conv2d(h, spec.embed_channels, 1))
        if spec.has_fine:
            f = spec.fine_channels
            self.fine_reduce = nn.Conv2d(h, f, 1)
            self.fine_lat = nn.Sequential(
                nn.Conv2d(spec.in_channels, f, 3, 1, 1, bias=False), nn.BatchNorm2d(f)
            )
            self.fine_dec = nn.Sequential(  # depthwise only: every op at this resolution costs ~1 ms
                nn.ReLU(inplace=True),
                nn.Conv2d(f, f, 3, 1, 1, groups=f, bias=False),
                nn.BatchNorm2d(f),
                nn.ReLU(inplace=True),
            )
            self.fine_head = nn.Conv2d(f, spec.fine_outputs, 1)
            with torch.no_grad():
                assert self.fine_head.bias is not None
                self.fine_head.bias[:] = -2.5
        with torch.no_grad():  # priors: few pixels are objects, fewer are centres (CenterNet)
            assert self.head.bias is not None
            self.head.bias[0] = -2.5
            self.head.bias[1] = -2.19
            if spec.has_core:
                self.head.bias[4] = -2.5

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x0 = self.stem(x)
        x1 = self.enc1(x0)
        x2 = self.enc2(x1)
        x3 = self.enc3(x2)
        x4 = self.enc4(x3)
        p = self.lat4(x4)
        p = self.dec3(_up_add(p, self.lat3(x3)))
        p = self.dec2(_up_add(p, self.lat2(x2)))
        p = self.dec1(_up_add(p, self.lat1(x1)))
        p = self.dec0(_up_add(self.reduce(p), self.lat0(x0)))
        out: torch.Tensor = self.head(p)
        if self.spec.has_embed:
            embed = self.embed_head(p)
            if self.spec.embed_coord_px > 0.0:
                embed = embed + _coordinates(embed, self.spec.embed_coord_px)
            out = torch.cat([out, embed], dim=1)
        if self.spec.has_fine:
            fine = self.fine_head(self.fine_dec(_up_add(self.fine_reduce(p), self.fine_lat(x))))
            out = torch.cat([out, F.pixel_unshuffle(fine, 2)], dim=1)
        return out


def fuse_for_inference(module: nn.Module) -> nn.Module:
    """Fold every Conv2d → BatchNorm2d pair of ``module`` (in eval mode) into one conv, in place.

    The same function as the unfused network up to float rounding (about 1e-6 relative),
    one memory pass less per pair: the forward pass gets ~7 % faster, more at the input
    resolution. Training must use the unfused network.
    """
    if module.training:
        msg = "fuse_for_inference needs a network in eval mode (call .eval() first)"
        raise ModelError(msg)
    _fuse(module)
    return module


def _fuse(module: nn.Module) -> None:
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    for name, child in module.named_children():
        if isinstance(child, nn.Sequential):
            layers = list(child)
            for i in range(len(layers) - 1):
                conv, bn = layers[i], layers[i + 1]
                if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                    layers[i] = fuse_conv_bn_eval(conv, bn)
                    layers[i + 1] = nn.Identity()
            fused = nn.Sequential(*layers).eval()
            setattr(module, name, fused)
            _fuse(fused)
        else:
            _fuse(child)


def build_model(spec: ModelSpec) -> SegmenterNet:
    """A freshly initialised network (initialisation uses torch's global generator:
    seed it with ``torch.manual_seed`` first when the result must be reproducible)."""
    return SegmenterNet(spec)


def split_outputs(spec: ModelSpec, out: torch.Tensor) -> dict[str, torch.Tensor]:
    """Name the head's channels: ``fg``, ``center`` (N×1×h×w), ``offset`` (N×2×h×w),
    ``core`` (N×1×h×w, core heads only), ``subcategory`` and ``kind`` (class logits),
    ``embed`` (N×E×h×w, networks with an embedding branch only), ``fine_fg`` (N×1×2h×2w,
    networks with a fine branch only) and ``fine_core`` (N×1×2h×2w, with ``spec.fine_core``)."""
    n_sub = len(spec.subcategories)
    n_kind = len(spec.kinds)
    first = 4 + int(spec.has_core)
    parts = {
        "fg": out[:, 0:1],
        "center": out[:, 1:2],
        "offset": out[:, 2:4],
        "subcategory": out[:, first : first + n_sub],
        "kind": out[:, first + n_sub : first + n_sub + n_kind],
    }
    if spec.has_core:
        parts["core"] = out[:, 4:5]
    end = first + n_sub + n_kind
    if spec.has_embed:
        parts["embed"] = out[:, end : end + spec.embed_channels]
        end += spec.embed_channels
    if spec.has_fine:
        fine = F.pixel_shuffle(out[:, end:], 2)
        parts["fine_fg"] = fine[:, 0:1]
        if spec.fine_core:
            parts["fine_core"] = fine[:, 1:2]
    return parts
