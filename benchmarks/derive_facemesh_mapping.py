"""Derive the FaceMesh (468) -> ibug-68 mapping from geometry, and print it as the table of
``igl_face.image.detection``.

    IGL_FACE_DATA=../shared/data python benchmarks/derive_facemesh_mapping.py [--photos a,b,c]
        [--leave-one-out] [--jaw even|nearest] [--triangulation fixed|photo]

For each photo: the Surrey Face Model is fitted to the photo's ibug annotations (``igl_face.fit``,
the default stages), and FaceMesh runs on the photo (the ``mediapipe`` detector). Each inner ibug
point's fitted model vertex, projected into the photo, falls in one triangle of a fixed
triangulation of the 468 FaceMesh points (the Delaunay triangulation of a frontal,
mirror-symmetric mean of the photos' FaceMesh points, ``reference_face``; ``--triangulation
photo``: each photo's own): its barycentric coordinates there are the point's blend. The jaw
(ibug 1-17, the face's outline) follows the annotation protocol, which spaces its points evenly
along the outline: the nearest places on FaceMesh's face oval of the fitted model's ibug 1, 9
and 17 are averaged over the photos (``FACEMESH_JAW_ENDS``) and the other jaw points are spaced
evenly between them by arc length (``--jaw nearest``: each jaw point at its own averaged place
instead). The per-photo blends (468-vectors summing to 1) are averaged over the photos, weights
below 0.02 dropped and the rest renormalised. The model, not the annotation, gives the target, so
that the annotators' scatter is smoothed by the model's prior; no point is tuned by hand. The
contour stage runs on both sides of the face (``sides="both"``), so that every jaw point has a
model vertex; the two inner mouth corners (ibug 61, 65), which have no vertex in the Surrey Face
Model, take the annotation itself. The printed table's jaw rows are those of the frontal mean face.

``--leave-one-out`` prints, for each photo, the error of the mapping derived from the others on it
(mean distance to the annotations over the outer eye-corner distance, per group), the honest
estimate of how the table does on a photo it was not derived from.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from scipy.spatial import Delaunay

import igl_face as ig
from igl_face.fitting.landmarks import load_landmarks
from igl_face.image import image_size, read_image
from igl_face.image.detection import FACEMESH_JAW_LOOP, detect_faces, jaw_blends

PHOTOS = ("image_0010.png", "einstein.jpg", "takeo.ppm")
GROUPS = {"jaw": range(17), "brows": range(17, 27), "nose": range(27, 36), "eyes": range(36, 48),
          "mouth": range(48, 68)}
JAW_ROWS = (0, 8, 16)
"""The jaw points placed along the loop (ibug 1, 9, 17); the others are spaced evenly between."""


def photo_data(name: str, data: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Annotations (68,2), fitted model projections (68,2), FaceMesh points (468,2) and their
    depths (468,) of a photo, and the fit's yaw (degrees)."""
    img = read_image(os.path.join(data, "faces", name))
    ann = load_landmarks(os.path.join(data, "faces", os.path.splitext(name)[0] + ".pts"))
    r = ig.fit(ann, image_size(img), contour=("model-contour", {"sides": "both"}))
    faces = detect_faces(img)
    if not faces:
        raise SystemExit(f"{name}: no face detected")
    target = np.asarray(r.projected).copy()
    missing = ~np.isfinite(target).all(axis=1)
    target[missing] = ann[missing]
    return ann, target, faces[0].landmarks, faces[0].depth, float(r.camera.euler_angles[0])


def reference_face(points3: list[np.ndarray], yaws: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """``(t,3) int`` and ``(468,2)``: a fixed triangulation of FaceMesh's points and the frontal
    mean face it is the Delaunay triangulation of: each photo's 3D points (x, y, depth) aligned
    by a similarity transform (Procrustes) to those of the most frontal photo (smallest fitted
    yaw), averaged, made
    mirror-symmetric (averaged with its mirror image, renumbered by ``FACEMESH_MIRROR``) and seen
    from the front of its symmetry plane. Unlike a photo's own Delaunay triangulation it is the
    same for every photo, so that a point's barycentric coordinates in it mean the same on each."""
    from igl_face_plugins.detect_mediapipe import FACEMESH_MIRROR

    ref = points3[int(np.argmin(np.abs(yaws)))]
    ref = ref - ref.mean(0)
    acc = np.zeros_like(ref)
    for X in points3:
        acc += _similarity(X - X.mean(0), ref)
    M = acc / len(points3)
    # the symmetric face: M and its mirror image (x negated, renumbered), rigidly aligned
    Y = (M * np.array([-1.0, 1.0, 1.0]))[list(FACEMESH_MIRROR)]
    S = 0.5 * (M + _similarity(Y, M))
    # the symmetry plane's normal: the main direction of the mirror pairs' differences; seen
    # along the plane's direction nearest the camera's
    n = np.linalg.svd(S - S[list(FACEMESH_MIRROR)], full_matrices=False)[2][0]
    up = np.cross([0.0, 0.0, 1.0], n)
    up /= np.linalg.norm(up)
    frontal = np.column_stack([S @ n, S @ up])
    return Delaunay(frontal).simplices, frontal


def _similarity(X: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``X`` moved by the similarity transform (rotation, scale) nearest to ``ref`` (both centred)."""
    U, sv, Vt = np.linalg.svd(ref.T @ X)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return (sv @ np.diag(D)) / (X**2).sum() * X @ R.T


def locate(target: np.ndarray, P: np.ndarray, z: np.ndarray,
           tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The triangle of ``tris`` holding ``target (2,)`` among the photo's points ``P (n,2)``, the
    nearest to the camera (smallest depth ``z``) where several overlap (a turned face folds its
    projection), else the one it is least outside of: its 3 indices and barycentric coordinates."""
    A, B, C = P[tris[:, 0]], P[tris[:, 1]], P[tris[:, 2]]
    e1, e2, q = B - A, C - A, target - A
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = np.abs(det) > 1e-12
    det = np.where(ok, det, 1.0)
    b1 = (q[:, 0] * e2[:, 1] - q[:, 1] * e2[:, 0]) / det
    b2 = (e1[:, 0] * q[:, 1] - e1[:, 1] * q[:, 0]) / det
    bary = np.column_stack([1.0 - b1 - b2, b1, b2])
    worst = np.where(ok, bary.min(1), -np.inf)
    inside = np.flatnonzero(worst >= -1e-9)
    k = inside[np.argmin(z[tris[inside]].mean(1))] if inside.size else int(np.argmax(worst))
    return tris[k], bary[k]


def blends(target: np.ndarray, P: np.ndarray, z: np.ndarray | None = None,
           tris: np.ndarray | None = None) -> np.ndarray:
    """``(68,468)``: the blend of FaceMesh points ``P`` that reproduces each ``target`` point:
    barycentric coordinates in the fixed triangulation ``tris`` (``reference_face``), or,
    without it, in the Delaunay triangulation of this photo's points."""
    W = np.zeros((68, P.shape[0]))
    tri = Delaunay(P) if tris is None else None
    for i in range(17, 68):
        if tris is not None:
            idx, b = locate(target[i], P, z, tris)
            W[i, idx] = b
            continue
        s = int(tri.find_simplex(target[i]))
        if s < 0:
            raise SystemExit(f"ibug {i + 1}: its model point lies outside the FaceMesh points")
        T = tri.transform[s]
        b = T[:2] @ (target[i] - T[2])
        W[i, tri.simplices[s]] = [b[0], b[1], 1.0 - b.sum()]
    return W


def loop_positions(targets: np.ndarray, P: np.ndarray, loop: tuple[int, ...] = FACEMESH_JAW_LOOP
                   ) -> np.ndarray:
    """``(k,)``: each of ``targets (k,2)``'s nearest place on the polyline of ``loop``'s points in
    ``P``, as a loop index plus the fraction of the way to the next point."""
    A, B = P[list(loop[:-1])], P[list(loop[1:])]
    d = B - A
    out = []
    for q in targets:
        t = np.clip(((q - A) * d).sum(1) / (d * d).sum(1), 0.0, 1.0)
        j = int(np.argmin(((A + t[:, None] * d - q) ** 2).sum(1)))
        out.append(j + t[j])
    return np.array(out)


def jaw_rows(P: np.ndarray, positions: np.ndarray, even: bool) -> np.ndarray:
    """``(17,468)``: the jaw's blends on the photo's points ``P``: ibug 1, 9 and 17 at their loop
    ``positions`` (3,) and the others evenly between (``jaw_blends``, as the detector does), or,
    with ``even`` False, every jaw point at its own loop position (17,)."""
    if even:
        return jaw_blends(P, FACEMESH_JAW_LOOP, positions)
    loop = np.asarray(FACEMESH_JAW_LOOP)
    j = np.clip(np.floor(positions).astype(int), 0, len(loop) - 2)
    t = positions - j
    W = np.zeros((17, P.shape[0]))
    np.add.at(W, (np.arange(17), loop[j]), 1.0 - t)
    np.add.at(W, (np.arange(17), loop[j + 1]), t)
    return W


def average(maps: list[tuple[np.ndarray, np.ndarray]], drop: float = 0.02
            ) -> tuple[np.ndarray, np.ndarray]:
    """The mean of per-photo mappings ``(W (68,468) inner rows, jaw loop positions)``: blends
    averaged, weights below ``drop`` dropped and the rest renormalised; positions averaged."""
    W = np.mean([m[0] for m in maps], axis=0)
    W[np.abs(W) < drop] = 0.0
    W[17:] /= W[17:].sum(1, keepdims=True)
    return W, np.mean([m[1] for m in maps], axis=0)


def apply(mapping: tuple[np.ndarray, np.ndarray], P: np.ndarray, even: bool) -> np.ndarray:
    """``(68,2)``: the mapping on a photo's FaceMesh points ``P (468,2)``."""
    W = mapping[0].copy()
    W[:17] = jaw_rows(P, mapping[1], even)
    return W @ P


def errors(mapping: tuple[np.ndarray, np.ndarray], ann: np.ndarray, P: np.ndarray,
           even: bool) -> np.ndarray:
    eye = float(np.linalg.norm(ann[36] - ann[45]))
    return np.linalg.norm(apply(mapping, P, even) - ann, axis=1) / eye


def table(W: np.ndarray) -> str:
    """The table as Python source, lines within 100 characters."""
    import textwrap

    rows = []
    for i in range(68):
        nz = np.flatnonzero(W[i])
        items = " ".join(f"({j}, {W[i, j]:.4f})," for j in nz)
        lines = textwrap.wrap(f"({items}),", 92)
        lines[0] = f"{lines[0]}  # ibug {i + 1}" if len(lines) == 1 else f"# ibug {i + 1}\n    {lines[0]}"
        rows.append("    " + "\n        ".join(lines))
    return ("FACEMESH_TO_IBUG68: tuple[tuple[tuple[int, float], ...], ...] = (\n" + "\n".join(rows)
            + "\n)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--photos", default=",".join(PHOTOS))
    ap.add_argument("--leave-one-out", action="store_true")
    ap.add_argument("--triangulation", choices=("fixed", "photo"), default="fixed",
                    help="barycentric blends in one triangulation of a frontal mean face (fixed) or "
                         "in each photo's own Delaunay triangulation (photo)")
    ap.add_argument("--jaw", choices=("even", "nearest"), default="even",
                    help="jaw points evenly spaced along the face oval between ibug 1, 9 and 17 "
                         "(even, as the detector does) or each at its own place on the oval")
    args = ap.parse_args(argv)
    data = os.environ.get("IGL_FACE_DATA")
    if not data:
        print("set IGL_FACE_DATA to the shared data folder", file=sys.stderr)
        return 2
    names = args.photos.split(",")
    full = {n: photo_data(n, data) for n in names}
    even = args.jaw == "even"
    tris, frontal = reference_face([np.column_stack([f[2], f[3]]) for f in full.values()],
                                   [f[4] for f in full.values()])
    if args.triangulation == "photo":
        tris = None
    got = {n: f[:3] for n, f in full.items()}
    maps = {n: (blends(f[1], f[2], f[3], tris),
                loop_positions(f[1][list(JAW_ROWS) if even else slice(0, 17)], f[2]))
            for n, f in full.items()}
    M = average(list(maps.values()))
    # reliability: inverse variance of each point's blend against the fitted model point
    res = np.array([np.linalg.norm(apply(M, P, even) - fitted, axis=1) / np.linalg.norm(ann[36] - ann[45])
                    for ann, fitted, P in got.values()])
    s_i = np.sqrt((res**2).mean(0))
    s = float(np.median(s_i[17:]))
    rel = np.clip((s / np.maximum(s_i, 1e-9)) ** 2, 0.1, 1.0)
    # the table's own jaw rows: those of the frontal mean face
    W = M[0].copy()
    W[:17] = jaw_rows(frontal, M[1], even)
    W[:17][np.abs(W[:17]) < 1e-4] = 0.0
    print(table(W))
    import textwrap

    body = textwrap.fill(", ".join(f"{v:.3f}" for v in rel), 96, initial_indent="    ",
                         subsequent_indent="    ")
    print(f"FACEMESH_IBUG68_RELIABILITY: tuple[float, ...] = (\n{body},\n)")
    if even:
        print("FACEMESH_JAW_ENDS: tuple[float, float, float] = ("
              + ", ".join(f"{v:.3f}" for v in M[1]) + ")")
    print(f"\n# mapped error / outer eye-corner distance (mapping from every photo listed; jaw: "
          f"{args.jaw}, triangulation: {args.triangulation})")
    for n, (ann, _f, P) in got.items():
        e = errors(M, ann, P, even)
        print(f"# {n:16s} all {e.mean():.4f}  inner {e[17:].mean():.4f}  "
              + "  ".join(f"{g} {e[list(ix)].mean():.4f}" for g, ix in GROUPS.items()))
    if args.leave_one_out and len(names) > 1:
        print("# leave one out (mapping from the other photos)")
        for n, (ann, _f, P) in got.items():
            e = errors(average([maps[m] for m in names if m != n]), ann, P, even)
            print(f"# {n:16s} all {e.mean():.4f}  inner {e[17:].mean():.4f}  "
                  + "  ".join(f"{g} {e[list(ix)].mean():.4f}" for g, ix in GROUPS.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
