"""``usdface check`` and the CLI's error behaviour: one line, non-zero exit, nothing written."""

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt

from usdface.usd import mesh as M
from usdface.usd import stage as S
from conftest import octahedron, grid_patch


def _write(tmp_path, name, points, faces, sharp=None, counts=None, fix_metadata=True):
    st = S.new_stage()
    mesh = M.write_loop_mesh(st, S.CONTROL, points, faces, sharp)
    if counts is not None:
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray(counts))
    return S.save_atomic(st, tmp_path / name)


def _one_line_error(result, *needles):
    assert result.returncode == 1, result
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


def test_check_good_file(tmp_path, cli):
    p, f = octahedron()
    path = _write(tmp_path, "ok.usda", p, f)
    r = cli("check", path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 errors" in r.stdout


def test_check_reports_all_problems(tmp_path, cli):
    p, f = octahedron()
    st = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(st, 0.01)  # centimetres: not usdface's units
    M.write_loop_mesh(st, "/World/M", p, f, sharp_edges=[[0, 1]])  # (0,1) is not an edge of the octahedron
    path = tmp_path / "bad.usda"
    st.GetRootLayer().Export(str(path))
    r = cli("check", path)
    assert r.returncode == 1
    out = r.stdout
    assert "metersPerUnit is 0.01" in out
    assert "upAxis" in out  # reported by UsdValidation and usdface: not set
    assert "defaultPrim" in out
    assert "/World/M" in out and "edge" in out  # the crease that names no edge
    assert out.count("error:") >= 4


def test_check_missing_and_malformed(tmp_path, cli):
    _one_line_error(cli("check", tmp_path / "nope.usda"), "nope.usda", "no such file")
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\n(\n garbage {{{\n")
    _one_line_error(cli("check", bad), "bad.usda", "cannot open as USD")


def test_subdivide_bad_inputs_write_nothing(tmp_path, cli):
    p, f, _ = grid_patch(2)
    out = tmp_path / "out.usda"
    # quads
    quad = _write(tmp_path, "quad.usda", p, f, counts=[4] * 6)
    _one_line_error(cli("subdivide", quad, "-o", out, "--level", "1"), "quad.usda", "non-triangle")
    # crease indices that name no edge
    crease = _write(tmp_path, "crease.usda", p, f, sharp=[[0, 8]])
    _one_line_error(cli("subdivide", crease, "-o", out, "--level", "1"), "crease.usda", "0")
    # non-manifold: three triangles on one edge
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float)
    nm = _write(tmp_path, "nm.usda", pts, [[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    _one_line_error(cli("subdivide", nm, "-o", out, "--level", "1"), "nm.usda", "manifold")
    # an empty layer
    empty = S.save_atomic(S.new_stage(), tmp_path / "empty.usda")
    _one_line_error(cli("subdivide", empty, "-o", out, "--level", "1"), "empty.usda", "no mesh")
    # a missing file
    _one_line_error(cli("subdivide", tmp_path / "missing.usda", "-o", out), "missing.usda", "no such file")
    assert not out.exists()
    assert sorted(x.name for x in tmp_path.iterdir()) == ["crease.usda", "empty.usda", "nm.usda", "quad.usda"]


def test_subdivide_failure_keeps_existing_output(tmp_path, cli):
    p, f, uv = grid_patch(2)
    good = _write(tmp_path, "good.usda", p, f)
    out = tmp_path / "out.usda"
    assert cli("subdivide", good, "-o", out, "--level", "1").returncode == 0
    before = out.read_bytes()
    crease = _write(tmp_path, "crease.usda", p, f, sharp=[[0, 8]])
    assert cli("subdivide", crease, "-o", out, "--level", "1").returncode == 1
    assert out.read_bytes() == before


def test_help_lists_commands(cli):
    r = cli("--help")
    assert r.returncode == 0
    for cmd in ("check", "subdivide", "basemesh", "demo"):
        assert cmd in r.stdout
