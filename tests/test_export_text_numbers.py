import numpy as np
import pytest

from pano3d.export.text_numbers import TextColumn, format_rows


def _unsigned_zero(token: str) -> str:
    return token[1:] if token.startswith("-") and float(token) == 0 else token


def _python_rows(columns, formats, ends_line):
    lines = []
    for r in range(len(columns[0])):
        values = " ".join(_unsigned_zero(f % c[r]) for f, c in zip(formats, columns))
        lines.append(values + ("\n" if ends_line[r] else " "))
    return lines


def test_integers_and_fixed_point_equal_percent_formatting():
    rng = np.random.default_rng(0)
    ints = np.concatenate([[0, -1, 9, 10, -10, 99999, 2**40], rng.integers(-(10**9), 10**9, 500)])
    # quarter values are exact in binary: no tie at the printed digit is ambiguous
    floats = np.concatenate([[0.0, -0.0, 0.5, -0.25, 1e-7, -3e-7, 12345.75], rng.normal(0, 300, 500)])
    ends_line = rng.random(len(ints)) < 0.3
    text, offsets = format_rows(
        [TextColumn(ints), TextColumn(floats, decimals=6), TextColumn(floats, decimals=0)], ends_line
    )
    expected = _python_rows([ints, floats, floats], ["%d", "%.6f", "%.0f"], ends_line)
    rows = [text[a:b].decode() for a, b in zip(offsets[:-1], offsets[1:])]
    # Python rounds the exact binary value; we round value * 10**d: equal but at rare ties
    mismatched = [(a, b) for a, b in zip(rows, expected) if a != b]
    for ours, reference in mismatched:  # one unit of the last printed digit at most
        for x, y, unit in zip(ours.split(), reference.split(), (0, 1.000001e-6, 1.0)):
            assert abs(float(x) - float(y)) <= unit
    assert len(mismatched) <= 2
    assert text.decode() == "".join(rows)


def test_negative_values_rounding_to_zero_print_without_a_sign():
    text, _ = format_rows([TextColumn(np.array([-1e-9, -0.0004, -0.4]), decimals=3)])
    assert text == b"0.000\n0.000\n-0.400\n"  # Python's %.3f prints "-0.000" for the first two


def test_rows_can_share_a_line_and_offsets_cut_them():
    text, offsets = format_rows(
        [TextColumn(np.array([1, 22, 333])), TextColumn(np.array([4.5, 6.0, 7.25]), decimals=2)],
        ends_line=np.array([False, False, True]),
    )
    assert text == b"1 4.50 22 6.00 333 7.25\n"
    assert offsets.tolist() == [0, 7, 15, 24]


def test_empty_table_and_bad_input():
    text, offsets = format_rows([TextColumn(np.zeros(0, np.int64)), TextColumn(np.zeros(0), decimals=4)])
    assert text == b"" and offsets.tolist() == [0]
    with pytest.raises(ValueError, match="non-finite"):
        format_rows([TextColumn(np.array([np.nan]), decimals=2)])
    with pytest.raises(ValueError, match="same length"):
        format_rows([TextColumn(np.arange(2)), TextColumn(np.arange(3))])
    with pytest.raises(TypeError, match="integer column"):
        format_rows([TextColumn(np.array([1.5]))])
    with pytest.raises(ValueError, match="too large"):
        format_rows([TextColumn(np.array([1e300]), decimals=2)])
