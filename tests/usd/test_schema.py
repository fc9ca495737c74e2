"""Codeless schemas: generated files match the source, and a fresh process sees FaceMeshAPI."""

import subprocess
import sys
import textwrap

import numpy as np

from usdface.geometry.facemesh import FaceMesh
from usdface.usd import mesh as M
from usdface.usd import schema
from usdface.usd import stage as S
from conftest import REPO


def test_generated_schema_matches_source(tmp_path):
    subprocess.run([sys.executable, f"{REPO}/schemas/generate.py", str(tmp_path)], check=True,
                   capture_output=True)
    for name in ("plugInfo.json", "generatedSchema.usda"):
        assert (tmp_path / name).read_text() == (schema.PLUGIN_DIR / name).read_text(), name


def test_schema_applied_in_fresh_process(tmp_path):
    face = FaceMesh(points=np.eye(3), faces=[[0, 1, 2]], features={"pronasale": 1, "nasion": 2},
                    lip_pairs=[[0, 1]])
    st = S.new_stage()
    mesh = M.write_loop_mesh(st, S.CONTROL, face.points, face.faces)
    M.apply_face_api(mesh, face)
    path = S.save_atomic(st, tmp_path / "f.usda")
    code = textwrap.dedent(f"""
        import usdface
        from pxr import Usd
        stage = Usd.Stage.Open({str(path)!r})
        prim = stage.GetPrimAtPath("/Face/Skin/Control")
        assert prim.HasAPI("FaceMeshAPI"), prim.GetAppliedSchemas()
        names = list(prim.GetAttribute("usdface:featureNames").Get())
        idx = list(prim.GetAttribute("usdface:featureIndices").Get())
        print(dict(zip(names, idx)), prim.GetAttribute("usdface:meshRole").Get())
        # the schema's fallback values are known to USD: the attribute is defined by the schema
        assert prim.GetPrimDefinition().GetAttributeDefinition("usdface:lipPairs")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["{'nasion':", "2,", "'pronasale':", "1}", "control"]


def test_schema_without_registration_is_unknown(tmp_path):
    # Proof that the test above depends on usdface's registration: plain pxr does not know the schema.
    code = "from pxr import Usd; print(Usd.SchemaRegistry().FindAppliedAPIPrimDefinition('FaceMeshAPI') is None)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"
