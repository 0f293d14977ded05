"""Damaged photos: the decoders' own stderr lines (libpng, libjpeg, OpenCV's log) become one
message of ours: the error when nothing decodes, a warning when libjpeg decodes anyway."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from igl_face.errors import ImageError
from igl_face.image import read_image


def _photo(tmp_path, ext: str) -> bytearray:
    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.integers(0, 256, (240, 320, 3), dtype=np.uint8), (9, 9), 3)
    path = tmp_path / f"ok{ext}"
    assert cv2.imwrite(str(path), img)
    return bytearray(path.read_bytes())


def test_damaged_png_is_one_error_with_the_decoders_reason(tmp_path, capfd):
    data = _photo(tmp_path, ".png")
    data[len(data) // 2:len(data) // 2 + 64] = b"x" * 64  # inside the compressed pixels
    bad = tmp_path / "bad.png"
    bad.write_bytes(bytes(data))
    with pytest.raises(ImageError, match=r"bad\.png: not a readable image .*libpng") as err:
        read_image(bad)
    assert "\n" not in str(err.value)
    assert capfd.readouterr().err == ""  # nothing of libpng's own on the terminal


def test_garbage_after_a_png_signature_is_one_error(tmp_path, capfd):
    bad = tmp_path / "garbage.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
    with pytest.raises(ImageError, match=r"garbage\.png: not a readable image"):
        read_image(bad)
    assert capfd.readouterr().err == ""


def test_damaged_jpeg_decodes_with_one_warning(tmp_path, capfd):
    data = _photo(tmp_path, ".jpg")
    bad = tmp_path / "cut.jpg"
    bad.write_bytes(bytes(data[: len(data) * 2 // 3]) + b"\xff\xd9")  # the scan cut short, then EOI
    with pytest.warns(UserWarning, match=r"cut\.jpg: damaged image, decoded anyway \(.+\)"):
        img = read_image(bad)
    assert img.shape == (240, 320, 3)
    assert capfd.readouterr().err == ""


def test_a_sound_photo_reads_silently(tmp_path, recwarn, capfd):
    (tmp_path / "sound.jpg").write_bytes(bytes(_photo(tmp_path, ".jpg")))
    assert read_image(tmp_path / "sound.jpg").shape == (240, 320, 3)
    assert not [w for w in recwarn if "damaged" in str(w.message)]
    assert capfd.readouterr().err == ""
