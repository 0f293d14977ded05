"""Derive FaceMesh's left-right mirror permutation from the canonical face model's geometry, and
print it as ``FACEMESH_MIRROR`` of ``plugins/detect_mediapipe.py``.

    python benchmarks/derive_facemesh_mirror.py canonical_face_model.obj

The canonical face model (MediaPipe's ``modules/face_geometry/data/canonical_face_model.obj``,
Apache-2.0; not shipped here) holds FaceMesh's 468 points as a face symmetric about the plane
``x = 0``. Point ``i``'s mirror partner is the point nearest to ``i`` with ``x`` negated; the script
checks that the match is exact (every mirrored point lands on a point), one to one, and an
involution, and prints the table.
"""

from __future__ import annotations

import sys
import textwrap

import numpy as np
from scipy.spatial import cKDTree


def mirror_permutation(V: np.ndarray, tol: float = 1e-4) -> np.ndarray:
    """``(n,) int``: for points ``V (n,3)`` symmetric about ``x = 0``, each point's mirror partner."""
    M = V * np.array([-1.0, 1.0, 1.0])
    dist, perm = cKDTree(V).query(M)
    scale = float(np.ptp(V, axis=0).max())
    if dist.max() > tol * scale:
        raise SystemExit(f"the points are not mirror-symmetric: a mirrored point lies {dist.max():.3g} "
                         "from every point")
    if not (perm[perm] == np.arange(len(V))).all():
        raise SystemExit("the nearest-point match is not an involution")
    return perm


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python benchmarks/derive_facemesh_mirror.py canonical_face_model.obj", file=sys.stderr)
        return 2
    try:
        with open(args[0], encoding="utf-8") as f:
            V = np.array([[float(t) for t in line.split()[1:4]] for line in f if line.startswith("v ")])
    except (OSError, ValueError) as exc:
        print(f"{args[0]}: cannot read the model's vertices: {exc}", file=sys.stderr)
        return 2
    if V.shape != (468, 3):
        print(f"{args[0]}: expected 468 vertices, got {len(V)}", file=sys.stderr)
        return 2
    perm = mirror_permutation(V)
    body = textwrap.fill(", ".join(str(int(j)) for j in perm), 96, initial_indent="    ",
                         subsequent_indent="    ")
    print(f"FACEMESH_MIRROR: tuple[int, ...] = (\n{body},\n)")
    print(f"# {int((perm == np.arange(468)).sum())} points on the symmetry plane, "
          f"{int((perm != np.arange(468)).sum()) // 2} pairs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
