"""The fit benchmark's fairness (benchmarks/fit.py): the peer's units, its configuration, one error measure.

nricp_amberg works in the template's normalised units (divided by its bounding-box
diagonal); a threshold given in millimetres must be divided by that diagonal, or
it rejects nothing. Both methods' errors go through one function, and the peer's
output goes through usdface's own displacement step with the stage's defaults.
"""

import ast
import importlib.util
import inspect
import pathlib

import numpy as np
import pytest

from usdface.fit import displace, stage
from usdface.geometry import loop
from usdface.usd import basemesh

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_fit", ROOT / "benchmarks" / "fit.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def face_and_landmarks():
    face = basemesh.load_base_mesh()
    limit = loop.limit_matrix(face.faces, len(face.points), face.sharp_edges) @ face.points
    # The base's own feature limit positions, moved by a similarity: the alignment must undo it.
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    lms = {k: 1.1 * R @ limit[v] + [5.0, -3.0, 2.0] for k, v in face.features.items()}
    return face, lms


def test_trimesh_normalises_by_the_bounding_box_diagonal():
    """The conversion's premise, on trimesh's own code: coordinates become (x - centroid) / diagonal."""
    import trimesh
    from trimesh.registration import _normalize_by_source

    box = trimesh.creation.box(extents=(30.0, 40.0, 120.0))
    target = np.array([[100.0, 0.0, 0.0]])
    centroid = box.centroid.copy()
    _, moved, _, scale = _normalize_by_source(box, trimesh.PointCloud(target), target.copy())
    assert scale == pytest.approx(np.sqrt(30.0 ** 2 + 40.0 ** 2 + 120.0 ** 2))
    np.testing.assert_allclose(moved, (target - centroid) / scale)


@pytest.mark.parametrize("level", [1, 2, 3])
def test_thresholds_passed_are_millimetres_over_the_template_diagonal(bench, face_and_landmarks, level):
    import trimesh

    face, lms = face_and_landmarks
    pts, fine, idx, pos = bench.peer_template(face, lms, level)
    assert fine.n_vertices == len(pts)
    diag = trimesh.Trimesh(pts, fine.faces, process=False).scale  # what nricp_amberg divides by
    assert 200.0 < diag < 400.0  # a face in millimetres, scaled by 1.1
    for config in bench.PEER_CONFIGS:
        kw = bench.peer_kwargs(config, pts)
        assert kw["distance_threshold"] == pytest.approx(config["threshold_mm"] / diag, rel=1e-12)
        assert kw["use_faces"] is config["use_faces"]
    # the template is aligned like usdface's start: its landmark vertices near the landmarks
    assert np.sqrt(np.mean(np.sum((pts[idx] - pos) ** 2, axis=1))) < 5.0


def test_peer_configurations_cover_the_grid_and_the_best_is_fixed(bench):
    grid = {(c["level"], c["use_faces"]) for c in bench.PEER_CONFIGS if c["threshold_mm"] == 10.0}
    assert grid == {(lv, uf) for lv in (1, 2, 3) for uf in (True, False)}
    assert bench.PEER_BEST in bench.PEER_CONFIGS
    # fixed in benchmarks/RESULTS.md before usdface fit was optimised; a change must show there
    assert bench.PEER_BEST == {"level": 1, "use_faces": False, "threshold_mm": 10.0}
    assert bench.RENDER_LEVEL == stage.Params().level


def test_peer_output_goes_through_the_stages_displacement_step(bench, face_and_landmarks, monkeypatch):
    face, lms = face_and_landmarks
    calls = []

    def spy(points, normals, faces, scan_points, scan_faces=None, **kw):
        calls.append((len(points), len(faces), kw))
        return np.asarray(points), np.zeros(len(points)), np.ones(len(points), bool)

    monkeypatch.setattr(displace, "displace_surface", spy)
    pts, _, _, _ = bench.peer_template(face, lms, 2)

    class Scan:
        points = np.zeros((3, 3))
        faces = np.array([[0, 1, 2]])

    displaced, faces = bench.peer_displaced(pts, 2, face, Scan(), None)
    render = loop.subdivision_levels(face.faces, len(face.points), face.sharp_edges, stage.Params().level)[-1]
    assert len(calls) == 1
    n, nf, kw = calls[0]
    assert (n, nf) == (render.n_vertices, len(render.faces)) and len(displaced) == n
    np.testing.assert_array_equal(faces, render.faces)  # the same render topology as usdface's
    defaults = stage.Params()
    assert kw["bound"] == defaults.bound and kw["smooth"] == defaults.smooth
    assert kw["lip_pairs"] is face.lip_pairs
    # and the stage itself displaces through the same function (its render-surface step)
    assert "_render_surface(" in inspect.getsource(stage.run)
    assert "displace_surface(" in inspect.getsource(stage._render_surface)


def test_every_error_goes_through_one_measure(bench):
    """compare() computes errors only with measure(), which is evaluate.surface_distance for both methods."""
    tree = ast.parse(inspect.getsource(bench.compare))
    called = [n.func for n in ast.walk(tree) if isinstance(n, ast.Call)]
    names = [f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "") for f in called]
    assert names.count("measure") == 4 and "surface_distance" not in names
    assert "evaluate.surface_distance(" in inspect.getsource(bench.measure)
