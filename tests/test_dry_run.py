"""``usdface build --dry-run`` (pipeline.plan): exactly the stages a build would run, with the reason in
words, and nothing run or written: not a product, not the build's state, not the folder itself."""

from __future__ import annotations

import json
import pathlib

from usdface import cli, pipeline

CAMERA = {"usdface": "camera", "image_size": [1280, 720], "focal_px": [1400.0, 1400.0], "principal_px": [640, 360]}


def _recipe(tmp_path: pathlib.Path) -> pathlib.Path:
    (tmp_path / "camera.json").write_text(json.dumps(CAMERA))
    recipe = tmp_path / "r.toml"
    recipe.write_text('[stages.material]\noutput = "material.usda"\n\n'
                      '[stages.camera]\noutput = "camera.usda"\ninputs = { camera = "camera.json" }\n\n'
                      '[stages.root]\nstage = "compose"\noutput = "face.usda"\n'
                      'inputs = { layers = ["@material", "@camera"] }\n')
    return recipe


def _snapshot(folder: pathlib.Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _plan(recipe, out, *sets, **options) -> dict[str, list[str]]:
    return {s.id: s.reasons for s in pipeline.plan(recipe, out, list(sets), **options)}


def test_the_plan_names_exactly_what_would_run_and_why(tmp_path, capsys, monkeypatch):
    from usdface.version import __version__ as version

    recipe = _recipe(tmp_path)
    out = tmp_path / "build"
    assert _plan(recipe, out) == {k: ["not built yet"] for k in ("material", "camera", "root")}
    assert not out.exists()  # planned, not made
    pipeline.build(recipe, out, log=lambda m: None)
    before = _snapshot(out)
    assert _plan(recipe, out) == {"material": [], "camera": [], "root": []}
    # a changed parameter: its stage, and what reads from it; the camera is left alone
    assert _plan(recipe, out, "material.specular=0.5") == {
        "material": ["parameter specular 1 -> 0.5"], "camera": [], "root": ["it reads from material, which runs"]}
    # a changed input file
    (tmp_path / "camera.json").write_text(json.dumps({**CAMERA, "focal_px": [1500.0, 1500.0]}))
    assert _plan(recipe, out) == {"material": [], "camera": ["input camera changed"],
                                  "root": ["it reads from camera, which runs"]}
    assert _plan(recipe, out, force=True, only=["camera"]) == {"camera": ["--force"]}
    import usdface.version

    monkeypatch.setattr(usdface.version, "__version__", "9.9")
    assert _plan(recipe, out, only=["material"]) == {"material": [f"usdface {version} -> 9.9"]}
    monkeypatch.undo()
    assert _snapshot(out) == before  # nothing run, nothing written, the state included
    # a product edited or removed by hand
    (tmp_path / "camera.json").write_text(json.dumps(CAMERA))
    (out / "material.usda").write_text((out / "material.usda").read_text() + "\n")
    assert _plan(recipe, out)["material"] == ["its product main was changed on disk"]
    (out / "material.usda").unlink()
    assert _plan(recipe, out)["material"] == ["its product main is missing"]
    # the command line: the plan, one line per stage, and nothing run
    capsys.readouterr()
    assert cli.main(["build", str(recipe), "-o", str(out), "--dry-run", "--set", "camera.near=20"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == ["[1/3] material: would run: its product main is missing",
                     "[2/3] camera: would run: parameter near 10 -> 20",
                     "[3/3] root: would run: it reads from camera, material, which run",
                     f"plan for {out}: 3 of 3 stages would run; nothing was run (--dry-run)"], lines
    assert not (out / "material.usda").exists()


def test_a_state_without_its_key_parts_says_so(tmp_path):
    """A build recorded by a usdface that did not keep the key's parts still plans: the key differs, and the
    plan says it cannot say more."""
    recipe = _recipe(tmp_path)
    out = tmp_path / "build"
    pipeline.build(recipe, out, log=lambda m: None)
    ws = pipeline.Workspace(out)
    state_file = ws.state_path(out / "material.usda")
    state = json.loads(state_file.read_text())
    state.pop("key_doc")
    state["key"] = "0" * 64
    state_file.write_text(json.dumps(state))
    assert _plan(recipe, out)["material"] == ["the key it was built with is not recorded (built by an older usdface)"]
