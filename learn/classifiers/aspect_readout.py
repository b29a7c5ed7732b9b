"""A linear readout of a view's aspect from its frozen-encoder features.

:func:`fit_aspect_readout` fits, on views with known aspects (a policy store's or a split's
``aspect_deg``), one affine map from a view's raw features to (cos 2a, sin 2a), a being its aspect mod
180 deg (the target's yaw relative to the view's heading; a target looks the same from opposite
sides to first order, so the doubled angle is what the features can hold). The diagnostic's
label-free choosers (:mod:`learn.analysis.choosers`, fitted out of fold) and the V-QF network's
``aspect_input`` (:mod:`learn.rl.vqf`) both use it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["apply_aspect_readout", "fit_aspect_readout", "ridge", "standard_basis"]


def standard_basis(x_train: np.ndarray, components: int):
    """(mean, std, basis [F, <=components]) of the training rows: standardise, then project onto
    their leading principal components (a few thousand episodes cannot fit hundreds of inputs)."""
    mean, std = x_train.mean(axis=0), x_train.std(axis=0) + 1e-6
    z = (x_train - mean) / std
    # the right singular vectors of z, from the eigenvectors of its small Gram matrix z^T z
    values, vectors = np.linalg.eigh(z.T @ z)
    basis = vectors[:, np.argsort(values)[::-1][:components]]
    return mean, std, basis


def ridge(x: np.ndarray, y: np.ndarray, l2: float) -> np.ndarray:
    """Weights [F + 1, O] of a ridge regression of y [V, O] on x [V, F] (last row: the bias, not penalised)."""
    xb = np.concatenate([x, np.ones((len(x), 1))], axis=1)
    penalty = l2 * np.eye(xb.shape[1])
    penalty[-1, -1] = 0.0
    return np.linalg.solve(xb.T @ xb + penalty, xb.T @ y)


def fit_aspect_readout(features: np.ndarray, aspect_deg: np.ndarray, *, l2: float = 1.0,
                       components: int = 64) -> np.ndarray:
    """An affine map from a view's features to its aspect mod 180 deg, as (cos 2a, sin 2a).

    A ridge regression onto (cos 2a, sin 2a) of the views' standardised leading principal
    components, folded back into one affine map of the raw features, so that applying it
    (:func:`apply_aspect_readout`, or the V-QF network's ``aspect_input``) needs no statistics.

    Args:
        features: float [V, F] encoder features of views.
        aspect_deg: float [V] each view's true aspect (target yaw relative to the heading) [deg].

    Returns:
        float64 [F + 1, 2]: rows 0..F-1 the weights, row F the bias.
    """
    x = np.asarray(features, dtype=np.float64)
    two_a = np.radians(2.0 * np.asarray(aspect_deg, dtype=np.float64))
    y = np.stack([np.cos(two_a), np.sin(two_a)], axis=1)
    mean, std, basis = standard_basis(x, components)
    w = ridge(((x - mean) / std) @ basis, y, l2)
    weights = (basis @ w[:-1]) / std[:, None]
    return np.concatenate([weights, (w[-1] - mean @ weights)[None]], axis=0)


def apply_aspect_readout(readout: np.ndarray, features: np.ndarray) -> np.ndarray:
    """float [V, 2]: the unit (cos 2a, sin 2a) that a :func:`fit_aspect_readout` map gives ``features`` [V, F]."""
    out = np.asarray(features, dtype=np.float64) @ readout[:-1] + readout[-1]
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)
