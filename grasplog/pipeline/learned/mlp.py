"""Small fitted networks in numpy: one hidden layer of rectified units over standardised
features, with a logistic output (:func:`fit_mlp`) or a softmax over classes
(:func:`fit_softmax_mlp`).

The heap pass's mask-quality model (:mod:`grasplog.pipeline.learned.quality`) and its
class model (:mod:`grasplog.pipeline.learned.classes`) are such networks. They are fitted
full-batch with AdamW from a seeded generator, and every sum is an ``einsum`` without
optimisation, which sums in a fixed order on one thread whatever BLAS would do: the same
rows give the same model, bit for bit. No torch here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from grasplog.errors import ModelError

__all__ = [
    "FitSettings",
    "fit_mlp",
    "fit_softmax_mlp",
    "mlp_forward",
    "read_layers",
    "sigmoid",
    "softmax",
    "softmax_forward",
]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class FitSettings:
    """How :func:`fit_mlp` and :func:`fit_softmax_mlp` train (full-batch AdamW on the
    cross-entropy)."""

    hidden: int = 32
    epochs: int = 400
    learning_rate: float = 3e-3
    weight_decay: float = 1e-2
    seed: int = 0


def sigmoid(z: Array) -> Array:
    """The logistic function, clipped so that it never overflows."""
    return np.asarray(1.0 / (1.0 + np.exp(-np.clip(z, -40.0, 40.0))), np.float64)


def softmax(logits: Array) -> Array:
    """Row-wise softmax of ``logits`` (n × classes)."""
    e = np.exp(logits - logits.max(axis=1, keepdims=True))
    return np.asarray(e / e.sum(axis=1, keepdims=True), np.float64)


def mlp_forward(z: Array, w1: Array, b1: Array, w2: Array, b2: float) -> tuple[Array, Array]:
    """(hidden activations, logits) of standardised rows ``z``, one logit per row."""
    hidden = np.maximum(np.einsum("nd,dh->nh", z, w1) + b1, 0.0)
    return hidden, np.einsum("nh,h->n", hidden, w2) + b2


def softmax_forward(z: Array, w1: Array, b1: Array, w2: Array, b2: Array) -> tuple[Array, Array]:
    """(hidden activations, logits) of standardised rows ``z``, one logit per row and class
    (``w2``: units × classes)."""
    hidden = np.maximum(np.einsum("nd,dh->nh", z, w1) + b1, 0.0)
    return hidden, np.einsum("nh,hk->nk", hidden, w2) + b2


def _standardise(features: Array) -> tuple[Array, Array, Array]:
    """(mean, scale, standardised rows); the first column, the bias, is left as it is."""
    if features.shape[0] == 0:
        msg = "a fit needs at least one row of features"
        raise ModelError(msg)
    mean = features.mean(axis=0)
    scale = features.std(axis=0)
    scale[scale < 1e-9] = 1.0
    mean[0], scale[0] = 0.0, 1.0
    return mean, scale, (features - mean) / scale


def _adamw(
    params: list[Array],
    gradients: Callable[[list[Array]], list[Array]],
    settings: FitSettings,
) -> list[Array]:
    """``params`` (hidden weights, hidden bias, output weights, output bias) after
    ``settings.epochs`` full-batch AdamW steps; the weights decay, the biases do not."""
    decayed = (True, False, True, False)
    first = [np.zeros_like(p) for p in params]
    second = [np.zeros_like(p) for p in params]
    beta1, beta2, eps = 0.9, 0.999, 1e-8
    for step in range(1, settings.epochs + 1):
        for i, g in enumerate(gradients(params)):
            if decayed[i]:
                params[i] = params[i] * (1.0 - settings.learning_rate * settings.weight_decay)
            first[i] = beta1 * first[i] + (1 - beta1) * g
            second[i] = beta2 * second[i] + (1 - beta2) * g * g
            m_hat = first[i] / (1 - beta1**step)
            v_hat = second[i] / (1 - beta2**step)
            params[i] = params[i] - settings.learning_rate * m_hat / (np.sqrt(v_hat) + eps)
    return params


def fit_mlp(
    features: Array, targets: Array, settings: FitSettings = FitSettings()
) -> tuple[Array, Array, Array, Array, Array, float]:
    """(mean, scale, hidden weights, hidden bias, output weights, output bias) of the
    logistic model fitted to ``targets`` (0..1 per row). The first column is the bias
    feature (left unstandardised). The initial weights come from ``settings.seed``'s own
    generator: the same rows give the same model. On the heap pass's instances of
    validation scenes it ranks them better than a logistic regression on the same
    features (AUC 0.947 against 0.927, MODELS.md)."""
    mean, scale, z = _standardise(features)
    n, d = z.shape
    rng = np.random.default_rng(settings.seed)
    h = settings.hidden
    share = float(np.clip(targets.mean(), 1e-3, 1 - 1e-3))
    params = [
        rng.normal(0.0, math.sqrt(2.0 / d), (d, h)),
        np.zeros(h),
        rng.normal(0.0, math.sqrt(1.0 / h), h),
        np.array([math.log(share / (1.0 - share))]),
    ]

    def gradients(p: list[Array]) -> list[Array]:
        w1, b1, w2, b2 = p
        hidden, logit = mlp_forward(z, w1, b1, w2, float(b2[0]))
        g_logit = (sigmoid(logit) - targets) / n
        g_hidden = np.einsum("n,h->nh", g_logit, w2) * (hidden > 0)
        return [
            np.einsum("nd,nh->dh", z, g_hidden),
            g_hidden.sum(axis=0),
            np.einsum("nh,n->h", hidden, g_logit),
            np.array([g_logit.sum()]),
        ]

    w1, b1, w2, b2 = _adamw(params, gradients, settings)
    return mean, scale, w1, b1, w2, float(b2[0])


def fit_softmax_mlp(
    features: Array, labels: npt.NDArray[np.int64], classes: int, settings: FitSettings = FitSettings()
) -> tuple[Array, Array, Array, Array, Array, Array]:
    """(mean, scale, hidden weights, hidden bias, output weights (units × classes),
    output biases) of the softmax model fitted to ``labels`` (a class index per row, in
    ``0..classes-1``). The output biases start at the log of each class's share (a class
    with no row starts at the log of one row's share), so that the first step predicts
    the classes' frequencies; as :func:`fit_mlp`, the same rows give the same model."""
    if labels.size and (labels.min() < 0 or labels.max() >= classes):
        msg = f"class labels must lie in 0..{classes - 1}, got {int(labels.min())}..{int(labels.max())}"
        raise ModelError(msg)
    mean, scale, z = _standardise(features)
    n, d = z.shape
    rng = np.random.default_rng(settings.seed)
    h = settings.hidden
    onehot = np.zeros((n, classes))
    onehot[np.arange(n), labels] = 1.0
    share = np.maximum(onehot.sum(axis=0), 1.0) / n
    params = [
        rng.normal(0.0, math.sqrt(2.0 / d), (d, h)),
        np.zeros(h),
        rng.normal(0.0, math.sqrt(1.0 / h), (h, classes)),
        np.log(share),
    ]

    def gradients(p: list[Array]) -> list[Array]:
        w1, b1, w2, b2 = p
        hidden, logits = softmax_forward(z, w1, b1, w2, b2)
        g_logits = (softmax(logits) - onehot) / n
        g_hidden = np.einsum("nk,hk->nh", g_logits, w2) * (hidden > 0)
        return [
            np.einsum("nd,nh->dh", z, g_hidden),
            g_hidden.sum(axis=0),
            np.einsum("nh,nk->hk", hidden, g_logits),
            g_logits.sum(axis=0),
        ]

    w1, b1, w2, b2 = _adamw(params, gradients, settings)
    return mean, scale, w1, b1, w2, b2


def read_layers(
    payload: Mapping[str, Any], *, path: object, features: int, classes: int | None, fix: str
) -> tuple[Array, Array, Array, Array, Array, Array]:
    """(mean, scale, hidden weights, hidden bias, output weights, output bias) of a fitted
    file's ``payload``, checked: ``features`` numbers per hidden unit, one output (a list
    of weights and one bias) when ``classes`` is None, else one list of weights per class
    and a bias per class. Errors name ``path`` and end with ``fix``."""

    def numbers(values: Any, what: str, count: int) -> Array:
        if (
            not isinstance(values, list)
            or len(values) != count
            or not all(isinstance(v, int | float) and math.isfinite(v) for v in values)
        ):
            msg = f"{path}: {what} must be {count} finite numbers; {fix}"
            raise ModelError(msg)
        return np.asarray(values, np.float64)

    d = features
    mean, scale = numbers(payload.get("mean"), "mean", d), numbers(payload.get("scale"), "scale", d)
    if np.any(scale <= 0):
        msg = f"{path}: scale must be positive; {fix}"
        raise ModelError(msg)
    rows = payload.get("hidden_weights")
    if not isinstance(rows, list) or not rows:
        msg = f"{path}: hidden_weights must be one list of {d} numbers per hidden unit; {fix}"
        raise ModelError(msg)
    hidden = len(rows)
    w1 = np.stack([numbers(row, "each row of hidden_weights", d) for row in rows], axis=1)
    b1 = numbers(payload.get("hidden_bias"), "hidden_bias", hidden)
    if classes is None:
        w2 = numbers(payload.get("output_weights"), "output_weights", hidden)
        b2 = payload.get("output_bias")
        if not isinstance(b2, int | float) or not math.isfinite(b2):
            msg = f"{path}: output_bias must be a finite number; {fix}"
            raise ModelError(msg)
        return mean, scale, w1, b1, w2, np.array([float(b2)])
    out_rows = payload.get("output_weights")
    if not isinstance(out_rows, list) or len(out_rows) != classes:
        msg = f"{path}: output_weights must be one list of {hidden} numbers per output ({classes}); {fix}"
        raise ModelError(msg)
    w2 = np.stack([numbers(row, "each row of output_weights", hidden) for row in out_rows], axis=1)
    return mean, scale, w1, b1, w2, numbers(payload.get("output_bias"), "output_bias", classes)
