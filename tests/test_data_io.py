"""File readers of `pano3d.data.io` that the dataset readers and `eval/dataset_io.py` share."""

from __future__ import annotations

import numpy as np
import pytest

from pano3d.data.io import read_matrix_txt
from pano3d.errors import UserError


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_fixed_shape_matrix_and_its_errors(tmp_path):
    pose = _write(tmp_path, "pose.txt", " ".join(map(str, np.eye(4).ravel())))
    np.testing.assert_array_equal(read_matrix_txt(pose), np.eye(4))
    with pytest.raises(UserError, match=r"k\.txt: expected 16 numbers \(4x4\), got 9"):
        read_matrix_txt(_write(tmp_path, "k.txt", "1 0 0\n0 1 0\n0 0 1\n"))
    with pytest.raises(UserError, match="missing file"):
        read_matrix_txt(tmp_path / "absent.txt")


def test_either_3x3_or_4x4_when_no_shape_is_given(tmp_path):
    k3 = read_matrix_txt(_write(tmp_path, "k3.txt", "500 0 32\n0 500 24\n0 0 1\n"), shape=None)
    k4 = read_matrix_txt(_write(tmp_path, "k4.txt", "500 0 32 0\n0 500 24 0\n0 0 1 0\n0 0 0 1\n"), shape=None)
    assert k3.shape == (3, 3) and k4.shape == (4, 4)
    np.testing.assert_array_equal(k4[:3, :3], k3)
    with pytest.raises(UserError, match=r"expected 9 or 16 numbers \(3x3 or 4x4\), got 6"):
        read_matrix_txt(_write(tmp_path, "bad.txt", "1 2 3\n4 5 6\n"), shape=None)


def test_non_finite_values_only_where_allowed(tmp_path):
    lost = _write(tmp_path, "lost.txt", " ".join(["-inf"] * 16))
    with pytest.raises(UserError, match="non-finite"):
        read_matrix_txt(lost)
    assert np.isneginf(read_matrix_txt(lost, allow_nonfinite=True)).all()
