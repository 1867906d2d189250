"""Numeric tables to ASCII in bulk: whole columns are turned into digits with numpy array ops.

COLMAP's text model of a demo holds about 10^6 observations; one Python `%` format per value
costs ~2 s there. Here each column becomes a fixed-width (rows, width) byte matrix plus a mask of
the characters that are kept (no leading zeros, a sign only for negatives), and the kept bytes in
row-major order are the text. Integers print as `%d` does; floats with `decimals` digits as
`%.{decimals}f` does, except that the last digit is rounded from the scaled binary value
(`rint(|x| * 10**decimals)`), which can differ from Python's exact decimal rounding by one unit in
that digit when a value lies on a tie.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_ZERO, _MINUS, _POINT, _SPACE, _NEWLINE = (ord(c) for c in "0-. \n")
_MAX_INT_DIGITS = 18  # |v| < 10**18 fits int64 with room for the digit arithmetic


@dataclass
class TextColumn:
    """One column of a table: values (R,), printed as integers (decimals None) or fixed-point."""

    values: np.ndarray
    decimals: int | None = None


def _digit_block(magnitude: np.ndarray, min_width: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(R,) non-negative int64 -> (R, W) ASCII digits right-aligned, (R, W) mask without leading zeros.

    W: the digits of the largest value, at least `min_width`.
    """
    largest = int(magnitude.max(initial=0))
    width = max(min_width, len(str(largest)))
    if width > _MAX_INT_DIGITS:
        raise ValueError(f"integer part too large for text formatting: {largest}")
    # int32 arithmetic where it fits, one scalar divisor per digit: numpy's fast integer division paths
    rest = magnitude.astype(np.int32 if largest < 2**31 else np.int64)
    digits = np.empty((len(magnitude), width), np.uint8)
    for k in range(width - 1, -1, -1):
        rest, digit = np.divmod(rest, 10)
        digits[:, k] = digit
        digits[:, k] += _ZERO
    num_digits = np.ones(len(magnitude), np.int64)
    for k in range(1, width):
        num_digits += magnitude >= 10**k
    keep = np.arange(width)[None, :] >= (width - num_digits)[:, None]
    return digits, keep


def _column_block(column: TextColumn) -> tuple[np.ndarray, np.ndarray]:
    """(R, W) bytes and keep-mask of one column, sign included."""
    values = np.asarray(column.values)
    if column.decimals is None:
        if not np.issubdtype(values.dtype, np.integer):
            raise TypeError(f"integer column expected, got {values.dtype}")
        values = values.astype(np.int64)
        negative = values < 0
        integer = np.abs(values)
        fraction = None
    else:
        values = values.astype(np.float64)
        if not np.isfinite(values).all():
            raise ValueError("cannot format non-finite values as fixed-point text")
        scale = 10**column.decimals
        magnitude = np.abs(values) * scale
        if magnitude.max(initial=0) >= 10.0**_MAX_INT_DIGITS:
            raise ValueError(f"value too large for {column.decimals}-decimal text: {np.abs(values).max()}")
        scaled = np.rint(magnitude).astype(np.int64)
        negative = (values < 0) & (scaled > 0)
        integer, fraction = np.divmod(scaled, scale)
    rows = len(values)
    sign = np.full((rows, 1), _MINUS, np.uint8)
    digits, keep = _digit_block(integer)
    parts, masks = [sign, digits], [negative[:, None], keep]
    if fraction is not None and column.decimals:
        # a leading 1 keeps the fraction's leading zeros; it is dropped
        frac_digits, _ = _digit_block(fraction + scale, min_width=column.decimals + 1)
        parts += [np.full((rows, 1), _POINT, np.uint8), frac_digits[:, 1:]]
        masks += [np.ones((rows, 1), bool), np.ones((rows, column.decimals), bool)]
    return np.concatenate(parts, axis=1), np.concatenate(masks, axis=1)


def format_rows(columns: list[TextColumn], ends_line: np.ndarray | None = None) -> tuple[bytes, np.ndarray]:
    """Rows of space-separated numbers -> (text, offsets).

    Every row's values are followed by one separator: a newline where `ends_line` (R,) bool is
    true (all rows when None), else a space, so consecutive rows can share a text line.
    offsets (R + 1,) int64: row r is text[offsets[r]:offsets[r + 1]].
    """
    if not columns:
        raise ValueError("format_rows needs at least one column")
    rows = len(columns[0].values)
    if any(len(c.values) != rows for c in columns):
        raise ValueError("all columns must have the same length")
    if ends_line is None:
        ends_line = np.ones(rows, bool)
    parts, masks = [], []
    for i, column in enumerate(columns):
        block, keep = _column_block(column)
        parts.append(block)
        masks.append(keep)
        if i < len(columns) - 1:
            parts.append(np.full((rows, 1), _SPACE, np.uint8))
        else:
            parts.append(np.where(ends_line, _NEWLINE, _SPACE).astype(np.uint8)[:, None])
        masks.append(np.ones((rows, 1), bool))
    table, keep = np.concatenate(parts, axis=1), np.concatenate(masks, axis=1)
    offsets = np.concatenate([[0], np.cumsum(keep.sum(axis=1))]).astype(np.int64)
    return table[keep].tobytes(), offsets
