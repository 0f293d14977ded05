"""Image sizes from file headers, without decoding the image (PNG, JPEG, PPM/PGM/PBM, BMP).

A batch over a million photos needs only their sizes; decoding each (as OpenCV does) would cost
far more than the fit. These readers look at the first bytes only: the PNG ``IHDR`` chunk, the
JPEG start-of-frame marker (scanning the marker segments, never the entropy-coded data), the
Netpbm text header and the BMP info header.
"""

from __future__ import annotations

import os
import struct

from igl_face.errors import ImageError

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".pbm", ".pnm", ".bmp")
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def image_size_from_header(path: str | os.PathLike[str]) -> tuple[int, int]:
    """``(width, height)`` in pixels of the image file at ``path``, read from its header.

    Raises ``ImageError`` naming the file for a missing or unreadable file, an unknown format or a
    truncated or malformed header.
    """
    from igl_face.files import check_input_file

    p = os.fspath(path)
    check_input_file(p, ImageError)  # a FIFO would block the open, a folder or a device is no image
    try:
        with open(p, "rb") as fh:
            head = fh.read(32)
            if head.startswith(b"\x89PNG\r\n\x1a\n"):
                size = _png(head)
            elif head.startswith(b"\xff\xd8"):
                size = _jpeg(fh)
            elif head[:1] == b"P" and head[1:2] in b"123456":
                size = _netpbm(head + fh.read(4096))
            elif head.startswith(b"BM"):
                size = _bmp(head)
            else:
                raise ImageError(f"{p}: not a PNG, JPEG, PPM/PGM or BMP image")
    except OSError as exc:
        raise ImageError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except (struct.error, ValueError, IndexError):
        raise ImageError(f"{p}: truncated or malformed image header") from None
    if size is None or size[0] <= 0 or size[1] <= 0:
        raise ImageError(f"{p}: truncated or malformed image header")
    return size


def _png(head: bytes) -> tuple[int, int] | None:
    if head[12:16] != b"IHDR":
        return None
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def _jpeg(fh) -> tuple[int, int] | None:  # noqa: ANN001 (a binary file object)
    fh.seek(2)
    while True:
        b = fh.read(1)
        while b and b != b"\xff":  # skip to the next marker
            b = fh.read(1)
        while b == b"\xff":
            b = fh.read(1)
        if not b:
            return None
        marker = b[0]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            continue  # markers without a length
        if marker == 0xD9:
            return None
        (length,) = struct.unpack(">H", fh.read(2))
        if length < 2:
            return None
        if marker in _SOF:
            _precision, h, w = struct.unpack(">BHH", fh.read(5))
            return int(w), int(h)
        fh.seek(length - 2, os.SEEK_CUR)


def _netpbm(data: bytes) -> tuple[int, int] | None:
    tokens: list[bytes] = []
    i = 2
    while len(tokens) < 2 and i < len(data):
        c = data[i : i + 1]
        if c == b"#":
            j = data.find(b"\n", i)
            i = len(data) if j < 0 else j + 1
        elif c.isspace():
            i += 1
        else:
            j = i
            while j < len(data) and not data[j : j + 1].isspace() and data[j : j + 1] != b"#":
                j += 1
            tokens.append(data[i:j])
            i = j
    if len(tokens) < 2 or i >= len(data):
        return None
    return int(tokens[0]), int(tokens[1])


def _bmp(head: bytes) -> tuple[int, int] | None:
    (dib,) = struct.unpack("<I", head[14:18])
    if dib == 12:
        w, h = struct.unpack("<HH", head[18:22])
    else:
        w, h = struct.unpack("<ii", head[18:26])
    return abs(int(w)), abs(int(h))
