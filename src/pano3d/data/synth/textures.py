"""Procedural solid textures: the albedo is a function of the 3D surface point.

Because the colour depends only on the world position (and the material), the same surface looks
the same from every view, which is what multi-view matching needs. Colours are drawn from palettes
that several classes share, so the class cannot be read from the colour alone.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

PATTERN_PLAIN, PATTERN_STRIPES, PATTERN_CHECKS, PATTERN_WOOD, PATTERN_BLOTCHES = range(5)

# palette name -> (hue range in [0, 1], saturation range, value range)
PALETTES: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "wood": ((0.05, 0.11), (0.35, 0.75), (0.25, 0.75)),
    "fabric": ((0.0, 1.0), (0.25, 0.8), (0.25, 0.85)),
    "painted": ((0.0, 1.0), (0.08, 0.55), (0.45, 0.95)),
    "metal": ((0.0, 1.0), (0.0, 0.08), (0.3, 0.85)),
    "dark": ((0.0, 1.0), (0.0, 0.4), (0.05, 0.25)),
    "plaster": ((0.05, 0.15), (0.0, 0.18), (0.65, 0.95)),
    "leaf": ((0.2, 0.4), (0.4, 0.85), (0.2, 0.6)),
    "ceramic": ((0.0, 1.0), (0.0, 0.12), (0.8, 0.98)),
}


@dataclass(frozen=True)
class Material:
    """One procedural surface appearance. Colours are linear RGB in [0, 1]."""

    pattern: int
    color_a: tuple[float, float, float]
    color_b: tuple[float, float, float]
    frequency: float  # pattern cycles per metre
    direction: tuple[float, float, float]  # unit vector: stripe normal / wood grain axis
    noise_seed: int


def _random_color(rng: np.random.Generator, palette: str) -> np.ndarray:
    (h0, h1), (s0, s1), (v0, v1) = PALETTES[palette]
    h, s, v = rng.uniform(h0, h1), rng.uniform(s0, s1), rng.uniform(v0, v1)
    return np.array(colorsys.hsv_to_rgb(h, s, v)) ** 2.2  # sRGB-ish -> linear


def random_material(
    rng: np.random.Generator,
    palettes: tuple[str, ...],
    patterns: tuple[int, ...] = (0, 1, 2, 3, 4),
) -> Material:
    """Draw a material whose colours come from one of `palettes` and pattern from `patterns`."""
    palette = palettes[int(rng.integers(len(palettes)))]
    pattern = int(patterns[int(rng.integers(len(patterns)))])
    color_a = _random_color(rng, palette)
    if rng.random() < 0.5:  # a darker / lighter shade of the same colour
        color_b = np.clip(color_a * rng.uniform(0.35, 0.8), 0.0, 1.0)
    else:  # a second colour from any palette
        color_b = _random_color(rng, palettes[int(rng.integers(len(palettes)))])
    direction = rng.normal(size=3)
    if rng.random() < 0.6:  # mostly axis-aligned grain / stripes, like real furniture
        direction = np.eye(3)[int(rng.integers(3))] + 0.1 * direction
    direction /= np.linalg.norm(direction)
    return Material(
        pattern=pattern,
        color_a=tuple(float(c) for c in color_a),
        color_b=tuple(float(c) for c in color_b),
        frequency=float(rng.uniform(2.0, 12.0)),
        direction=tuple(float(c) for c in direction),
        noise_seed=int(rng.integers(1, 2**31 - 1)),
    )


class MaterialTable:
    """Column arrays of a list of materials, for vectorised shading."""

    def __init__(self, materials: list[Material]):
        self.materials = list(materials)
        self.pattern = np.array([m.pattern for m in materials], dtype=np.int64)
        self.color_a = np.array([m.color_a for m in materials], dtype=np.float32).reshape(-1, 3)
        self.color_b = np.array([m.color_b for m in materials], dtype=np.float32).reshape(-1, 3)
        self.frequency = np.array([m.frequency for m in materials], dtype=np.float32)
        self.direction = np.array([m.direction for m in materials], dtype=np.float32).reshape(-1, 3)
        # each material reads the shared noise table at its own offset, so textures differ
        self.noise_offset = (
            np.array([np.random.default_rng(m.noise_seed).uniform(0, _NOISE_SIZE, 3) for m in materials])
            .reshape(-1, 3)
            .astype(np.float32)
        )


_NOISE_BITS = 7  # the noise table has 2**7 = 128 cells per axis and wraps around
_NOISE_SIZE = 1 << _NOISE_BITS
_noise_table: np.ndarray | None = None


def _table() -> np.ndarray:
    """Smooth periodic Gaussian noise on a 128^3 grid, values mostly in [0, 1]; built once per process."""
    global _noise_table
    if _noise_table is None:
        white = np.random.default_rng(20240613).standard_normal((_NOISE_SIZE,) * 3).astype(np.float32)
        smooth = ndimage.gaussian_filter(white, sigma=1.5, mode="wrap")
        smooth = (smooth - smooth.mean()) / smooth.std()
        _noise_table = np.clip(0.5 + 0.2 * smooth, 0.0, 1.0).astype(np.float32).ravel()
    return _noise_table


def lattice_noise(points: np.ndarray) -> np.ndarray:
    """Trilinear lookup in the periodic noise table (features ~4 cells wide). points (M, 3) cells -> (M,)."""
    table = _table()
    base = np.floor(points)
    frac = (points - base).astype(np.float32)
    cell = base.astype(np.int64) & (_NOISE_SIZE - 1)
    nxt = (cell + 1) & (_NOISE_SIZE - 1)
    xs = (cell[:, 0] << (2 * _NOISE_BITS), nxt[:, 0] << (2 * _NOISE_BITS))
    ys = (cell[:, 1] << _NOISE_BITS, nxt[:, 1] << _NOISE_BITS)
    zs = (cell[:, 2], nxt[:, 2])
    fx, fy, fz = frac[:, 0], frac[:, 1], frac[:, 2]
    gz = 1 - fz

    def along_z(x, y):  # x + y once per corner pair; np.take: same values as table[...], faster
        xy = x + y
        return np.take(table, xy + zs[0]) * gz + np.take(table, xy + zs[1]) * fz

    near = along_z(xs[0], ys[0]) * (1 - fy) + along_z(xs[0], ys[1]) * fy
    far = along_z(xs[1], ys[0]) * (1 - fy) + along_z(xs[1], ys[1]) * fy
    return near * (1 - fx) + far * fx


def fractal_noise(points: np.ndarray, octaves: int = 2) -> np.ndarray:
    """Sum of `octaves` noise layers, each ~twice the frequency and half the amplitude; in [0, 1]."""
    total, amplitude, norm = np.zeros(len(points), dtype=np.float32), 1.0, 0.0
    for octave in range(octaves):
        total += amplitude * lattice_noise(points * (2.03**octave) + 17.0 * octave)
        norm += amplitude
        amplitude *= 0.5
    return total / np.float32(norm)


def albedo(points: np.ndarray, material_index: np.ndarray, table: MaterialTable) -> np.ndarray:
    """Linear RGB albedo of surface points. points (M, 3) world metres, material_index (M,) -> (M, 3)."""
    if len(points) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    points = points.astype(np.float32)
    pattern = table.pattern[material_index]
    freq = table.frequency[material_index][:, None]
    offset = table.noise_offset[material_index]
    scaled = points * freq
    noise = fractal_noise(scaled * 1.5 + offset)
    mix = 0.6 * noise  # PATTERN_PLAIN; the other patterns are computed only where they are used
    for kind in (PATTERN_STRIPES, PATTERN_CHECKS, PATTERN_WOOD, PATTERN_BLOTCHES):
        where = np.flatnonzero(pattern == kind)
        if len(where) == 0:
            continue
        p, n = scaled[where], noise[where]
        if kind == PATTERN_STRIPES:
            along = np.einsum("ij,ij->i", p, table.direction[material_index[where]])
            stripes = 0.5 + 0.5 * np.sin(np.float32(2 * np.pi) * along + 4.0 * n)
            mix[where] = np.clip((stripes - 0.5) * 3.0 + 0.5, 0.0, 1.0)
        elif kind == PATTERN_CHECKS:
            mix[where] = np.floor(p + 1e-4).astype(np.int64).sum(axis=1) & 1
        elif kind == PATTERN_WOOD:
            axis = table.direction[material_index[where]]
            along = np.einsum("ij,ij->i", p, axis)
            radial = np.linalg.norm(p - along[:, None] * axis, axis=1)
            mix[where] = np.mod(radial * 0.7 + 3.0 * n, 1.0) ** 2
        else:
            mix[where] = np.clip((n - 0.5) * 5.0 + 0.5, 0.0, 1.0)
    mix = mix[:, None]
    color = (1.0 - mix) * table.color_a[material_index] + mix * table.color_b[material_index]
    fine_grain = lattice_noise(points * 40.0 + offset)
    return np.clip(color * (0.7 + 0.6 * fine_grain[:, None]), 0.0, 1.0, dtype=np.float32)
