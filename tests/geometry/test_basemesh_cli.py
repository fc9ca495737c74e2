"""``usdface basemesh`` exports the shipped base mesh unchanged and valid."""

import numpy as np

from usdface.geometry.basemesh import FEATURE_NAMES
from usdface.usd import basemesh
from usdface.usd import validate


def test_basemesh_export_round_trip(tmp_path, cli):
    out = tmp_path / "base.usda"
    r = cli("basemesh", "-o", out)
    assert r.returncode == 0, r.stderr
    assert "227 vertices, 416 triangles" in r.stdout
    assert [p for p in validate.check_file(out) if p.severity == validate.ERROR] == []
    a, b = basemesh.load_base_mesh(), basemesh.load_base_mesh(out)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.sharp_edges, b.sharp_edges)
    np.testing.assert_array_equal(a.lip_pairs, b.lip_pairs)
    assert a.features == b.features
    assert set(a.features) == set(FEATURE_NAMES)
    r = cli("check", out)
    assert r.returncode == 0 and "0 errors" in r.stdout


def test_basemesh_bad_base(tmp_path, cli):
    out = tmp_path / "base.usda"
    r = cli("basemesh", "-o", out, "--base", tmp_path / "missing.usda")
    assert r.returncode == 1 and "missing.usda: no such file" in r.stderr
    assert not out.exists()


def test_a_base_mesh_of_the_wrong_size_is_refused(tmp_path, cli):
    """A base layer scaled by 1000 (or given in metres under a millimetre metersPerUnit) passes every other
    check; basemesh and fit refuse it in one line naming its extent, and write nothing."""
    import dataclasses

    from usdface.usd import stage as usdstage

    from usdface.io.landmarks import write_landmarks
    from usdface.io.ply import write_ply
    from usdface.simulators.makehuman import FACE_REFERENCE_PATH

    ref = np.load(FACE_REFERENCE_PATH)
    write_ply(tmp_path / "scan.ply", ref["points"].astype(float), ref["faces"].astype(np.int64), comments=("units mm",))
    write_landmarks(tmp_path / "l.json",
                    {str(n): p.astype(float) for n, p in zip(ref["landmark_names"], ref["landmarks"])})
    shipped = basemesh.load_base_mesh()
    # a kilometre scale (metres read as millimetres the other way); 1e30 is beyond any mesh's coordinates, refused
    # before its size is looked at (tests/test_hostile_commands.py)
    for scale, shown in ((1e3, "spans 2.064e+05 mm"), (1e-3, "spans 0.2064 mm")):
        bad = tmp_path / f"base_{scale:g}.usda"
        mesh = dataclasses.replace(shipped, points=shipped.points * scale)
        usdstage.save_atomic(basemesh.base_mesh_stage(mesh), bad)
        for argv, out in ((["basemesh", "--base", bad, "-o", tmp_path / "o.usda"], tmp_path / "o.usda"),
                          (["fit", tmp_path / "scan.ply", "--landmarks", tmp_path / "l.json", "--base", bad, "-o",
                            tmp_path / "g.usda"], tmp_path / "g.usda")):
            r = cli(*argv)
            lines = r.stderr.strip().splitlines()
            assert r.returncode == 1 and len(lines) == 1 and "spans" in lines[0] and bad.name in lines[0], r.stderr
            assert shown in lines[0] and not out.exists()
        r = cli("check", bad)  # and check warns of it (a layer need not be a base mesh to be valid USD)
        assert any(": warning: " in ln and shown in ln for ln in r.stdout.splitlines()), r.stdout
    ok = tmp_path / "ok.usda"  # the shipped mesh's own size passes
    usdstage.save_atomic(basemesh.base_mesh_stage(shipped), ok)
    assert cli("basemesh", "--base", ok, "-o", tmp_path / "o.usda").returncode == 0
