"""Cameras from correspondences: every view's own pointmap registered to the others by matches.

Not in the paper. A Pano3D model predicts each view's pointmap in its own camera (the local head)
and one in the first view's frame (the global head); the cameras are the Procrustes fit between
the two. The CPU-trained default model's global head never learned to register views (docs/
results.md, "Which features know correspondences": its cameras barely rotate), while its local
pointmaps are good and a frozen ImageNet CNN's feature maps match most cells between overlapping
views. So this module solves the cameras from those matches instead, on the model's own local
geometry, with no ground truth and no bundle adjustment:

1. descriptors: the frozen EfficientNet-Lite0 stride-8 / 16 / 32 maps on a stride-8 grid, unit
   norm (`pano3d.backbones.image_tokens`' cells);
2. for each frame pair, mutual nearest neighbours of the cells (cosine); the matched cells lifted
   with each view's depth and intrinsics give 3D-3D pairs; a RANSAC similarity (3 points, scale
   free, as views may differ in depth scale) with inliers within `threshold` x the cells' median
   distance from the camera, refitted on its inliers;
3. a maximum spanning tree over the pairs weighted by their inlier counts (a pair without overlap
   cannot be solved alone; its frames are tied through the frames between them), rooted at the
   first frame, which keeps the model's pose: each frame's similarity composed along the tree;
4. Gauss-Seidel sweeps that move each frame to the inlier-weighted mean of what all its solved
   pairs say (`average_over_pairs`), spreading the tree's drift over the other pairs.

Frames in no tree with the first frame keep the model's cameras (`registered` says which did not).
`match_agreement` scores any set of cameras by the share of the matches it explains, so that the
caller can keep the model's own cameras where they are as good (`pano3d.inference.match_cameras`).
Measured in docs/results.md ("Cameras from matches").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree

STRIDE = 8
MIN_INLIERS = 20
THRESHOLD = 0.05  # inlier distance, x the median distance of the second view's cells
ITERATIONS = 256
SWEEPS = 10
EXHAUSTIVE_BELOW = 24  # frames: all pairs up to this many
PARTNERS = 6
NEXT = 2  # and the next frames
AGREEMENT_CELLS = 1.5  # match_agreement: a match is explained within this many cells


@dataclass
class MatchCameras:
    """similarity (N, 4, 4): camera-to-world similarity of each view's own pointmap (scale included);
    registered (N,) bool; edges: (i, j, inliers) of the tree; pair_inliers (N, N) of every pair;
    matches: (i, j) -> the mutual cell matches (ia, ib) of every pair tried."""

    similarity: np.ndarray
    registered: np.ndarray
    edges: list[tuple[int, int, int]] = field(default_factory=list)
    pair_inliers: np.ndarray | None = None
    matches: dict = field(default_factory=dict)

    @property
    def scales(self) -> np.ndarray:
        """(N,) each view's scale: its depth x scale is in the first view's units."""
        return np.cbrt(np.linalg.det(self.similarity[:, :3, :3]))

    @property
    def poses(self) -> np.ndarray:
        """(N, 4, 4) rigid camera-to-world poses."""
        out = np.array(self.similarity, np.float64)
        out[:, :3, :3] /= self.scales[:, None, None]
        return out


def cell_descriptors(net: torch.nn.Module, images: np.ndarray, grid: tuple[int, int]) -> torch.Tensor:
    """images (N, H, W, 3) uint8 -> unit-norm descriptors (N, h*w, C) on `grid` = (h, w)."""
    out = []
    with torch.no_grad():
        for start in range(0, len(images), 8):
            batch = torch.from_numpy(np.ascontiguousarray(images[start : start + 8])).permute(0, 3, 1, 2)
            maps = net(batch.float() / 255.0)
            resized = [F.interpolate(maps[s], grid, mode="bilinear") for s in (8, 16, 32)]
            stacked = torch.cat(resized, dim=1)
            out.append(F.normalize(stacked.flatten(2).transpose(1, 2).float(), dim=-1))
    return torch.cat(out)


def cell_points(depth: np.ndarray, intrinsics: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """depth (H, W), intrinsics (3, 3) -> camera-frame points (h*w, 3) of the cell centres (NaN
    where the depth is not positive)."""
    h, w = grid
    H, W = depth.shape
    ys = ((np.arange(h) + 0.5) * H / h).astype(int).clip(0, H - 1)
    xs = ((np.arange(w) + 0.5) * W / w).astype(int).clip(0, W - 1)
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    z = depth[yy, xx].astype(np.float64)
    z[~(z > 0)] = np.nan
    x = (xx - intrinsics[0, 2]) / intrinsics[0, 0] * z
    y = (yy - intrinsics[1, 2]) / intrinsics[1, 1] * z
    return np.stack([x, y, z], -1).reshape(-1, 3)


def mutual_matches(a: torch.Tensor, b: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Unit descriptors (Ma, C), (Mb, C) -> mutual nearest-neighbour indices (m,), (m,)."""
    sim = a @ b.T
    ab, ba = sim.argmax(1), sim.argmax(0)
    keep = ba[ab] == torch.arange(len(a))
    return torch.nonzero(keep).flatten().numpy(), ab[keep].numpy()


def all_mutual_matches(descriptors: torch.Tensor, pairs: list[tuple[int, int]]) -> dict:
    """`mutual_matches` of every pair (i, j), one matrix product per first frame i (the same
    matches as pair by pair; fewer, larger products)."""
    partners: dict[int, list[int]] = {}
    for i, j in pairs:
        partners.setdefault(i, []).append(j)
    out = {}
    cells = descriptors.shape[1]
    for i, js in partners.items():
        sim = descriptors[i] @ descriptors[js].reshape(-1, descriptors.shape[-1]).T  # (M, k M)
        sim = sim.reshape(cells, len(js), cells)
        ab, ba = sim.argmax(2), sim.argmax(0)  # (M, k): a -> b per partner; (k, M): b -> a
        rows = torch.arange(cells)
        for n, j in enumerate(js):
            keep = ba[n][ab[:, n]] == rows
            out[(i, j)] = (torch.nonzero(keep).flatten().numpy(), ab[keep, n].numpy())
    return out


def umeyama(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Similarity (4, 4) minimising |s R a + t - b| over point pairs (..., n, 3) (batched)."""
    ma, mb = a.mean(-2, keepdims=True), b.mean(-2, keepdims=True)
    a0, b0 = a - ma, b - mb
    u, _, vt = np.linalg.svd(np.swapaxes(b0, -1, -2) @ a0)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.ones(u.shape[:-2] + (3,))
    fix[..., 2] = d
    r = (u * fix[..., None, :]) @ vt
    rotated = a0 @ np.swapaxes(r, -1, -2)
    s = (rotated * b0).sum((-1, -2)) / np.maximum((a0 * a0).sum((-1, -2)), 1e-12)
    out = np.zeros(r.shape[:-2] + (4, 4))
    out[..., :3, :3] = s[..., None, None] * r
    out[..., :3, 3] = mb[..., 0, :] - s[..., None] * np.einsum("...ij,...j->...i", r, ma[..., 0, :])
    out[..., 3, 3] = 1.0
    return out


def ransac_similarity(
    a: np.ndarray, b: np.ndarray, threshold: float, rng: np.random.Generator, iterations: int = ITERATIONS
) -> tuple[np.ndarray | None, np.ndarray]:
    """Similarity T (4, 4) with b ~ T a for point pairs (n, 3), and its (n,) inliers; None under 3."""
    if len(a) < 3:
        return None, np.zeros(len(a), bool)
    picks = np.argpartition(rng.random((iterations, len(a))), 3, axis=1)[:, :3]  # 3 distinct each
    models = umeyama(a[picks], b[picks])  # (I, 4, 4)
    moved = a[None] @ np.swapaxes(models[:, :3, :3], -1, -2) + models[:, None, :3, 3]
    inliers = np.linalg.norm(moved - b[None], axis=-1) < threshold  # (I, n)
    best = int(inliers.sum(1).argmax())
    keep = inliers[best]
    if keep.sum() < 3:
        return models[best], keep
    model = umeyama(a[keep], b[keep])
    keep = np.linalg.norm(a @ model[:3, :3].T + model[:3, 3] - b, axis=-1) < threshold
    return model, keep


def select_pairs(
    descriptors: torch.Tensor, exhaustive_below: int = EXHAUSTIVE_BELOW
) -> list[tuple[int, int]]:
    """The frame pairs to match: all of them up to `exhaustive_below` frames, else each frame with
    its `NEXT` next frames and its `PARTNERS` most similar frames (cosine of the mean descriptors)."""
    num = len(descriptors)
    if num <= exhaustive_below:
        return [(i, j) for i in range(num) for j in range(i + 1, num)]
    means = F.normalize(descriptors.mean(1), dim=-1)
    similarity = (means @ means.T).numpy()
    np.fill_diagonal(similarity, -np.inf)
    chosen = {(i, j) for i in range(num) for j in range(i + 1, min(num, i + 1 + NEXT))}
    for i in range(num):
        for j in np.argsort(-similarity[i])[:PARTNERS]:
            chosen.add((min(i, int(j)), max(i, int(j))))
    return sorted(chosen)


def solve_cameras(
    descriptors: torch.Tensor,
    points: np.ndarray,
    first_pose: np.ndarray,
    seed: int = 0,
    min_inliers: int = MIN_INLIERS,
    threshold: float = THRESHOLD,
    pairs: list[tuple[int, int]] | None = None,
    sweeps: int = SWEEPS,
) -> MatchCameras:
    """descriptors (N, M, C) unit norm; points (N, M, 3) each view's camera-frame cell points (NaN
    invalid); first_pose (4, 4) the first view's camera-to-world pose. pairs: the frame pairs to
    match (None = all)."""
    num = len(points)
    rng = np.random.default_rng(seed)
    pairs = [(i, j) for i in range(num) for j in range(i + 1, num)] if pairs is None else pairs
    inliers = np.zeros((num, num), np.int64)
    transforms: dict[tuple[int, int], np.ndarray] = {}
    matches: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    found = all_mutual_matches(descriptors, pairs)
    for i, j in pairs:
        ia, ib = found[(i, j)]
        matches[(i, j)] = (ia, ib)
        a, b = points[i][ia], points[j][ib]
        ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
        a, b = a[ok], b[ok]
        if len(a) < min_inliers:
            continue
        model, keep = ransac_similarity(a, b, threshold * float(np.median(np.linalg.norm(b, axis=1))), rng)
        if model is None or keep.sum() < min_inliers:
            continue
        inliers[i, j] = inliers[j, i] = int(keep.sum())
        transforms[(i, j)] = model  # camera i -> camera j
        transforms[(j, i)] = np.linalg.inv(model)
    similarity = np.tile(np.asarray(first_pose, np.float64), (num, 1, 1))
    registered = np.zeros(num, bool)
    registered[0] = True
    edges: list[tuple[int, int, int]] = []
    if inliers.any():
        weight = np.where(inliers > 0, inliers.max() + 1 - inliers, 0)
        tree = minimum_spanning_tree(csr_matrix(weight))
        tree = tree + tree.T
        order, parent = breadth_first_order(tree, 0, directed=False, return_predecessors=True)
        for j in order[1:]:
            i = int(parent[j])
            similarity[j] = similarity[i] @ transforms[(j, i)]  # camera j -> camera i -> world
            registered[j] = True
            edges.append((i, int(j), int(inliers[i, j])))
        similarity = average_over_pairs(similarity, registered, transforms, inliers, sweeps)
    return MatchCameras(similarity, registered, edges, inliers, matches)


def match_agreement(
    points: np.ndarray,
    intrinsics: np.ndarray,
    similarity: np.ndarray,
    matches: dict,
    grid: tuple[int, int],
    size: tuple[int, int],
    radius_cells: float = AGREEMENT_CELLS,
) -> float:
    """Share of the mutual cell matches that a set of cameras explains: cell a of frame i, lifted
    with its depth (points (N, M, 3), camera frame), moved by similarity (N, 4, 4) camera-to-world
    (scale included) into frame j and projected with intrinsics (N, 3, 3), lands within
    `radius_cells` cells of its matched cell b. Depends on the depth only through the parallax, so
    it can arbitrate between camera sets solved in different ways. grid (h, w); size (H, W)."""
    h, w = grid
    height, width = size
    hits = total = 0
    for (i, j), (ia, ib) in matches.items():
        x = points[i][ia]
        ok = np.isfinite(x).all(1)
        if not ok.any():
            continue
        x, cell = x[ok], ib[ok]
        move = np.linalg.inv(similarity[j]) @ similarity[i]
        cam = x @ move[:3, :3].T + move[:3, 3]
        K = intrinsics[j]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2]
            v = K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]
        target_u = np.floor((cell % w + 0.5) * width / w)  # the pixels `cell_points` lifted
        target_v = np.floor((cell // w + 0.5) * height / h)
        distance = np.hypot((u - target_u) * w / width, (v - target_v) * h / height)  # in cells
        hits += int(((cam[:, 2] > 0) & (distance <= radius_cells)).sum())
        total += len(x)
    return hits / total if total else 0.0


def average_over_pairs(
    similarity: np.ndarray, registered: np.ndarray, transforms: dict, inliers: np.ndarray, sweeps: int
) -> np.ndarray:
    """Gauss-Seidel sweeps over the frames (the first fixed): each registered frame's similarity
    becomes the inlier-weighted mean of what its registered partners' similarities and the pair
    transforms say it is (rotations: the chordal mean; scales: the geometric mean; positions: the
    mean), so that the tree's drift is spread over every solved pair, not only the tree's."""
    out = np.array(similarity, np.float64)
    for _ in range(sweeps):
        for j in np.flatnonzero(registered)[1:]:
            partners = [i for i in np.flatnonzero(registered) if i != j and (j, i) in transforms]
            if not partners:
                continue
            w = np.array([inliers[i, j] for i in partners], np.float64)
            candidates = np.stack([out[i] @ transforms[(j, i)] for i in partners])
            scale = np.cbrt(np.linalg.det(candidates[:, :3, :3]))
            rotations = candidates[:, :3, :3] / scale[:, None, None]
            u, _, vt = np.linalg.svd(np.einsum("k,kij->ij", w, rotations))
            d = np.sign(np.linalg.det(u @ vt))
            rotation = u @ np.diag([1.0, 1.0, d]) @ vt
            mean_scale = float(np.exp(np.average(np.log(scale), weights=w)))
            out[j, :3, :3] = mean_scale * rotation
            out[j, :3, 3] = np.average(candidates[:, :3, 3], axis=0, weights=w)
    return out
