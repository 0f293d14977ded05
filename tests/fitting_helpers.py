"""A small synthetic morphable model and synthetic landmarks for the fitting tests."""

from __future__ import annotations

import numpy as np

from igl_face.fitting.camera import Camera, rotation_from_euler
from igl_face.fitting.landmarks import CONTOUR_LEFT, CONTOUR_RIGHT
from igl_face.fitting.model import MorphableModel

RADII = np.array([70.0, 90.0, 60.0])


def ellipsoid(n_theta: int = 22, n_phi: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """A closed UV ellipsoid: ``V (n,3)``, ``F (m,3)`` with outward normals."""
    th = np.linspace(0, np.pi, n_theta + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_phi, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.column_stack([np.sin(T).ravel() * np.sin(P).ravel(), np.cos(T).ravel(),
                            np.sin(T).ravel() * np.cos(P).ravel()])
    V = np.vstack([[0, 1, 0], ring, [0, -1, 0]]) * RADII
    n = V.shape[0]
    F = []
    idx = lambda i, j: 1 + i * n_phi + (j % n_phi)  # noqa: E731
    for j in range(n_phi):
        F.append([0, idx(0, j + 1), idx(0, j)])
        F.append([n - 1, idx(n_theta - 2, j), idx(n_theta - 2, j + 1)])
    for i in range(n_theta - 2):
        for j in range(n_phi):
            a, b, c, d = idx(i, j), idx(i, j + 1), idx(i + 1, j), idx(i + 1, j + 1)
            F += [[a, b, c], [b, d, c]]
    F = np.array(F)
    C = V[F].mean(1)
    nrm = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    flip = (nrm * C).sum(1) < 0
    F[flip] = F[flip][:, ::-1]
    return V, F


def synthetic_model(p: int = 10, q: int = 3, kind: str = "blendshapes", seed: int = 0,
                    name: str = "synthetic") -> MorphableModel:
    """An ellipsoid 'head' with a smooth random identity basis (``p`` components, N(0, I) prior),
    ``q`` localised expression components, 50 mapped landmarks on its front and outline
    candidates on its sides."""
    rng = np.random.default_rng(seed)
    V, F = ellipsoid()
    X = V / RADII
    feats = np.column_stack([X, X[:, [0]] * X[:, [1]], X[:, [1]] * X[:, [2]], X[:, [0]] * X[:, [2]], X**2])
    n = V.shape[0]
    B = np.zeros((3 * n, p))
    for j in range(p):
        D = feats @ rng.normal(0, 1, (feats.shape[1], 3))
        D *= 4.0 / np.sqrt((D**2).sum(1).mean())
        B[:, j] = D.ravel()
    E = np.zeros((3 * n, q))
    for j in range(q):
        c = np.array([rng.uniform(-30, 30), rng.uniform(-60, -10), 55.0])
        wgt = np.exp(-((V - c) ** 2).sum(1) / (2 * 25.0**2))
        E[:, j] = (wgt[:, None] * rng.normal(0, 6, 3)).ravel()
    front = np.flatnonzero((V[:, 2] > 0.5 * RADII[2]) & (np.abs(V[:, 1]) < 0.8 * RADII[1]))
    lm = np.full(68, -1)
    mapped = [8, *[i for i in range(17, 68) if i not in (60, 64)]]
    lm[mapped] = rng.choice(front, size=len(mapped), replace=False)
    lower = V[:, 1] < 0.4 * RADII[1]
    right = np.flatnonzero((V[:, 0] < -0.75 * RADII[0]) & lower & (V[:, 2] > -0.3 * RADII[2]))
    left = np.flatnonzero((V[:, 0] > 0.75 * RADII[0]) & lower & (V[:, 2] > -0.3 * RADII[2]))
    return MorphableModel(
        mean=V, identity_basis=B, identity_std=np.ones(p), expression_basis=E, faces=F,
        landmark_vertices=lm, contour_right=right, contour_left=left, expression_kind=kind, name=name,
    )


def camera(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0, scale: float = 2.0,
           t: tuple[float, float] = (320.0, 240.0)) -> Camera:
    return Camera(scale, rotation_from_euler(yaw, pitch, roll), np.array(t))


def landmarks(model: MorphableModel, cam: Camera, identity=None, expression=None, noise: float = 0.0,
              rng=None, contour_vertices=None) -> np.ndarray:
    """``(68,2)``: the mapped landmarks projected (plus Gaussian noise), NaN elsewhere; where
    ``contour_vertices`` ``{ibug index: vertex}`` is given, those outline landmarks too."""
    V = model.shape(identity, expression)
    L = np.full((68, 2), np.nan)
    m = model.landmark_vertices >= 0
    L[m] = cam.project(V[model.landmark_vertices[m]])
    for i, v in (contour_vertices or {}).items():
        L[i] = cam.project(V[[v]])[0]
    if noise:
        rng = rng or np.random.default_rng(0)
        L = L + rng.normal(0, noise, L.shape)
    return L


__all__ = ["CONTOUR_LEFT", "CONTOUR_RIGHT", "camera", "ellipsoid", "landmarks", "synthetic_model"]
