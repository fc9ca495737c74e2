"""OBJ reader: face forms, negative indices, polygons, normals, units, trimesh cross-check, bad input."""

import numpy as np
import pytest
import trimesh

from usdface.errors import UsdFaceError
from usdface.io import read_obj


def _obj(tmp_path, text, name="s.obj"):
    path = tmp_path / name
    path.write_text(text)
    return path


SQUARE = """# a unit square and a triangle on top
# units cm
o square
v 0 0 0
v 1 0 0
v 1 1 0 0.5 0.5 0.5
v 0 1 0
vt 0 0
vt 1 0
vn 0 0 1
vn 0 0 2
usemtl skin
f 1//1 2//1 3//2 4//1
v 0.5 2 0
f -3/1/1 -2/2/2 -1/1/1
"""


def test_hand_written_exact(tmp_path):
    scan = read_obj(_obj(tmp_path, SQUARE))
    np.testing.assert_array_equal(scan.points, [[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0], [5, 20, 0]])
    np.testing.assert_array_equal(scan.faces, [[0, 1, 2], [0, 2, 3], [2, 3, 4]])
    np.testing.assert_array_equal(scan.normals, np.tile([0, 0, 1.0], (5, 1)))
    assert scan.view_dirs is None
    assert "no view directions: the fit will use the file's normals" in scan.notes
    assert "split 1 polygons into triangles" in scan.notes


@pytest.mark.parametrize("form", ["{v}", "{v}/{v}", "{v}//{v}", "{v}/{v}/{v}"])
def test_face_forms(tmp_path, form):
    corners = lambda *vs: " ".join(form.format(v=v) for v in vs)  # noqa: E731
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 0 0\nvt 0 0\nvt 0 0\n" + \
        "vn 0 0 1\nvn 0 0 1\nvn 0 0 1\nvn 0 0 1\n" + f"f {corners(1, 2, 3)}\nf {corners(2, 4, 3)}\n"
    scan = read_obj(_obj(tmp_path, text), units="mm")
    np.testing.assert_array_equal(scan.faces, [[0, 1, 2], [1, 3, 2]])
    # with vn in the faces or as many vn as v, the normals map onto the vertices
    np.testing.assert_array_equal(scan.normals, np.tile([0, 0, 1.0], (4, 1)))


def test_inconsistent_normals_are_ignored(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 1\nvn 0 0 1\nvn 1 0 0\nf 1//1 2//1 3//1\nf 2//2 4//2 3//2\n"
    scan = read_obj(_obj(tmp_path, text))
    assert scan.normals is None
    assert any("different normals" in n for n in scan.notes)


def test_point_cloud_with_normals(tmp_path):
    text = "v 0 0 0\nvn 0 0 1\nv 100 0 0\nvn 0 3 0\n"
    scan = read_obj(_obj(tmp_path, text))
    assert scan.faces is None
    np.testing.assert_array_equal(scan.normals, [[0, 0, 1], [0, 1, 0]])
    assert any("no units" in n for n in scan.notes)


def test_polygon_fan_and_crlf(tmp_path):
    text = "v 0 0 0\r\nv 1 0 0\r\nv 2 1 0\r\nv 1 2 0\r\nv 0 1 0\r\nf 1 2 3 4 5\r\n"
    scan = read_obj(_obj(tmp_path, text))
    np.testing.assert_array_equal(scan.faces, [[0, 1, 2], [0, 2, 3], [0, 3, 4]])
    assert scan.normals is None
    assert "no view directions: the fit will use normals of the triangles" in scan.notes


def test_nan_vertex_dropped(tmp_path):
    text = "v 0 0 0\nv nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 3 4\nf 1 2 3\n"
    scan = read_obj(_obj(tmp_path, text))
    np.testing.assert_array_equal(scan.faces, [[0, 1, 2]])
    assert len(scan.points) == 3


def test_trimesh_agrees(tmp_path):
    rng = np.random.default_rng(2)
    points = rng.uniform(-50, 50, (99, 3))
    # trimesh's OBJ loader drops unreferenced vertices even with process=False: reference them all
    faces = np.concatenate([rng.permutation(99).reshape(33, 3), rng.integers(0, 99, (150, 3))])
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in points.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces.tolist()]
    path = _obj(tmp_path, "\n".join(lines) + "\n")
    mesh = trimesh.load(path, process=False)
    scan = read_obj(path)
    np.testing.assert_allclose(scan.points, mesh.vertices, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(scan.faces, mesh.faces)


BAD = {
    "empty": ("", "the file is empty"),
    "no vertices": ("# nothing\nvt 0 0\n", "no vertices"),
    "short vertex": ("v 0 0 0\nv 1 2\n", "line 2: a vertex ('v') needs 3 numbers, found 2"),
    "not a number": ("v 0 0 0\nv 1 2 x\n", "'x' is not a number"),
    "index too big": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 4\n",
                      "line 5: a face uses vertex 4, but the file has 3 vertices"),
    "index zero": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "uses vertex 0"),
    "negative too far": ("v 0 0 0\nv 1 0 0\nf -1 -2 -3\nv 0 1 0\n", "uses vertex -3"),
    "normal missing": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1//1 2//1 3//1\n", "uses normal 1"),
    "mixed forms": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2/1 3\n", "line 4: bad face: its corners mix"),
    "three slashes": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1/1/1 2 3\n", "more than two '/'"),
    "float index": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2.5 3\n", "line 4: bad face: an index is not an integer"),
    "all nan": ("v nan 0 0\nv 0 nan 0\n", "all 2 points have NaN"),
    "bad units": ("# units parsecs\nv 0 0 0\n", "unknown units in the file 'parsecs'"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input(tmp_path, case):
    text, message = BAD[case]
    path = _obj(tmp_path, text, name="bad.obj")
    with pytest.raises(UsdFaceError) as e:
        read_obj(path)
    text = str(e.value)
    assert text.startswith(str(path) + ": ") and "\n" not in text
    assert message in text, text


def test_missing(tmp_path):
    with pytest.raises(UsdFaceError, match="no such file"):
        read_obj(tmp_path / "gone.obj")
