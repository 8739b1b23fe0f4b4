"""The learned segmenter's embedding branch: the discriminative loss, the grouping by
embeddings, and the network and weights that carry it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from grasplog.errors import ConfigError, ModelError
from grasplog.pipeline.config import apply_overrides
from grasplog.pipeline.learned.embedding import merge_by_embedding, split_by_embedding
from grasplog.pipeline.learned.inference import DecodeParams, decode_outputs
from grasplog.pipeline.learned.model import ModelSpec, build_model, split_outputs
from grasplog.pipeline.learned.targets import (
    EMBED_PULL_MARGIN,
    EMBED_PUSH_MARGIN,
    discriminative_loss,
    encode_targets,
    ideal_output,
    segmenter_loss,
    stack_targets,
)

SMALL = ModelSpec(
    input_width=64, widths=(4, 8, 8, 8, 8), decoder_channels=8, head_channels=8, embed_channels=4
)
CLASSES = {1: (0, 1), 2: (0, 1), 3: (0, 1)}


def _crossing_bars() -> np.ndarray:
    """Two long bars, one cut in two by a third lying across both: one foreground region."""
    ids = np.zeros((60, 80), np.uint8)
    ids[10:14, 5:70] = 1
    ids[40:44, 5:70] = 3
    ids[5:50, 30:34] = 2  # on top of both
    return ids


def _one_seed() -> DecodeParams:
    """Core decoding whose threshold makes the whole region one seed (a heap of thin tools)."""
    return DecodeParams(grouping="core", core_threshold=0.0, min_area_px=10)


def test_ideal_embeddings_score_no_pull_or_push() -> None:
    ids = _crossing_bars()
    targets = encode_targets(SMALL, ids, CLASSES)
    embed = split_outputs(SMALL, ideal_output(SMALL, targets))["embed"]
    instance = stack_targets([targets])["instance"]
    # only the regulariser is left: it is 0.001 × the mean norm of the means
    assert float(discriminative_loss(embed, instance)) < 0.01
    # one embedding for everything: every pair of means is pushed (2·δd)² = 9 at zero distance
    flat = torch.zeros_like(embed)
    assert float(discriminative_loss(flat, instance)) == pytest.approx((2 * EMBED_PUSH_MARGIN) ** 2, rel=1e-4)
    # a spread inside one object is pulled: noise beyond the pull margin costs
    noisy = embed + 2.0 * torch.randn(embed.shape, generator=torch.Generator().manual_seed(0))
    assert float(discriminative_loss(noisy, instance)) > (2.0 - EMBED_PULL_MARGIN) ** 2 / 2


def test_background_only_samples_add_nothing() -> None:
    embed = torch.randn(2, 4, 8, 8, requires_grad=True)
    instance = torch.zeros(2, 8, 8, dtype=torch.int64)
    instance[1, 2:5, 2:5] = 7
    loss = discriminative_loss(embed, instance)
    loss.backward()  # type: ignore[no-untyped-call]
    assert embed.grad is not None
    assert float(embed.grad[0].abs().sum()) == 0.0
    assert torch.isfinite(embed.grad).all()


def test_embedding_split_separates_what_one_core_seed_holds() -> None:
    ids = _crossing_bars()
    raw = ideal_output(SMALL, encode_targets(SMALL, ids, CLASSES))
    one = decode_outputs(SMALL, raw, frame_width=160, frame_height=120, params=_one_seed())
    assert len(one) == 1
    split = decode_outputs(
        SMALL, raw, frame_width=160, frame_height=120, params=replace(_one_seed(), embed_split=1.5)
    )
    assert len(split) == 3
    truth = [np.kron(ids == k, np.ones((2, 2), bool)) for k in (1, 2, 3)]
    for inst in split:
        best = max(float((inst.mask & t).sum() / (inst.mask | t).sum()) for t in truth)
        assert best > 0.8
    # bar 1's two pieces either side of bar 2 are one instance
    bar1 = truth[0]
    holder = [i for i in split if (i.mask & bar1).sum() > 0.5 * bar1.sum()]
    assert len(holder) == 1


def test_embedding_merge_joins_the_pieces_of_a_covered_object() -> None:
    ids = _crossing_bars()
    targets = encode_targets(SMALL, ids, CLASSES)
    raw = ideal_output(SMALL, targets)
    embed = split_outputs(SMALL, raw)["embed"][0].numpy()
    # the core cut bar 1 into its two pieces, bar 2 and bar 3 (four labels in one region)
    labels = ids.astype(np.int32).copy()
    labels[(ids == 1) & (np.arange(80)[None, :] > 32)] = 4
    regions = (ids > 0).astype(np.int32)
    lo, hi = merge_by_embedding(labels, embed, regions, threshold=1.5)
    assert list(zip(lo.tolist(), hi.tolist(), strict=True)) == [(1, 4)]
    # another region never merges, however alike the embeddings
    apart = regions.copy()
    apart[labels == 4] = 2
    lo, _ = merge_by_embedding(labels, embed, apart, threshold=1.5)
    assert lo.size == 0


def test_small_clusters_join_the_nearest_big_one() -> None:
    labels = np.ones((10, 10), np.int32)
    embed = np.zeros((2, 10, 10), np.float32)
    embed[0, :, 5:] = 4.0  # two halves far apart
    embed[1, 0, 0] = 2.6  # one odd pixel in the left half, nearer its own half
    core = np.ones((10, 10), np.float32)
    out, peak = split_by_embedding(
        labels, np.array([0.0, 1.0], np.float32), embed, core, threshold=1.5, min_px=5
    )
    assert sorted(np.unique(out).tolist()) == [1, 2]
    assert out[0, 0] == out[5, 0] == 1
    assert (out[:, 5:] == 2).all()
    assert peak.shape == (3,)
    # nothing to split below min_px
    same, _ = split_by_embedding(
        labels, np.array([0.0, 1.0], np.float32), embed, core, threshold=1.5, min_px=60
    )
    assert (same == 1).all()


def test_the_network_carries_an_embedding_branch() -> None:
    torch.manual_seed(1)
    net = build_model(SMALL).eval()
    out = net(torch.randn(1, 5, 64, 96))
    assert out.shape == (1, SMALL.out_channels, 32, 48)
    assert split_outputs(SMALL, out)["embed"].shape == (1, 4, 32, 48)
    without = replace(SMALL, embed_channels=0)
    assert "embed_channels" not in without.to_dict()  # older weights keep their bytes
    assert ModelSpec.from_dict(without.to_dict()).embed_channels == 0
    assert ModelSpec.from_dict(SMALL.to_dict()) == SMALL
    with pytest.raises(ModelError, match="embed_channels must be >= 0"):
        replace(SMALL, embed_channels=-1)


def test_the_loss_trains_the_embedding_and_needs_instance_ids() -> None:
    ids = _crossing_bars()[:32, :48]
    targets = encode_targets(SMALL, ids, CLASSES)
    torch.manual_seed(0)
    net = build_model(SMALL)
    raw = net(torch.randn(1, 5, 64, 96))
    loss, parts = segmenter_loss(SMALL, raw, stack_targets([targets]))
    assert parts.embed > 0
    loss.backward()  # type: ignore[no-untyped-call]
    grad = net.embed_head[1].weight.grad
    assert grad is not None
    assert float(grad.abs().sum()) > 0
    plain = replace(SMALL, embed_channels=0)
    batch = stack_targets([encode_targets(plain, ids, CLASSES)])
    assert "instance" not in batch
    with pytest.raises(ValueError, match="instance ids"):
        segmenter_loss(SMALL, raw, batch)


def test_embedding_decoding_needs_weights_with_the_branch() -> None:
    plain = replace(SMALL, embed_channels=0)
    raw = ideal_output(plain, encode_targets(plain, _crossing_bars(), CLASSES))
    with pytest.raises(ModelError, match="--embed-channels"):
        decode_outputs(
            plain, raw, frame_width=160, frame_height=120, params=replace(_one_seed(), embed_split=1.5)
        )
    with pytest.raises(ConfigError, match=r"embed_split and segment\.embed_merge must be >= 0"):
        apply_overrides(segmenter="learned", assignments=["segment.embed_split=-1"])


def test_a_deeper_embedding_branch_dilates_its_layers() -> None:
    deep = replace(SMALL, embed_layers=3)
    net = build_model(deep)
    convs = [m for m in net.embed_head.modules() if isinstance(m, torch.nn.Conv2d) and m.groups > 1]
    assert [c.dilation for c in convs] == [(1, 1), (2, 2), (4, 4)]
    out = net.eval()(torch.randn(1, 5, 64, 96))
    assert split_outputs(deep, out)["embed"].shape == (1, 4, 32, 48)
    assert "embed_layers" not in SMALL.to_dict()  # one layer: the bytes of v13 and heap-v1
    assert ModelSpec.from_dict(deep.to_dict()) == deep
    with pytest.raises(ModelError, match=r"embed_layers must be in 1\.\.4"):
        replace(SMALL, embed_layers=0)


def test_coordinate_channels_add_the_pixel_position_to_two_embedding_channels() -> None:
    torch.manual_seed(3)
    net = build_model(SMALL).eval()
    coords = replace(SMALL, embed_coord_px=16.0)
    with_coords = build_model(coords).eval()
    with_coords.load_state_dict(net.state_dict())  # the same weights: only the sum differs
    x = torch.randn(1, 5, 64, 96)
    with torch.no_grad():
        plain = split_outputs(SMALL, net(x))["embed"][0]
        shifted = split_outputs(coords, with_coords(x))["embed"][0]
    diff = (shifted - plain).numpy()
    h, w = diff.shape[1:]
    np.testing.assert_allclose(diff[0], np.broadcast_to((np.arange(w) + 0.5) / 16.0, (h, w)), atol=1e-5)
    np.testing.assert_allclose(
        diff[1], np.broadcast_to(((np.arange(h) + 0.5) / 16.0)[:, None], (h, w)), atol=1e-5
    )
    np.testing.assert_allclose(diff[2:], 0.0, atol=1e-6)
    assert "embed_coord_px" not in SMALL.to_dict()  # off: the bytes of v13 and heap-v1
    assert ModelSpec.from_dict(coords.to_dict()) == coords
    with pytest.raises(ModelError, match="embed_coord_px must be 0"):
        replace(SMALL, embed_coord_px=-1.0)
    with pytest.raises(ModelError, match="embed_channels >= 2"):
        replace(SMALL, embed_channels=0, embed_coord_px=8.0)


def test_the_embedding_weight_scales_only_the_embedding_term() -> None:
    ids = _crossing_bars()[:32, :48]
    batch = stack_targets([encode_targets(SMALL, ids, CLASSES)])
    torch.manual_seed(0)
    raw = build_model(SMALL)(torch.randn(1, 5, 64, 96))
    one, parts = segmenter_loss(SMALL, raw, batch)
    four, parts4 = segmenter_loss(SMALL, raw, batch, embed_weight=4.0)
    assert parts4.embed == parts.embed  # logged unweighted
    assert float((four - one).detach()) == pytest.approx(3.0 * parts.embed, rel=1e-5)


def test_a_local_push_leaves_far_apart_objects_alone() -> None:
    instance = torch.zeros(1, 20, 40, dtype=torch.int64)
    instance[0, 2:8, 2:8] = 1
    instance[0, 2:8, 10:16] = 2  # 2 px from object 1
    instance[0, 12:18, 32:38] = 3  # 17 px from object 2 (Chebyshev), 25 px from object 1
    embed = torch.zeros(1, 4, 20, 40)  # one embedding for all: every pushed pair costs (2·δd)²
    full = (2 * EMBED_PUSH_MARGIN) ** 2
    assert float(discriminative_loss(embed, instance)) == pytest.approx(full, rel=1e-4)
    # within 4 px only objects 1 and 2 are pushed; the mean is over the pairs pushed
    assert float(discriminative_loss(embed, instance, push_radius_px=4)) == pytest.approx(full, rel=1e-4)
    apart = embed.clone()
    apart[0, 0, instance[0] >= 2] = 2 * EMBED_PUSH_MARGIN  # 1 apart from 2 and 3, 2 and 3 alike
    assert float(discriminative_loss(apart, instance, push_radius_px=4)) < 0.01
    # within 20 px the pairs (1, 2) and (2, 3); every pair: (1, 3) too, apart
    assert float(discriminative_loss(apart, instance, push_radius_px=20)) == pytest.approx(full / 2, rel=1e-3)
    assert float(discriminative_loss(apart, instance)) == pytest.approx(full / 3, rel=1e-3)
    _, parts = segmenter_loss(
        SMALL, torch.zeros(1, SMALL.out_channels, 20, 40), {**_zero_batch(instance)}, embed_push_px=4
    )
    assert parts.embed == pytest.approx(full, rel=1e-4)


def _zero_batch(instance: torch.Tensor) -> dict[str, torch.Tensor]:
    """Targets of an empty scene with ``instance`` as the instance ids (the embedding term only)."""
    n, h, w = instance.shape
    targets = encode_targets(SMALL, np.zeros((h, w), np.uint8), {})
    batch = stack_targets([targets] * n)
    batch["instance"] = instance
    return batch


def test_a_merge_gap_keeps_far_apart_instances_of_one_region_apart() -> None:
    ids = _crossing_bars()
    embed = split_outputs(SMALL, ideal_output(SMALL, encode_targets(SMALL, ids, CLASSES)))["embed"][0].numpy()
    labels = ids.astype(np.int32).copy()
    labels[(ids == 1) & (np.arange(80)[None, :] > 32)] = 4  # bar 1 in two pieces, 4 px apart
    labels[(ids == 1) & (np.arange(80)[None, :] > 60)] = 5  # and a third, 28 px from the first
    regions = (ids > 0).astype(np.int32)
    pairs = merge_by_embedding(labels, embed, regions, threshold=1.5)
    assert list(zip(*(p.tolist() for p in pairs), strict=True)) == [(1, 4), (1, 5), (4, 5)]
    near = merge_by_embedding(labels, embed, regions, threshold=1.5, max_gap_px=6)
    assert list(zip(*(p.tolist() for p in near), strict=True)) == [(1, 4), (4, 5)]


def test_clustering_stops_when_the_leftovers_cannot_make_a_big_cluster() -> None:
    from grasplog.pipeline.learned.embedding import _clusters

    x = np.zeros((12, 2), np.float32)
    x[5:10, 0] = 5.0  # two tight groups of five
    x[10] = (20.0, 0.0)  # and two strays far from everything
    x[11] = (0.0, 20.0)
    order = np.arange(12)
    one_by_one = _clusters(x, order, 1.0)
    assert sorted(np.bincount(one_by_one).tolist()) == [1, 1, 5, 5]
    early = _clusters(x, order, 1.0, min_px=3)
    assert sorted(np.bincount(early).tolist()) == [2, 5, 5]  # the strays share the last cluster
    assert (early[:10] == one_by_one[:10]).all()
