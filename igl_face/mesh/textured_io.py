"""Writing textured meshes: Wavefront OBJ + MTL + PNG, and glTF 2.0 binary (``.glb``).

Texture coordinates follow the model's convention (``MorphableModel.texcoords``): ``(u, v)`` in
``[0, 1]`` with ``v`` growing downwards, row 0 of the texture image at ``v = 0``. An OBJ ``vt``
counts ``v`` upwards, so it stores ``1 - v``; glTF counts it downwards, as the model does.

The ``.glb`` is written by hand (numpy and ``struct``; the format is the Khronos glTF 2.0
specification, section 4.4 "Binary glTF Layout"): one buffer holding float32 positions, normals
and texture coordinates, uint32 indices and the PNG texture, one mesh, one unlit-looking PBR
material (metallic 0, roughness 1) whose base colour is the texture. Positions are converted
to metres (glTF's unit) from the model's ``units``; glTF's axes (+y up, the front looking down
+z) are the model's.
"""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np

from igl_face.errors import ImageError, MeshError
from igl_face.files import load_json, write_bytes, write_text

_TO_METRES = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


def _check(V: np.ndarray, F: np.ndarray, uv: np.ndarray, texture: np.ndarray | None) -> tuple:
    V = np.asarray(V, np.float64)
    F = np.asarray(F)
    uv = np.asarray(uv, np.float64)
    if V.ndim != 2 or V.shape[1] != 3 or not np.isfinite(V).all():
        raise MeshError(f"textured mesh: vertices must be finite (n,3), got {V.shape}")
    if (F.ndim != 2 or F.shape[1] != 3 or F.dtype.kind not in "iu"
            or (F.size and (F.min() < 0 or F.max() >= len(V)))):
        raise MeshError(f"textured mesh: faces must be (m,3) indices into the {len(V)} vertices")
    if uv.shape != (len(V), 2) or not np.isfinite(uv).all():
        raise MeshError(f"textured mesh: texture coordinates must be ({len(V)},2), got {uv.shape}")
    if texture is not None:
        t = np.asarray(texture)
        if t.dtype != np.uint8 or t.ndim != 3 or t.shape[2] not in (3, 4):
            raise ImageError(f"textured mesh: texture must be (h,w,3|4) uint8, got {t.shape} {t.dtype}")
    return V, F.astype(np.int64), uv


def png_bytes(image: np.ndarray) -> bytes:
    """PNG encoding of an RGB(A) uint8 image."""
    import cv2

    a = np.asarray(image)
    a = cv2.cvtColor(a, cv2.COLOR_RGBA2BGRA if a.shape[2] == 4 else cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", a)
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 RGB(A)
        raise ImageError("cannot encode the texture as PNG")
    return buf.tobytes()


def write_textured_obj(path: str | os.PathLike[str], V: np.ndarray, F: np.ndarray, uv: np.ndarray,
                       texture: np.ndarray, *, material: str = "face") -> tuple[Path, Path, Path]:
    """Write ``path`` (OBJ with ``vt``), its ``.mtl`` and ``texture.png`` beside it, atomically.

    Parameters
    ----------
    V : (n,3) float64, F : (m,3) int, uv : (n,2) float64 per-vertex texture coordinates (model
        convention, ``v`` down), texture : (h,w,3|4) uint8 RGB(A)

    Returns the paths of the OBJ, MTL and PNG files. The MTL and PNG take the OBJ's stem
    (``mesh.obj`` -> ``mesh.mtl``) and ``texture.png``.
    """
    V, F, uv = _check(V, F, uv, texture)
    obj = Path(path)
    if obj.suffix.lower() != ".obj":
        raise MeshError(f"{os.fspath(path)}: a textured OBJ file must end in .obj")
    mtl = obj.with_suffix(".mtl")
    png = obj.with_name("texture.png")
    lines = [f"mtllib {mtl.name}"]
    body = "\n".join(lines) + "\n"
    body += "".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in V.tolist())
    body += "".join(f"vt {u:.6f} {1.0 - v:.6f}\n" for u, v in uv.tolist())
    body += f"usemtl {material}\n"
    body += "".join(f"f {a}/{a} {b}/{b} {c}/{c}\n" for a, b, c in (F + 1).tolist())
    mtl_text = (f"newmtl {material}\nKa 1.000 1.000 1.000\nKd 1.000 1.000 1.000\nKs 0.000 0.000 0.000\n"
                f"d 1.0\nillum 1\nmap_Kd {png.name}\n")
    write_bytes(png, png_bytes(texture))
    write_text(mtl, mtl_text)
    write_text(obj, body)
    return obj, mtl, png


def glb_bytes(V: np.ndarray, F: np.ndarray, uv: np.ndarray, texture: np.ndarray, *,
              units: str = "mm", normals: np.ndarray | None = None, name: str = "face") -> bytes:
    """The glTF 2.0 binary file of a textured triangle mesh (see the module docstring)."""
    V, F, uv = _check(V, F, uv, texture)
    scale = _TO_METRES.get(units, 1.0)
    pos = np.ascontiguousarray(V * scale, np.float32)
    if normals is None:
        import igl

        normals = igl.per_vertex_normals(V, F)
    nrm = np.ascontiguousarray(np.nan_to_num(np.asarray(normals, np.float64)), np.float32)
    tex = np.ascontiguousarray(uv, np.float32)
    idx = np.ascontiguousarray(F, np.uint32)
    png = png_bytes(texture)
    blobs = [pos.tobytes(), nrm.tobytes(), tex.tobytes(), idx.tobytes(), png]
    views, offset, chunks = [], 0, []
    targets = [34962, 34962, 34962, 34963, None]  # ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, image
    for blob, target in zip(blobs, targets, strict=True):
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(blob)}
        if target is not None:
            view["target"] = target
        views.append(view)
        pad = (-len(blob)) % 4
        chunks.append(blob + b"\0" * pad)
        offset += len(blob) + pad
    binary = b"".join(chunks)
    doc = {
        "asset": {"version": "2.0", "generator": "igl-face"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": name}],
        "meshes": [{"name": name, "primitives": [{
            "attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2},
            "indices": 3, "material": 0, "mode": 4}]}],
        "materials": [{"name": name, "doubleSided": False, "pbrMetallicRoughness": {
            "baseColorTexture": {"index": 0}, "metallicFactor": 0.0, "roughnessFactor": 1.0}}],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
        "images": [{"bufferView": 4, "mimeType": "image/png"}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(pos), "type": "VEC3",
             "min": pos.min(0).tolist(), "max": pos.max(0).tolist()},
            {"bufferView": 1, "componentType": 5126, "count": len(nrm), "type": "VEC3"},
            {"bufferView": 2, "componentType": 5126, "count": len(tex), "type": "VEC2"},
            {"bufferView": 3, "componentType": 5125, "count": int(idx.size), "type": "SCALAR"},
        ],
        "bufferViews": views,
        "buffers": [{"byteLength": len(binary)}],
    }
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * ((-len(js)) % 4)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
            + struct.pack("<I4s", len(binary), b"BIN\0") + binary)


def write_glb(path: str | os.PathLike[str], V: np.ndarray, F: np.ndarray, uv: np.ndarray,
              texture: np.ndarray, *, units: str = "mm") -> Path:
    """Write a textured mesh as a glTF 2.0 binary file (``.glb``), atomically."""
    p = Path(path)
    if p.suffix.lower() != ".glb":
        raise MeshError(f"{os.fspath(path)}: a glTF binary file must end in .glb")
    write_bytes(p, glb_bytes(V, F, uv, texture, units=units))
    return p


def read_glb(path: str | os.PathLike[str]) -> tuple[dict, bytes]:
    """The JSON document and binary chunk of a ``.glb`` file (for checks); ``MeshError`` if bad."""
    data = Path(path).read_bytes()
    if len(data) < 20 or data[:4] != b"glTF":
        raise MeshError(f"{os.fspath(path)}: not a glTF binary file")
    _, version, total = struct.unpack_from("<4sII", data, 0)
    if version != 2 or total != len(data):
        raise MeshError(f"{os.fspath(path)}: glTF version {version}, length {total} of {len(data)} bytes")
    n, kind = struct.unpack_from("<I4s", data, 12)
    if kind != b"JSON":
        raise MeshError(f"{os.fspath(path)}: the first chunk is not JSON")
    doc = load_json(data[20:20 + n], f"{os.fspath(path)}: the glTF JSON chunk", MeshError)
    pos = 20 + n
    binary = b""
    if pos < len(data):
        m, kind = struct.unpack_from("<I4s", data, pos)
        binary = data[pos + 8:pos + 8 + m]
    return doc, binary


__all__ = ["glb_bytes", "png_bytes", "read_glb", "write_glb", "write_textured_obj"]
