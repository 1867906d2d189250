"""Umeyama / Procrustes similarity (Sim(3)) and rigid (SE(3)) alignment of corresponding point sets.

Finds s, R, t minimising sum_i w_i ||y_i - (s R x_i + t)||^2 (Umeyama 1991):
    mu_x, mu_y = weighted means;  Xc = X - mu_x,  Yc = Y - mu_y
    Sigma = sum_i w_i Yc_i Xc_i^T / sum w;  U, D, V^T = svd(Sigma)
    S = diag(1, 1, sign(det U det V))   (reflection guard),  R = U S V^T
    s = trace(diag(D) S) / sigma_x^2,  sigma_x^2 = sum_i w_i ||Xc_i||^2 / sum w,  t = mu_y - s R mu_x
Degenerate input never raises: pairs with a non-finite coordinate or weight, or weight <= 0, are dropped;
with fewer than 3 usable pairs, or all predicted points identical (sigma_x^2 == 0 up to rounding), or a
non-finite result, the identity (s = 1, R = I, t = 0) is returned with `degenerate=True`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Sim3:
    """y = scale * rotation @ x + translation. rotation (3, 3), translation (3,)."""

    scale: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    degenerate: bool = False

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points of shape (..., 3)."""
        points = np.asarray(points, np.float64)
        return self.scale * points @ self.rotation.T + self.translation

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous matrix of the transform."""
        out = np.eye(4)
        out[:3, :3] = self.scale * self.rotation
        out[:3, 3] = self.translation
        return out


def umeyama_alignment(
    source: np.ndarray,
    target: np.ndarray,
    weights: np.ndarray | None = None,
    with_scale: bool = True,
) -> Sim3:
    """Sim(3) (or SE(3) if `with_scale=False`) taking `source` (N, 3) onto `target` (N, 3).

    weights (N,) optional, non-negative. See the module docstring for the degenerate-input fallback.
    """
    source = np.asarray(source, np.float64).reshape(-1, 3)
    target = np.asarray(target, np.float64).reshape(-1, 3)
    if source.shape != target.shape:
        raise ValueError(f"source {source.shape} and target {target.shape} must have the same shape")
    w = np.ones(len(source)) if weights is None else np.asarray(weights, np.float64).reshape(-1)
    if w.shape[0] != source.shape[0]:
        raise ValueError(f"{w.shape[0]} weights for {source.shape[0]} points")
    usable = np.isfinite(source).all(axis=1) & np.isfinite(target).all(axis=1) & np.isfinite(w) & (w > 0)
    if usable.sum() < 3:
        return Sim3(degenerate=True)
    x, y, w = source[usable], target[usable], w[usable]
    w = w / w.sum()
    mu_x, mu_y = w @ x, w @ y
    xc, yc = x - mu_x, y - mu_y
    var_x = float(w @ (xc**2).sum(axis=1))
    # relative test: identical points leave a rounding-level variance (~1e-32), not exactly 0
    if not var_x > 1e-20 * float(w @ (x**2).sum(axis=1)) or not var_x > 0:
        return Sim3(degenerate=True)
    sigma = (yc * w[:, None]).T @ xc
    try:
        u, d, vt = np.linalg.svd(sigma)
    except np.linalg.LinAlgError:
        return Sim3(degenerate=True)
    reflection = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        reflection[2] = -1.0
    rotation = (u * reflection) @ vt
    scale = float((d * reflection).sum() / var_x) if with_scale else 1.0
    translation = mu_y - scale * rotation @ mu_x
    if not (
        np.isfinite(scale) and scale > 0 and np.isfinite(rotation).all() and np.isfinite(translation).all()
    ):
        return Sim3(degenerate=True)
    return Sim3(scale=scale, rotation=rotation, translation=translation)
