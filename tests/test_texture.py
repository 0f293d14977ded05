"""Texture extraction: known textures recovered, occlusion, no background bleeding, no aliasing,
merging by view angle, the textured OBJ/MTL/PNG and GLB writers, and the CLI's --texture."""

from __future__ import annotations

import json
import struct
import types

import numpy as np
import pytest
from conftest import data_path

from igl_face.errors import IglFaceError, ImageError, MeshError, ModelError
from igl_face.fitting.camera import Camera, rotation_from_euler
from igl_face.fitting.model import MorphableModel
from igl_face.fitting.texture import extract_texture, merge_textures, render_texture, texture_coverage
from igl_face.mesh.textured_io import glb_bytes, read_glb, write_glb, write_textured_obj


@pytest.fixture(scope="module")
def relief():
    """A height-field 'face' (a dome with a tall nose) with planar texture coordinates."""
    n = 81
    c = np.linspace(-60.0, 60.0, n)
    X, Y = np.meshgrid(c, -c)  # row 0 at the top (y up)
    Z = 30.0 * (1 - (X**2 + Y**2) / 7200.0) + 45.0 * np.exp(-(X**2 + Y**2) / (2 * 9.0**2))
    V = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    F = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, d, e = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            F += [[a, d, b], [b, d, e]]  # counter-clockwise seen from +z: normals face the viewer
    uv = np.column_stack([(X.ravel() + 60) / 120, (60 - Y.ravel()) / 120])
    lm = np.full(68, -1)
    lm[[30, 36, 45, 48, 54]] = [n * n // 2, 20 * n + 25, 20 * n + 55, 60 * n + 30, 60 * n + 50]
    model = MorphableModel(V, np.zeros((V.size, 1)), np.ones(1), np.zeros((V.size, 0)), np.array(F), lm,
                           np.array([0]), np.array([1]), name="relief", texcoords=uv)
    return model


def result_of(model, cam, size):
    return types.SimpleNamespace(model=model, vertices=model.mean, camera=cam, image_size=size)


def pattern(size=512, squares=8):
    c = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(c, c)
    check = ((np.floor(u * squares) + np.floor(v * squares)) % 2)[:, :, None]
    rgb = np.stack([20 + 0 * u, 60 + 150 * u, 60 + 150 * v], axis=2) + 40 * check
    return np.clip(rgb, 0, 255).astype(np.uint8)


def render(model, cam, tex, size=(400, 400), bg=(255, 0, 0)):
    back = np.empty((size[1], size[0], 3), np.uint8)
    back[:] = bg
    img, _ = render_texture(model.mean, model.faces, model.texcoords, tex, cam, size, background=back)
    return img


def test_recovers_known_texture_frontal(relief):
    tex = pattern()
    cam = Camera(2.5, np.eye(3), [200.0, 200.0])
    img = render(relief, cam, tex)
    out = extract_texture(result_of(relief, cam, (400, 400)), img, size=512)
    a = out[:, :, 3]
    seen = a == 255
    assert seen.mean() > 0.85, "most of a frontal relief is seen within 60 degrees"
    err = np.abs(out[:, :, :3].astype(float) - tex.astype(float)).mean(2)
    # away from the checker edges (where the photo itself is blurred by its pixels) the colour is exact
    c = (np.arange(512) + 0.5) / 512 * 8
    edge = np.minimum(np.abs(c - np.round(c))[None, :], np.abs(c - np.round(c))[:, None]) < 0.15
    assert np.median(err[seen & ~edge]) < 3.0
    assert err[seen].mean() < 10.0


def height(x, y):
    return 30.0 * (1 - (x**2 + y**2) / 7200.0) + 45.0 * np.exp(-(x**2 + y**2) / (2 * 9.0**2))


def test_occluded_and_grazing_texels_are_empty(relief):
    tex = pattern()
    for yaw in (55.0, -55.0):
        cam = Camera(2.5, rotation_from_euler(yaw, 0.0, 0.0), [200.0, 200.0])
        img = render(relief, cam, tex)
        out, w = extract_texture(result_of(relief, cam, (400, 400)), img, size=256, max_angle=75,
                                 return_weight=True)
        a = out[:, :, 3]
        # ground truth along the middle row (y = 0) by marching the ray towards the viewer
        u = (np.arange(256) + 0.5) / 256
        x = u * 120 - 60
        P = np.column_stack([x, np.zeros_like(x), height(x, 0.0)])
        d = cam.depth_axis
        t = np.linspace(0.5, 150, 600)
        Q = P[:, None, :] + t[None, :, None] * d
        occluded = (height(Q[..., 0], Q[..., 1]) > Q[..., 2] + 0.2).any(1)
        normal = np.column_stack([-np.gradient(height(x, 0.0), x), np.zeros_like(x), np.ones_like(x)])
        cosang = normal @ d / np.linalg.norm(normal, axis=1)
        inner = (np.abs(x) < 58)
        near_edge = np.convolve(occluded.astype(float), np.ones(5), "same") % 5 != 0  # 2 texels of a change
        row = a[128]
        assert occluded.sum() > 5
        assert (row[occluded & ~near_edge & inner] == 0).all(), "texels behind the nose must be left out"
        # (the ridge of the nose, |x| < 4, is where the mesh normals differ most from the analytic ones)
        free = ~occluded & ~near_edge & (np.abs(x) < 55) & (np.abs(x) > 4)
        free &= cosang > np.cos(np.radians(58))
        assert (row[free] == 255).all(), "visible texels facing the camera must be kept"
        beyond = inner & (cosang < np.cos(np.radians(77)))
        assert (row[beyond] == 0).all(), "texels beyond max_angle must be left out"
        assert ((w > 0) == (a > 0)).all() and w.max() <= 1.0


def test_no_background_bleeds_in(relief):
    tex = pattern()  # red channel 20-60: never as red as the background
    for yaw in (0.0, 40.0):
        cam = Camera(1.2, rotation_from_euler(yaw, 10.0, 0.0), [200.0, 200.0])
        img = render(relief, cam, tex)
        out = extract_texture(result_of(relief, cam, (400, 400)), img, size=512)
        seen = out[:, :, 3] > 0
        assert seen.any()
        assert out[seen, 0].max() <= 70, "background red reached the texture"


def test_minified_photo_is_area_sampled(relief):
    """A face covering hundreds of pixels per texel: every texel averages its footprint."""
    cam = Camera(4.0, np.eye(3), [256.0, 256.0])
    img = np.zeros((512, 512, 3), np.uint8)
    img[::2, ::2] = 255
    img[1::2, 1::2] = 255  # a one-pixel checkerboard: mean 127.5, nothing in between at full size
    out = extract_texture(result_of(relief, cam, (512, 512)), img, size=32)
    seen = out[:, :, 3] == 255
    assert seen.sum() > 300
    vals = out[seen, :3].astype(float)
    assert abs(vals.mean() - 127.5) < 6 and vals.std() < 8, "aliasing: texels took single pixels"


def test_merge_weights_by_view_angle(relief):
    tex = pattern()
    cams = [Camera(2.0, rotation_from_euler(y, 0.0, 0.0), [200.0, 200.0]) for y in (-45.0, 45.0)]
    outs = [extract_texture(result_of(relief, c, (400, 400)), render(relief, c, tex), size=256,
                            return_weight=True) for c in cams]
    merged = merge_textures([o[0] for o in outs], [o[1] for o in outs])
    cov = [texture_coverage(o[0], relief) for o in outs]
    assert texture_coverage(merged, relief) > max(cov) + 0.05
    only0 = (outs[0][1] > 0) & (outs[1][1] == 0)
    np.testing.assert_array_equal(merged[only0, :3], outs[0][0][only0, :3])
    both = (outs[0][1] > 0.2) & (outs[1][1] > 0.2)
    w0, w1 = outs[0][1][both] ** 4, outs[1][1][both] ** 4
    expect = (outs[0][0][both, :3] * w0[:, None] + outs[1][0][both, :3] * w1[:, None]) / (w0 + w1)[:, None]
    assert np.abs(merged[both, :3] - expect).max() <= 1.0
    with pytest.raises(IglFaceError, match="as many weights"):
        merge_textures([outs[0][0]], [])


def test_bad_inputs(relief):
    cam = Camera(2.0, np.eye(3), [200.0, 200.0])
    r = result_of(relief, cam, (400, 400))
    img = np.zeros((400, 400, 3), np.uint8)
    with pytest.raises(ImageError, match="400x300"):
        extract_texture(result_of(relief, cam, (400, 300)), img)
    with pytest.raises(ImageError, match="image must be"):
        extract_texture(r, np.zeros((400, 400, 2), np.uint8))
    with pytest.raises(ImageError, match="NaN"):
        extract_texture(r, np.full((400, 400, 3), np.nan))
    for kw, msg in (({"size": 4}, "size"), ({"size": 2.5}, "size"), ({"max_angle": 120}, "max_angle"),
                    ({"ramp": 0}, "ramp")):
        with pytest.raises(IglFaceError, match=msg):
            extract_texture(r, img, **kw)
    plain = MorphableModel(relief.mean, relief.identity_basis, relief.identity_std, relief.expression_basis,
                           relief.faces, relief.landmark_vertices, relief.contour_right, relief.contour_left)
    with pytest.raises(ModelError, match="no texture coordinates"):
        extract_texture(result_of(plain, cam, (400, 400)), img)
    with pytest.raises(IglFaceError, match="FitResult"):
        extract_texture(object(), img)


def test_textured_obj_and_glb(relief, tmp_path):
    tex = pattern(64)
    obj, mtl, png = write_textured_obj(tmp_path / "m.obj", relief.mean, relief.faces, relief.texcoords, tex)
    lines = obj.read_text().splitlines()
    assert lines[0] == "mtllib m.mtl"
    vt = np.array([list(map(float, s.split()[1:])) for s in lines if s.startswith("vt ")])
    np.testing.assert_allclose(vt[:, 0], relief.texcoords[:, 0], atol=1e-6)
    np.testing.assert_allclose(vt[:, 1], 1 - relief.texcoords[:, 1], atol=1e-6)  # OBJ counts v upwards
    f0 = next(s for s in lines if s.startswith("f "))
    a, b, c = relief.faces[0] + 1
    assert f0 == f"f {a}/{a} {b}/{b} {c}/{c}"
    assert "map_Kd texture.png" in mtl.read_text() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from igl_face.mesh import load_mesh

    back = load_mesh(obj)
    np.testing.assert_allclose(back.V, relief.mean, atol=1e-5)
    np.testing.assert_array_equal(back.F, relief.faces)

    p = write_glb(tmp_path / "m.glb", relief.mean, relief.faces, relief.texcoords, tex, units="mm")
    doc, binary = read_glb(p)
    assert doc["asset"]["version"] == "2.0"
    acc = doc["accessors"]
    views = doc["bufferViews"]
    assert acc[0]["count"] == relief.n_vertices and acc[3]["count"] == relief.faces.size
    def chunk(i, dtype, cols):
        v = views[acc[i]["bufferView"]]
        o = v["byteOffset"]
        return np.frombuffer(binary[o:o + v["byteLength"]], dtype).reshape(-1, cols)

    pos = chunk(0, np.float32, 3)
    np.testing.assert_allclose(pos, relief.mean * 1e-3, rtol=1e-6, atol=1e-7)  # metres
    np.testing.assert_allclose(acc[0]["min"], pos.min(0), rtol=1e-6)
    uv = chunk(2, np.float32, 2)
    np.testing.assert_allclose(uv, relief.texcoords, atol=1e-6)  # glTF counts v downwards, as the model
    idx = chunk(3, np.uint32, 3)
    np.testing.assert_array_equal(idx, relief.faces)
    img = views[doc["images"][0]["bufferView"]]
    assert binary[img["byteOffset"]:img["byteOffset"] + 8] == b"\x89PNG\r\n\x1a\n"
    raw = p.read_bytes()
    assert struct.unpack_from("<4sII", raw)[2] == len(raw) and len(raw) % 4 == 0
    assert all(v["byteOffset"] % 4 == 0 for v in views)
    with pytest.raises(MeshError, match=r"\.glb"):
        write_glb(tmp_path / "m.gltf", relief.mean, relief.faces, relief.texcoords, tex)
    with pytest.raises(MeshError, match="texture coordinates"):
        glb_bytes(relief.mean, relief.faces, relief.texcoords[:5], tex)


# ---- on the Surrey Face Model and the shared photos -------------------------------------------------
@pytest.fixture
def photo():
    data_path("sfm/sfm_shape_3448.bin")
    return data_path("faces/image_0010.png"), data_path("faces/image_0010.pts")


@pytest.mark.needs_data
def test_sfm_has_uv_layout(photo):
    import igl_face

    m = igl_face.load_model("sfm")
    assert m.texcoords.shape == (3448, 2) and m.texcoords.min() >= 0 and m.texcoords.max() <= 1
    # the nose tip (ibug 31) lies below the eyes (ibug 37, 46) in the layout: v grows downwards
    uv = m.texcoords[m.landmark_vertices]
    assert uv[30, 1] > uv[36, 1] and uv[30, 1] > uv[45, 1] and uv[36, 0] < uv[45, 0]


@pytest.mark.needs_data
def test_cli_fit_texture(photo, tmp_path, capsys):
    from igl_face.cli import main
    from igl_face.image import read_image

    img, pts = photo
    out = tmp_path / "out"
    assert main(["fit", "--image", str(img), "--landmarks", str(pts), "--out", str(out), "--texture",
                 "--texture-size", "512"]) == 0
    assert "texture coverage" in capsys.readouterr().out
    for f in ("mesh.obj", "mesh.mtl", "texture.png", "mesh.glb", "fit.json", "overlay.png"):
        assert (out / f).is_file(), f
    t = read_image(out / "texture.png")
    assert t.shape == (512, 512, 4) and 0.5 < (t[:, :, 3] > 0).mean() < 0.95
    d = json.loads((out / "fit.json").read_text())
    assert 0.5 < d["texture"]["coverage"] <= 1.0
    n_vt = sum(1 for s in (out / "mesh.obj").read_text().splitlines() if s.startswith("vt "))
    assert n_vt == 3448
    doc, _ = read_glb(out / "mesh.glb")
    assert doc["accessors"][0]["count"] == 3448


@pytest.mark.needs_data
def test_cli_fit_multi_texture(photo, tmp_path, capsys):
    from igl_face.cli import main

    img, pts = photo
    img2, pts2 = data_path("faces/einstein.jpg"), data_path("faces/einstein.pts")
    out = tmp_path / "multi"
    assert main(["fit-multi", "--image", str(img), "--landmarks", str(pts), "--image", str(img2),
                 "--landmarks", str(pts2), "--out", str(out), "--texture", "--texture-size", "256"]) == 0
    d = json.loads((out / "fit.json").read_text())
    per = d["texture"]["coverage_per_photo"]
    assert len(per) == 2 and d["texture"]["coverage"] >= max(per)
    assert (out / "texture_0.png").is_file() and (out / "texture_1.png").is_file()


@pytest.mark.needs_data
def test_cli_texture_refusals(photo, tmp_path, capsys):
    from igl_face.cli import main

    img, pts = photo
    out = tmp_path / "bad"
    assert main(["fit", "--image", str(img), "--landmarks", str(pts), "--out", str(out), "--texture",
                 "--texture-size", "5"]) == 2
    assert "--texture-size" in capsys.readouterr().err and not out.exists()
    import igl_face
    from igl_face.fitting.model_io import save_model_npz

    m = igl_face.load_model("sfm")
    plain = MorphableModel(m.mean, m.identity_basis, m.identity_std, m.expression_basis, m.faces,
                           m.landmark_vertices, m.contour_right, m.contour_left, name="plain")
    npz = save_model_npz(plain, tmp_path / "plain.npz")
    assert main(["fit", "--image", str(img), "--landmarks", str(pts), "--out", str(out), "--texture",
                 "--model", str(npz)]) == 2
    assert "no texture coordinates" in capsys.readouterr().err and not out.exists()
