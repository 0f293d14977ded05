"""Photos of other depths: 16-bit written as JPEG (scaled, not white), float TIFFs (converted or
refused), unknown output extensions (refused before OpenCV)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from igl_face.errors import ImageError
from igl_face.image import read_image, write_image


def _gradient16() -> np.ndarray:
    x = np.linspace(0, 65535, 96)
    img = np.stack([np.tile(x, (64, 1)), np.tile(x[::-1], (64, 1)), np.full((64, 96), 30000.0)], axis=2)
    return np.round(img).astype(np.uint16)


@pytest.mark.parametrize("ext", [".jpg", ".jpeg", ".bmp", ".webp"])
def test_16_bit_to_an_8_bit_format_is_scaled(tmp_path, ext):
    img = _gradient16()
    write_image(tmp_path / f"out{ext}", img)
    back = read_image(tmp_path / f"out{ext}")
    assert back.dtype == np.uint8 and back.shape == img.shape
    expected = img / 257.0
    assert np.abs(back.astype(float) - expected).mean() < 3.0  # JPEG's loss, not a white picture
    assert back.min() < 20 and back.max() > 235


def test_16_bit_png_keeps_its_depth(tmp_path):
    img = _gradient16()
    write_image(tmp_path / "out.png", img)
    np.testing.assert_array_equal(read_image(tmp_path / "out.png"), img)


def test_float_tiff_in_0_1_becomes_16_bit(tmp_path):
    f = np.linspace(0, 1, 64 * 48 * 3, dtype=np.float32).reshape(64, 48, 3)
    assert cv2.imwrite(str(tmp_path / "f.tif"), f[:, :, ::-1])
    img = read_image(tmp_path / "f.tif")
    assert img.dtype == np.uint16
    np.testing.assert_allclose(img / 65535.0, f, atol=1e-4)


@pytest.mark.parametrize("values,match", [(np.float32(3.0), r"values in \[0, 3\]"),
                                          (np.float32(np.nan), "NaN or infinite")])
def test_float_tiff_out_of_range_is_refused(tmp_path, values, match):
    f = np.full((8, 8, 3), values, np.float32)
    f[0, 0] = 0.0
    assert cv2.imwrite(str(tmp_path / "f.tif"), f)
    with pytest.raises(ImageError, match=match):
        read_image(tmp_path / "f.tif")


def test_unknown_or_refused_output_formats(tmp_path):
    img = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ImageError, match=r"out\.xyz: unknown image extension '\.xyz'"):
        write_image(tmp_path / "out.xyz", img)
    with pytest.raises(ImageError, match="cannot write an image of dtype float64"):
        write_image(tmp_path / "out.png", img.astype(float))
    assert list(tmp_path.iterdir()) == []


def test_float_tiff_photo_gives_a_real_overlay(tmp_path):
    """fit on a float32 TIFF of the sample photo: the overlay looks like the photo, not black."""
    from conftest import data_path

    from igl_face.cli import main

    faces = data_path("faces")
    photo = read_image(faces / "image_0010.png")
    f = (photo.astype(np.float32) / 255.0)[:, :, ::-1]
    assert cv2.imwrite(str(tmp_path / "photo.tif"), np.ascontiguousarray(f))
    code = main(["fit", "--image", str(tmp_path / "photo.tif"), "--landmarks", str(faces / "image_0010.pts"),
                 "--out", str(tmp_path / "fit")])
    assert code == 0
    overlay = read_image(tmp_path / "fit" / "overlay.png")
    scale = 257.0 if overlay.dtype == np.uint16 else 1.0
    assert abs(overlay[..., :3].astype(float).mean() / scale - photo[..., :3].mean()) < 25
