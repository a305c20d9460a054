"""Reading gray-level images and numeric arrays (labflow.io.bitmap): exact values, hostile files refused."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import tifffile

from labflow.errors import InputError
from labflow.io.bitmap import read_gray_image, read_image_array, write_png


def test_a_16_bit_png_reads_back_exactly(tmp_path):
    gray = np.random.default_rng(0).integers(0, 1024, (37, 53)).astype(np.uint16)
    path = tmp_path / "g.png"
    write_png(path, gray.shape, [gray[:20], gray[20:]])
    back = read_gray_image(path)
    assert back.dtype == np.uint16
    np.testing.assert_array_equal(back, gray)


def test_a_gray_image_saved_as_colour_is_accepted_and_a_colour_one_refused(tmp_path):
    gray = np.arange(60, dtype=np.uint8).reshape(6, 10)
    cv2.imwrite(str(tmp_path / "rgb.png"), np.stack([gray] * 3, -1))
    np.testing.assert_array_equal(read_gray_image(tmp_path / "rgb.png"), gray)
    colour = np.stack([gray, gray, gray + 1], -1)
    cv2.imwrite(str(tmp_path / "colour.png"), colour)
    with pytest.raises(InputError, match="colour image whose channels differ"):
        read_gray_image(tmp_path / "colour.png")


def test_float_tiffs_must_hold_whole_non_negative_levels(tmp_path):
    tifffile.imwrite(tmp_path / "whole.tif", np.array([[0.0, 3.0], [70000.0, 1.0]], np.float32))
    back = read_gray_image(tmp_path / "whole.tif")
    assert back.dtype == np.uint32 and back.tolist() == [[0, 3], [70000, 1]]
    for name, values in (("half.tif", [[0.5, 1.0]]), ("negative.tif", [[-1.0, 1.0]])):
        tifffile.imwrite(tmp_path / name, np.array(values, np.float32))
        with pytest.raises(InputError, match="non-integer or negative values"):
            read_gray_image(tmp_path / name)


def test_a_file_that_is_no_image_is_refused(tmp_path):
    (tmp_path / "fake.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    with pytest.raises(InputError, match="is not an image OpenCV can read"):
        read_gray_image(tmp_path / "fake.png")


def test_npy_arrays_load_as_float64_and_only_numbers(tmp_path):
    a = np.random.default_rng(1).random((5, 7)).astype(np.float32)
    np.save(tmp_path / "a.npy", a)
    back = read_image_array(tmp_path / "a.npy")
    assert back.dtype == np.float64
    np.testing.assert_array_equal(back, a.astype(np.float64))
    np.save(tmp_path / "words.npy", np.array([["a", "b"]]))
    with pytest.raises(InputError, match="holds <U1 values; a target needs numbers"):
        read_image_array(tmp_path / "words.npy")
    np.save(tmp_path / "objects.npy", np.array([{"x": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match="is not a plain numeric .npy array"):
        read_image_array(tmp_path / "objects.npy")
    gray = np.arange(12, dtype=np.uint8).reshape(3, 4)
    cv2.imwrite(str(tmp_path / "g.png"), gray)
    np.testing.assert_array_equal(read_image_array(tmp_path / "g.png"), gray.astype(np.float64))
