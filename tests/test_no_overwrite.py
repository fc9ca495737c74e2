"""No command writes over a file it reads: not its inputs, not what they pull in (sublayers, payloads, clips,
textures, packages named by an asset path), not through a symlink or a hard link, not with a companion
registered at run time; and a dependency that is a FIFO is refused before USD opens it (no hang).

Each case runs ``usdface.cli.main`` in-process over a small asset made here, and checks the contract:
exit status 1, one ``usdface: error:`` line that names the file that would have been overwritten, every
file of the asset byte for byte as it was, no temporary file left.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from usdface import cli
from usdface.files import TEMP_MARK


def _asset(folder: pathlib.Path) -> pathlib.Path:
    """root.usda: sublayers mat.usda (a shader reading tex.exr) and geo.usda (a Loop mesh, an asset attribute
    naming old.usdz); a clip set on /Face/Clip naming clips/c0.usda."""
    from pxr import Sdf, Usd, UsdGeom, UsdShade

    from usdface.io import image
    from tests.conftest import octahedron

    folder.mkdir(parents=True, exist_ok=True)
    image.write_exr(np.full((4, 4, 3), 0.5, np.float32), folder / "tex.exr", timestamp=False)
    (folder / "old.usdz").write_bytes(b"an old package")
    mat = Usd.Stage.CreateNew(str(folder / "mat.usda"))
    shader = UsdShade.Shader.Define(mat, "/Face/Looks/Skin/Tex")
    shader.CreateIdAttr("UsdUVTexture")
    shader.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./tex.exr"))
    mat.GetRootLayer().Save()
    geo = Usd.Stage.CreateNew(str(folder / "geo.usda"))
    UsdGeom.SetStageUpAxis(geo, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(geo, 0.001)
    p, f = octahedron()
    mesh = UsdGeom.Mesh.Define(geo, "/Face/Skin/Mesh")
    mesh.CreatePointsAttr([tuple(v) for v in p * 50.0])
    mesh.CreateFaceVertexCountsAttr([3] * len(f))
    mesh.CreateFaceVertexIndicesAttr(f.ravel().tolist())
    mesh.CreateSubdivisionSchemeAttr("loop")
    mesh.GetPrim().CreateAttribute("userProperties:preview", Sdf.ValueTypeNames.Asset).Set(
        Sdf.AssetPath("./old.usdz"))
    geo.GetRootLayer().Save()
    (folder / "clips").mkdir(exist_ok=True)
    clip = Usd.Stage.CreateNew(str(folder / "clips" / "c0.usda"))
    clip.DefinePrim("/Face/Clip")
    clip.GetRootLayer().Save()
    root = Usd.Stage.CreateNew(str(folder / "root.usda"))
    UsdGeom.SetStageUpAxis(root, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(root, 0.001)
    root.GetRootLayer().subLayerPaths = ["./mat.usda", "./geo.usda"]
    face = root.DefinePrim("/Face", "Xform")
    root.SetDefaultPrim(face)
    clips = Usd.ClipsAPI(root.DefinePrim("/Face/Clip"))
    clips.SetClipAssetPaths([Sdf.AssetPath("./clips/c0.usda")])
    clips.SetClipPrimPath("/Face/Clip")
    clips.SetClipActive([(0.0, 0.0)])
    clips.SetClipTimes([(0.0, 0.0)])
    root.GetRootLayer().Save()
    return folder / "root.usda"


def _snapshot(folder: pathlib.Path) -> dict:
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None) for p in sorted(folder.rglob("*"))}


def _refused(tmp_path, capsys, argv, overwritten: str):
    before = _snapshot(tmp_path)
    capsys.readouterr()
    status = cli.main([str(a) for a in argv])
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("usdface: error:")]
    assert status == 1, err
    assert len(err) == 1 and "would overwrite the input" in err[0] and overwritten in err[0], err
    assert _snapshot(tmp_path) == before  # nothing written, nothing left behind
    assert not [p for p in tmp_path.rglob("*") if TEMP_MARK in p.name]


# (command line over the asset, the file it would have written over); {d} is the asset's folder
CASES = {
    "shot over a sublayer": (["shot", "{d}/root.usda", "-o", "{d}/mat.usda"], "mat.usda"),
    "shot over the other sublayer": (["shot", "{d}/root.usda", "-o", "{d}/geo.usda"], "geo.usda"),
    "shot over a clip": (["shot", "{d}/root.usda", "-o", "{d}/clips/c0.usda"], "c0.usda"),
    "render over a texture": (["render", "{d}/root.usda", "-o", "{d}/tex.exr", "--spp", "1"], "tex.exr"),
    "compose's payload companion over an input": (["compose", "{d}/x.payload.usda", "{d}/geo.usda", "-o", "{d}/x.usda"],
                                                  "x.payload.usda"),
    "subdivide in place": (["subdivide", "{d}/geo.usda", "-o", "{d}/geo.usda"], "geo.usda"),
    "subdivide over a sublayer": (["subdivide", "{d}/root.usda", "-o", "{d}/geo.usda"], "geo.usda"),
    "subdivide through a symlink": (["subdivide", "{d}/root.usda", "-o", "{d}/link.usda"], "root.usda"),
    "subdivide onto a hard link": (["subdivide", "{d}/root.usda", "-o", "{d}/hard.usda"], "root.usda"),
    "package over a package it names": (["package", "{d}/root.usda", "-o", "{d}/old.usdz"], "old.usdz"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_no_command_writes_over_what_it_reads(tmp_path, capsys, case):
    d = tmp_path / "asset"
    _asset(d)
    (d / "x.payload.usda").write_bytes((d / "mat.usda").read_bytes())
    os.symlink(d / "root.usda", d / "link.usda")
    os.link(d / "root.usda", d / "hard.usda")
    argv, overwritten = CASES[case]
    _refused(tmp_path, capsys, [a.format(d=d) for a in argv], overwritten)


def test_a_build_never_writes_over_a_file_its_recipe_reads(tmp_path, capsys):
    """A recipe whose stage would write over another stage's input (or a layer that input pulls in) is
    refused before its first stage runs; so is an output inside the build's own state folder."""
    d = tmp_path / "b"
    _asset(d)
    recipe = tmp_path / "r.toml"
    recipe.write_text('[stages.material]\noutput = "mat.usda"\n\n'
                      '[stages.root]\nstage = "compose"\noutput = "face.usda"\n'
                      'inputs = { layers = ["b/root.usda"] }\n')
    _refused(tmp_path, capsys, ["build", recipe, "-o", d], "mat.usda")
    recipe.write_text('[stages.material]\noutput = ".usdface/state/x.usda"\n')
    capsys.readouterr()
    assert cli.main(["build", str(recipe), "-o", str(tmp_path / "c")]) == 1
    assert "inside .usdface/" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["package", "subdivide", "shot", "compose", "check"])
def test_a_fifo_dependency_is_refused_not_opened(tmp_path, command):
    """A sublayer that is a FIFO would block USD forever: every USD-reading command refuses it first
    (run in a subprocess under a timeout: a hang fails the test instead of stopping the suite)."""
    d = tmp_path / "asset"
    _asset(d)
    os.mkfifo(d / "pipe.usda")
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(d / "root.usda"))
    layer.subLayerPaths.append("./pipe.usda")
    layer.Save()
    out = {"package": "o.usdz", "subdivide": "o.usda", "shot": "o.usda", "compose": "o.usda"}.get(command)
    argv = [command, str(d / "root.usda")] + (["-o", str(tmp_path / out)] if out else [])
    r = subprocess.run([sys.executable, "-m", "usdface.cli", *argv], capture_output=True, text=True, timeout=60)
    lines = [line for line in r.stderr.splitlines() if line.startswith("usdface: error:") or "Traceback" in line]
    if command == "check":  # check reports it as the file's error, one line of its own
        assert r.returncode == 1 and "FIFO" in r.stdout + r.stderr and "Traceback" not in r.stderr, r.stderr
        return
    assert r.returncode == 1 and len(lines) == 1 and "FIFO" in lines[0] and "pipe.usda" in lines[0], r.stderr
    assert not (tmp_path / out).exists()


def test_a_root_written_where_its_own_input_names_it_is_refused(tmp_path, capsys):
    """An input that sublayers a file not written yet, and the output at that very path: the new layer would
    sublayer the input that sublayers it (a cycle through the output)."""
    d = tmp_path / "asset"
    _asset(d)
    (d / "a.usda").write_text("#usda 1.0\n(\n    subLayers = [@./cyc.usda@]\n)\n")
    before = _snapshot(tmp_path)
    capsys.readouterr()
    assert cli.main(["compose", str(d / "a.usda"), str(d / "geo.usda"), "-o", str(d / "cyc.usda")]) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("usdface: error:")]
    assert len(err) == 1 and "a cycle" in err[0] and "cyc.usda" in err[0], err
    assert _snapshot(tmp_path) == before


def test_dependencies_are_found_where_usd_looks(tmp_path):
    """Through a symlinked layer, relative paths anchor at the link's folder (as USD anchors them); UDIM
    tiles are listed; a hostile crate sublayer is refused before USD parses it."""
    from usdface.errors import UsdFaceError
    from usdface.usd import depends

    (tmp_path / "A").mkdir()
    (tmp_path / "B").mkdir()
    (tmp_path / "A" / "a.usda").write_text("#usda 1.0\n(\n    subLayers = [@./s.usda@]\n)\n")
    os.symlink("../A/a.usda", tmp_path / "B" / "a.usda")
    (tmp_path / "B" / "s.usda").write_text("#usda 1.0\n")
    found = depends.walk([tmp_path / "B" / "a.usda"])
    assert (tmp_path / "B" / "s.usda").resolve() in found.layers and not found.unresolved
    (tmp_path / "t.usda").write_text('#usda 1.0\ndef "X"\n{\n    asset inputs:file = @./tex.<UDIM>.png@\n}\n')
    for tile in (1001, 1002):
        (tmp_path / f"tex.{tile}.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    assert {p.name for p in depends.walk([tmp_path / "t.usda"]).assets} == {"tex.1001.png", "tex.1002.png"}
    from tests.usd import hostile

    bad = hostile.huge_path_count(tmp_path)
    (tmp_path / "r.usda").write_text(f"#usda 1.0\n(\n    subLayers = [@./{pathlib.Path(bad).name}@]\n)\n")
    with pytest.raises(UsdFaceError, match="corrupt crate"):
        depends.walk([tmp_path / "r.usda"])


def test_replacing_an_output_keeps_the_old_companions_still_in_use(tmp_path, capsys):
    """Writing an output again removes the previous run's companions it no longer writes only when they are
    certainly that output's own: written by the same stage, not read by this run, and recorded by no other
    output. So a compose over a material layer's name keeps the shader definition it reads, another
    stage writing ``a.usda`` keeps the shader ``b.usda`` shares, and a preview written over a board's PNG
    keeps the board's description."""
    d = tmp_path / "w"
    _asset(d)
    shader = d / "shaders" / "LafortuneSkin.usda"

    def run(*argv):
        capsys.readouterr()
        status = cli.main([str(a) for a in argv])
        assert status == 0, capsys.readouterr().err

    run("material", "-o", d / "a.usda")
    run("material", "-o", d / "b.usda")
    assert shader.is_file()
    run("compose", shader, d / "geo.usda", "-o", d / "a.usda", "--no-payload")  # reads the shader
    assert shader.is_file()
    run("material", "-o", d / "a.usda")
    run("compose", d / "geo.usda", "-o", d / "a.usda", "--no-payload")  # b.usda's state records the shader
    assert shader.is_file()
    run("board", "-o", d / "board.png", "--dpi", "25")
    board_json = (d / "board.json").read_bytes()
    run("preview", d / "root.usda", "-o", d / "board.png", "--size", "32", "32")  # another stage
    assert (d / "board.json").read_bytes() == board_json
    # the rule that still holds: the same stage, run again without a companion, removes its own old one
    run("compose", d / "mat.usda", d / "geo.usda", "-o", d / "c.usda")
    assert (d / "c.payload.usda").is_file()
    run("compose", d / "mat.usda", d / "geo.usda", "-o", d / "c.usda", "--no-payload")
    assert not (d / "c.payload.usda").exists()


def test_no_output_changes_another_outputs_products(tmp_path, capsys):
    """A companion never changes a file another output of the folder records as its product (face.usda and
    face.usdc would share face.payload.usda), ``-o`` never names another output's companion, writing the bytes
    a file holds already is no change (two material layers share one shader definition), and a replaced
    output keeps the old companion a root composed from it still reads."""
    d = tmp_path / "w"
    _asset(d)

    def run(*argv):
        capsys.readouterr()
        status = cli.main([str(a) for a in argv])
        err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("usdface: error:")]
        return status, err

    assert run("material", "-o", d / "m.usda")[0] == 0
    assert run("material", "-o", d / "n.usda")[0] == 0  # the same shader bytes: shared
    shader = (d / "shaders" / "LafortuneSkin.usda").read_bytes()
    status, err = run("material", "-o", d / "shaders" / "LafortuneSkin.usda")
    assert status == 1 and len(err) == 1 and "is the shader of" in err[0], err
    assert "m.usda" in err[0] or "n.usda" in err[0], err
    assert (d / "shaders" / "LafortuneSkin.usda").read_bytes() == shader
    assert run("compose", d / "mat.usda", d / "geo.usda", "-o", d / "face.usda")[0] == 0
    payload = (d / "face.payload.usda").read_bytes()
    status, err = run("compose", d / "geo.usda", "-o", d / "face.usdc")
    assert status == 1 and len(err) == 1 and "would change face.payload.usda, the payload of face.usda" in err[0], err
    assert (d / "face.payload.usda").read_bytes() == payload and not (d / "face.usdc").exists()
    assert not [p for p in d.rglob("*") if TEMP_MARK in p.name]
    # a root composed over face.usda's payload layer: face.usda rewritten without one keeps it
    assert run("compose", d / "face.payload.usda", "-o", d / "p.usda", "--no-payload")[0] == 0
    assert run("compose", d / "mat.usda", d / "geo.usda", "-o", d / "face.usda", "--no-payload")[0] == 0
    assert (d / "face.payload.usda").read_bytes() == payload


def test_a_removed_outputs_companions_are_free_again(tmp_path, capsys):
    """Once an output is removed, the companions its state recorded are nobody's: another output may write
    them (the rule protects outputs that exist)."""
    d = tmp_path / "w"
    d.mkdir()
    capsys.readouterr()
    assert cli.main(["hat", "--no-top", "--no-front-sides", "-o", str(d / "hat.json")]) == 0
    assert cli.main(["hat", "-o", str(d / "hat2.json")]) == 1  # its PNGs would change hat.json's
    (d / "hat.json").unlink()
    assert cli.main(["hat", "-o", str(d / "hat2.json")]) == 0, capsys.readouterr().err


@pytest.mark.parametrize("argv, companion", [
    (["hat", "-o", "hat.json"], "front.png"),            # the printable targets beside the hat's JSON
    (["board", "-o", "board.png"], "board.json"),        # the board's definition beside its picture
    (["material", "-o", "m.usda"], "shaders/LafortuneSkin.usda"),  # the shader definition a material reads
])
def test_a_companion_never_replaces_a_file_no_run_wrote(tmp_path, capsys, argv, companion):
    """A companion product the user did not name never replaces a file that no usdface run recorded (a
    hand-made ``front.png`` beside ``hat -o hat.json``): one line naming it, nothing written; once it is
    moved away the command runs."""
    d = tmp_path / "w"
    (d / companion).parent.mkdir(parents=True, exist_ok=True)
    (d / companion).write_bytes(b"made by hand")
    before = _snapshot(d)
    capsys.readouterr()
    status = cli.main([a if a.startswith("-") or a == argv[0] else str(d / a) for a in argv])
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("usdface: error:")]
    assert status == 1 and len(err) == 1, err
    assert f"would replace {companion}" in err[0] and "which no usdface run in this folder wrote" in err[0], err
    assert _snapshot(d) == before and not [p for p in d.rglob("*") if TEMP_MARK in p.name]
    (d / companion).unlink()
    assert cli.main([a if a.startswith("-") or a == argv[0] else str(d / a) for a in argv]) == 0
    assert (d / companion).read_bytes() != b"made by hand"


def test_a_layers_own_companion_is_replaced_when_the_state_is_gone(tmp_path, capsys):
    """In a folder whose ``.usdface`` state was removed, a layer's companion is still its own when the existing
    layer's provenance records it with the same sha256 (compose's payload layer): the rerun replaces it."""
    import shutil

    d = tmp_path / "w"
    _asset(d)
    assert cli.main(["compose", str(d / "mat.usda"), str(d / "geo.usda"), "-o", str(d / "face.usda")]) == 0
    first = (d / "face.payload.usda").read_bytes()
    shutil.rmtree(d / ".usdface")
    capsys.readouterr()
    shutil.copy(d / "geo.usda", d / "geo2.usda")
    assert cli.main(["compose", str(d / "mat.usda"), str(d / "geo2.usda"), "-o", str(d / "face.usda")]) == 0, \
        capsys.readouterr().err
    assert (d / "face.payload.usda").read_bytes() != first
    # a payload edited by hand since is no longer the one the layer recorded: refused
    shutil.rmtree(d / ".usdface")
    (d / "face.payload.usda").write_text((d / "face.payload.usda").read_text() + "\n# edited\n")
    edited = (d / "face.payload.usda").read_bytes()
    capsys.readouterr()
    assert cli.main(["compose", str(d / "mat.usda"), str(d / "geo.usda"), "-o", str(d / "face.usda")]) == 1
    assert "would replace face.payload.usda" in capsys.readouterr().err
    assert (d / "face.payload.usda").read_bytes() == edited


@pytest.mark.parametrize("target", ["a file", "nothing (dangling)"])
def test_a_companion_never_replaces_a_link(tmp_path, capsys, target):
    """A symbolic link where a companion goes is the user's (usdface writes files), whether it points at a
    file or nowhere: refused, the link kept."""
    d = tmp_path / "w"
    d.mkdir()
    if target == "a file":
        (d / "mine.png").write_bytes(b"mine")
    os.symlink("mine.png", d / "front.png")
    capsys.readouterr()
    assert cli.main(["hat", "-o", str(d / "hat.json")]) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("usdface: error:")]
    assert len(err) == 1 and "would replace the link front.png (the front of this output)" in err[0], err
    assert os.readlink(d / "front.png") == "mine.png" and not (d / "hat.json").exists()
