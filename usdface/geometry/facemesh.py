"""The in-memory face mesh: the arrays every stage passes around."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class FaceMesh:
    """A Loop control mesh of a face with its usdface structure.

    Attributes
    ----------
    points : (V, 3) float64 array
        Control vertex positions, millimetres, Y up, the face looking along +Z.
    faces : (F, 3) int64 array
        Triangles, counter-clockwise seen from outside (normals point out of the head).
    sharp_edges : (S, 2) int64 array
        Infinitely sharp interior edges, each as a vertex pair with ``i < j``
        (boundary edges are sharp by the subdivision rules and are not listed).
    uv : (V, 2) float64 array
        Texture coordinates of the single UV chart, one per vertex.
    features : dict of str to int
        Named feature vertices (anthropometric landmark name to vertex index).
    lip_pairs : (L, 2) int64 array
        Mouth-boundary vertex pairs ``(upper lip, lower lip)`` that meet when the mouth is closed.
    """

    points: np.ndarray
    faces: np.ndarray
    sharp_edges: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    uv: np.ndarray | None = None
    features: dict[str, int] = field(default_factory=dict)
    lip_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))

    def __post_init__(self):
        self.points = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        self.sharp_edges = np.sort(np.asarray(self.sharp_edges, dtype=np.int64).reshape(-1, 2), axis=1)
        if self.uv is not None:
            self.uv = np.asarray(self.uv, dtype=np.float64).reshape(-1, 2)
        self.lip_pairs = np.asarray(self.lip_pairs, dtype=np.int64).reshape(-1, 2)
        self.features = {str(k): int(v) for k, v in self.features.items()}
