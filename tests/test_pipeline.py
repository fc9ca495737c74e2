"""The stage contract and the runner: parameter checks, input and output checks, commits that
survive failures and kills, the workspace lock, skipping, recipes and the root's time base."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import textwrap
from dataclasses import dataclass

import pytest

from usdface import contract, files, pipeline
from usdface.contract import Input, Stage, StageResult, param
from usdface.errors import UsdFaceError
from conftest import REPO


# --------------------------------------------------------------------------- a tiny stage for the mechanics

@dataclass
class ToyParams:
    """Parameters of the toy stage."""

    size: float = param(1.0, "edge of the square", units="mm", min=0.0, min_open=True, max=100.0)
    count: int = param(2, "how many", min=1, max=10)
    pair: tuple[float, float] = param((1.0, 2.0), "two numbers", min=-5.0, max=5.0)
    mode: str = param("a", "a mode", choices=("a", "b"))
    fail: str = param("", "where to fail (testing)", choices=("", "before", "after_temps", "interrupt"))


def _toy_run(inputs, output, params: ToyParams) -> StageResult:
    from usdface.usd import stage as usdstage

    text = pathlib.Path(inputs["source"]).read_text() if inputs.get("source") else ""
    if params.fail == "before":
        raise UsdFaceError("failing before writing anything")
    output.temp("notes").write_text(f"{text}|{params.size}|{params.count}\n")
    if params.fail == "after_temps":
        raise UsdFaceError("failing after writing a companion")
    if params.fail == "interrupt":
        raise KeyboardInterrupt
    stage = usdstage.new_stage()
    from pxr import UsdGeom

    UsdGeom.Xform.Define(stage, "/Face/Toy")
    return StageResult(layer=stage, metrics={"size": params.size}, timings={"seconds_spent": 0.01})


TOY = Stage(name="toy", help="a toy stage", params=ToyParams,
            inputs={"source": Input("a text file", (".txt",), optional=True)},
            output="toy.usda", suffixes=(".usda",), run=_toy_run,
            products=lambda out, params: {"notes": out.with_suffix(".notes.txt")})


def _toy(tmp_path, name="toy.usda", **params):
    return pipeline.run_stage(TOY, {}, tmp_path / name, params or None, log=lambda m: None)


# --------------------------------------------------------------------------- parameters

@pytest.mark.parametrize("name,value,needle", [
    ("size", float("nan"), "finite"), ("size", "inf", "finite"), ("size", 0.0, "> 0"), ("size", -1, "> 0"),
    ("size", 1e300, "<= 100"), ("size", "abc", "number"), ("size", True, "number"),
    ("count", 1.5, "integer"), ("count", 0, ">= 1"), ("count", "2x", "integer"), ("count", 10**30, "<= 10"),
    ("pair", (1.0,), "2 values"), ("pair", (1.0, float("nan")), "finite"), ("pair", (0.0, 9.0), "<= 5"),
    ("mode", "c", "one of a, b"), ("nope", 1, "unknown parameter"),
])
def test_bad_parameters_are_one_line_errors(name, value, needle):
    with pytest.raises(UsdFaceError, match=needle) as exc:
        contract.make_params(ToyParams, {name: value})
    assert "\n" not in str(exc.value) and name in str(exc.value) and "np.float64" not in str(exc.value)


def test_parameters_are_converted_from_text_and_toml():
    p = contract.make_params(ToyParams, {"size": "2.5", "count": "3", "pair": "0.5 -1", "mode": "b"})
    assert (p.size, p.count, p.pair, p.mode) == (2.5, 3, (0.5, -1.0), "b")
    assert contract.params_record(p)["pair"] == [0.5, -1.0]
    with pytest.raises(UsdFaceError, match="size"):
        contract.check_params(ToyParams(size=-3.0))  # a script's hand-made Params is checked too


def test_the_cli_options_come_from_params(cli, tmp_path):
    r = cli("fit", "--help")
    assert r.returncode == 0
    for flag in ("--lambda START END", "--d0 START END", "--frame {head,scan}", "--max-landmark-error", "--bound"):
        assert flag in r.stdout, flag
    scan, lm = tmp_path / "scan.ply", tmp_path / "lm.json"
    scan.write_text("ply\n")
    lm.write_text("{}")
    for args, needle in ((["--lambda", "0", "0"], "--lambda must be > 0"), (["--lambda", "nan", "1"], "finite"),
                         (["--mu", "-1", "1"], "--mu must be > 0"),
                         (["--iterations", "0"], "--iterations must be >= 1"),
                         (["--bound", "-1"], "--bound must be > 0"), (["--smooth", "-1"], "--smooth must be >= 0"),
                         (["--level", "9"], "--level must be <= 6"), (["--level", "5"], "USDFACE_ALLOW_LARGE=1"),
                         (["--project-level", "0"], ">= 1"),
                         (["--mu", "1e300", "1e300"], "<= 1e+06")):
        r = cli("fit", scan, "--landmarks", lm, "-o", tmp_path / "g.usda", *args)
        assert r.returncode == 1 and "Traceback" not in r.stderr, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr, (args, r.stderr)
    assert not (tmp_path / "g.usda").exists()


# --------------------------------------------------------------------------- inputs and outputs

def test_input_checks_before_work(tmp_path):
    with pytest.raises(UsdFaceError, match="no such file"):
        pipeline.run_stage(TOY, {"source": tmp_path / "missing.txt"}, tmp_path / "toy.usda")
    with pytest.raises(UsdFaceError, match="is a folder"):
        pipeline.run_stage(TOY, {"source": tmp_path}, tmp_path / "toy.usda")
    fifo = tmp_path / "pipe.txt"
    os.mkfifo(fifo)
    with pytest.raises(UsdFaceError, match="not a regular file"):  # and no hang
        pipeline.run_stage(TOY, {"source": fifo}, tmp_path / "toy.usda")
    with pytest.raises(UsdFaceError, match="must be a .txt file"):
        pipeline.run_stage(TOY, {"source": REPO + "/README.md"}, tmp_path / "toy.usda")
    with pytest.raises(UsdFaceError, match="has no input 'other'"):
        pipeline.run_stage(TOY, {"other": "x"}, tmp_path / "toy.usda")
    with pytest.raises(UsdFaceError, match="needs its input 'scan'"):
        pipeline.run_stage("fit", {}, tmp_path / "g.usda")


def test_output_checks_before_work(tmp_path):
    with pytest.raises(UsdFaceError, match="must be a .usda file"):
        _toy(tmp_path, "toy.png")
    with pytest.raises(UsdFaceError, match="folder does not exist"):
        _toy(tmp_path, "missing/toy.usda")
    (tmp_path / "dir.usda").mkdir()
    with pytest.raises(UsdFaceError, match="is a folder"):
        _toy(tmp_path, "dir.usda")
    ro = tmp_path / "ro.usda"
    ro.write_text("#usda 1.0\n")
    ro.chmod(0o444)
    if not os.access(ro, os.W_OK):  # root may write read-only files: then there is nothing to refuse
        with pytest.raises(UsdFaceError, match="read-only"):
            _toy(tmp_path, "ro.usda")
    src = tmp_path / "same.usda"
    src.write_text("#usda 1.0\n")
    with pytest.raises(UsdFaceError, match="overwrite the input"):
        pipeline.run_stage("shot", {"asset": src}, src)
    assert src.read_text() == "#usda 1.0\n"


# --------------------------------------------------------------------------- commits

def test_products_commit_together_with_provenance(tmp_path):
    src = tmp_path / "src.txt"
    src.write_text("hello")
    r = pipeline.run_stage(TOY, {"source": src}, tmp_path / "toy.usda", {"size": 3.0}, log=lambda m: None)
    assert set(r.products) == {"main", "notes"}
    assert (tmp_path / "toy.notes.txt").read_text() == "hello|3.0|2\n"
    from usdface.usd import stage as usdstage

    prov = usdstage.get_provenance(usdstage.open_stage(tmp_path / "toy.usda"))
    assert prov["stage"] == "toy" and prov["parameters"]["size"] == 3.0
    assert prov["inputs"]["source"] == {"path": "./src.txt", "sha256": files.file_sha256(src)}
    assert prov["metrics"]["outputs"]["notes"]["sha256"] == files.file_sha256(tmp_path / "toy.notes.txt")
    assert "seconds_spent" not in str(prov)  # timings go to the build state, not the layer
    (state_file,) = (tmp_path / ".usdface" / "state").glob("toy.usda-*.json")
    state = json.loads(state_file.read_text())
    assert state["timings"]["seconds_spent"] == 0.01 and state["key"] == prov["key"]
    assert not [p for p in tmp_path.rglob(f"*{files.TEMP_MARK}*")]


@pytest.mark.parametrize("fail", ["before", "after_temps", "interrupt"])
def test_failures_leave_old_outputs_and_no_temporary_files(tmp_path, fail):
    _toy(tmp_path, size=1.0)
    before = {p: p.read_bytes() for p in (tmp_path / "toy.usda", tmp_path / "toy.notes.txt")}
    with pytest.raises(KeyboardInterrupt if fail == "interrupt" else UsdFaceError):
        _toy(tmp_path, size=2.0, fail=fail)
    assert {p: p.read_bytes() for p in before} == before
    assert not [p for p in tmp_path.rglob(f"*{files.TEMP_MARK}*")]


def test_a_killed_commit_is_rolled_forward_and_dead_temps_are_removed(tmp_path):
    ws = pipeline.Workspace(tmp_path)
    ws.state_dir.mkdir()
    final_a, final_b = tmp_path / "a.txt", tmp_path / "b.txt"
    final_a.write_text("old a")
    final_b.write_text("old b")
    tmp_a, tmp_b = files.temp_name(final_a), files.temp_name(final_b)
    tmp_b.write_text("new b")  # a was renamed already when the run was killed
    final_a.write_text("new a")
    (ws.state_dir / "journal-a.json").write_text(json.dumps(
        {"renames": [[tmp_a.name, final_a.name], [tmp_b.name, final_b.name]]}))
    dead = tmp_path / f".x{files.TEMP_MARK}999999999-abcd.usda"  # a pid that cannot be alive
    dead.write_text("partial")
    live = files.temp_name(tmp_path / "y.usda")  # ours: alive
    live.write_text("in progress")
    with ws.locked():
        ws.clean_temps([tmp_path])
    assert (final_a.read_text(), final_b.read_text()) == ("new a", "new b")
    assert not ws.journals() and not dead.exists()
    assert not tmp_a.exists() and not tmp_b.exists()


def test_a_second_run_into_the_same_folder_is_refused(tmp_path):
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {REPO + '/tests'!r})
        from usdface import pipeline
        with pipeline.Workspace({str(tmp_path)!r}).locked():
            print("locked", flush=True)
            time.sleep(30)
    """)
    holder = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(UsdFaceError, match="another usdface run is writing into this folder"):
            _toy(tmp_path)
    finally:
        holder.kill()
        holder.wait()
    _toy(tmp_path)  # the lock dies with its holder (even a SIGKILLed one)
    assert (tmp_path / "toy.usda").is_file()


# --------------------------------------------------------------------------- recipes

def _recipe(tmp_path, text, name="r.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.mark.parametrize("text,needle", [
    ("[stages.x]\nstage = 'nope'\n", "unknown stage 'nope'"),
    ("[stages.fit]\nfoo = 1\n", "unknown key 'foo'"),
    ("[stages.fit]\nparams = { level = 99 }\n", "level must be <= 6"),
    ("[stages.fit]\ninputs = { nose = 'a.ply' }\n", "has no input 'nose'"),
    ("[stages.root]\nstage = 'compose'\ninputs = { layers = ['@fit'] }\n", "@fit, which the recipe does not define"),
    ("[stages.a]\nstage = 'shot'\noutput = 'a.usda'\ninputs = { asset = '@b' }\n[stages.b]\nstage = 'shot'\n"
     "output = 'b.usda'\ninputs = { asset = '@a' }\n", "circle"),
    ("[stages.fit]\noutput = '../outside.usda'\n", "inside the build folder"),
    ("[stage.fit]\n", "unknown table [stage]"),
    ("[stages.fit\n", "not a valid TOML"),
    ("[recipe]\ninclude = 'r.toml'\n[stages.fit]\n", "includes itself"),
    ("[stages.fit]\ninputs = ['a.ply']\n", "inputs must be a table"),
    ("[stages.fit]\nstage = ['fit']\n", "stage must be the name of a stage"),
    ("recipe = 'x'\n[stages.fit]\n", "must be tables"),
    ("stages = 3\n", "must be tables"),
    ("[stages]\nfit = 3\n", "stages.fit must be a table"),
    ("[recipe]\ninclude = 3\n[stages.fit]\n", "include must be"),
    ("[stages.a]\nstage = 'material'\noutput = 'm.usda'\n[stages.b]\nstage = 'material'\noutput = 'm.usda'\n",
     "two stages write m.usda"),
])
def test_bad_recipes_are_one_line_errors(tmp_path, text, needle):
    with pytest.raises(UsdFaceError, match=needle.replace("[", r"\[").replace("]", r"\]")) as exc:
        pipeline.load_recipe(_recipe(tmp_path, text))
    assert "\n" not in str(exc.value)


def test_scan_recipe_names_missing_inputs_and_set_overrides(tmp_path):
    with pytest.raises(UsdFaceError, match="stages.fit: stage fit needs its input 'scan'"):
        pipeline.build(f"{REPO}/pipelines/scan.toml", tmp_path / "out")
    with pytest.raises(UsdFaceError, match="use STAGE.NAME=VALUE"):
        pipeline.load_recipe(f"{REPO}/pipelines/scan.toml", ["fit.level"])
    with pytest.raises(UsdFaceError, match="stage of the recipe"):
        pipeline.load_recipe(f"{REPO}/pipelines/scan.toml", ["nose.level=2"])
    r = pipeline.load_recipe(f"{REPO}/pipelines/scan.toml", ["fit.level=2", "fit.scan=a/scan.ply",
                                                             "render.resolution=[64, 48]"])
    fit = next(s for s in r.steps if s.id == "fit")
    assert fit.params["level"] == 2 and fit.inputs["scan"] == str(pathlib.Path("a/scan.ply").absolute())
    assert [s.id for s in r.steps].index("fit") < [s.id for s in r.steps].index("compose")
    sample = pipeline.load_recipe(f"{REPO}/pipelines/sample.toml")
    order = [s.id for s in sample.steps]
    assert order.index("subject") < order.index("fit") < order.index("compose") < order.index("shot") < order.index(
        "render")
    # the steps are named for their stages, and the motion step's inputs for what they hold
    assert all(s.id == s.stage.name for s in sample.steps if s.stage.name in ("compose", "motion", "fit", "eyes"))
    motion = next(s for s in sample.steps if s.id == "motion")
    assert set(motion.inputs) == {"markers", "face", "map", "gaze"}
    assert motion.inputs["markers"] == "@mocap" and motion.inputs["face"] == ["@mouth", "@eyes"]
    assert set(next(s for s in r.steps if s.id == "motion").inputs) == {"eyes", "gaze"}


def _including(tmp_path, body: str) -> pathlib.Path:
    """A recipe of the user's own beside ``tmp_path`` that includes the shipped scan recipe."""
    recipe = tmp_path / "mine.toml"
    recipe.write_text('[recipe]\ninclude = "scan"\n' + textwrap.dedent(body))
    return recipe


def test_a_recipe_drops_an_inherited_input_or_parameter(tmp_path):
    """``drop`` takes away what an include set (a deep merge alone only adds and replaces): the motion step
    given markers instead of the inherited eyes layer, the gaze step's frame range back to its default."""
    recipe = _including(tmp_path, """
        [stages.motion]
        drop = ["inputs.eyes", "inputs.gaze"]
        inputs = { markers = "take.c3d", face = "@eyes", map = "map.json" }

        [stages.gaze]
        drop = ["params.frames"]
        """)
    steps = {s.id: s for s in pipeline.load_recipe(recipe).steps}
    assert steps["motion"].inputs == {"markers": str(tmp_path / "take.c3d"), "face": "@eyes",
                                      "map": str(tmp_path / "map.json")}
    assert "frames" not in steps["gaze"].params and steps["gaze"].params["fps"] == 60.0
    # without the drop, the inherited input stays beside the new one
    kept = _including(tmp_path, '[stages.motion]\ninputs = { markers = "take.c3d" }\n')
    assert set(next(s for s in pipeline.load_recipe(kept).steps if s.id == "motion").inputs) == {
        "eyes", "gaze", "markers"}


@pytest.mark.parametrize("drop, needle", [
    ('["inputs.map"]', "no included recipe gives the step 'motion' that input"),
    ('["params.radius"]', "no included recipe gives the step 'motion' that param"),
    ('["eyes"]', 'use "inputs.NAME" or "params.NAME"'),
    ('["outputs.eyes"]', 'use "inputs.NAME" or "params.NAME"'),
    ('"inputs.eyes"', "drop must be a list"),
])
def test_a_bad_drop_is_one_line_naming_the_recipe(tmp_path, drop, needle):
    recipe = _including(tmp_path, f"[stages.motion]\ndrop = {drop}\n")
    with pytest.raises(UsdFaceError, match=needle) as info:
        pipeline.load_recipe(recipe)
    assert "mine.toml" in str(info.value) and "stages.motion" in str(info.value)


def test_the_old_step_id_root_still_names_compose_with_a_warning(tmp_path):
    """``root`` is ``compose`` now: a table overriding it, ``--set root.X``, ``@root`` and ``--only root`` keep
    working for a release, each with a FutureWarning naming the new id; both tables at once are an error."""
    from usdface.errors import UsdFaceDeprecation

    recipe = _including(tmp_path, """
        [stages.root]
        params = { fps = 30.0 }

        [stages.still]
        stage = "shot"
        output = "still.usda"
        inputs = { asset = "@root" }
        """)
    with pytest.warns(UsdFaceDeprecation, match="'root' is now 'compose'") as caught:
        r = pipeline.load_recipe(recipe, ["root.name=Ada"])
    steps = {s.id: s for s in r.steps}
    assert "root" not in steps and steps["compose"].params["fps"] == 30.0
    assert steps["compose"].params["name"] == "Ada" and steps["compose"].output == "face.usda"
    assert steps["still"].inputs["asset"] == "@compose"
    assert len(caught) == 3  # the table, the --set, the reference
    from usdface.pipeline.recipe import closure

    with pytest.warns(UsdFaceDeprecation, match="--only root: the step 'root' is now 'compose'"):
        assert closure(r.steps, ["root"], recipe) == {"compose", "material", "motion", "gaze", "mouth", "eyes", "fit"}
    both = _including(tmp_path, "[stages.root]\nparams = { fps = 30.0 }\n[stages.compose]\nparams = { fps = 24.0 }\n")
    with pytest.raises(UsdFaceError, match=r"\[stages.root\] and \[stages.compose\] are one step"):
        with pytest.warns(UsdFaceDeprecation):
            pipeline.load_recipe(both)
    # a recipe of its own (no include) keeps its own step called root: nothing is renamed
    own = tmp_path / "own.toml"
    own.write_text('[stages.root]\nstage = "compose"\noutput = "face.usda"\ninputs = { layers = ["a.usda"] }\n')
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert [s.id for s in pipeline.load_recipe(own).steps] == ["root"]


def test_the_motion_stage_takes_its_old_input_names_with_a_warning(tmp_path):
    """``markers`` is the markers file and ``eyes`` the eyes layer; the old forms (an eyes layer positionally,
    a markers file as ``eyes``) map to them for a release, with a FutureWarning; both at once is an error."""
    from usdface.errors import UsdFaceDeprecation
    from usdface.motion.stage import _old_names

    take, eyes = tmp_path / "take.c3d", tmp_path / "eyes.usdc"
    assert _old_names({"markers": take, "face": eyes}) == (take, None)
    assert _old_names({"eyes": eyes, "gaze": eyes}) == (None, eyes)
    with pytest.warns(UsdFaceDeprecation, match="give the eyes layer with --eyes"):
        assert _old_names({"markers": eyes}) == (None, eyes)
    with pytest.warns(UsdFaceDeprecation, match="as the markers input"):
        assert _old_names({"eyes": take}) == (take, None)
    with pytest.raises(UsdFaceError, match="give the markers once"):
        _old_names({"eyes": take, "markers": take})
    with pytest.raises(UsdFaceError, match="give the eyes layer once"):
        _old_names({"markers": eyes, "eyes": eyes})


# --------------------------------------------------------------------------- the root's time base

def _take(path, fps, start, end, dx):
    """An animated layer: /Face translates by dx per time code."""
    from pxr import Sdf, Usd, UsdGeom

    layer = Sdf.Layer.CreateNew(str(path))
    layer.timeCodesPerSecond = fps
    layer.startTimeCode, layer.endTimeCode = start, end
    stage = Usd.Stage.Open(layer)
    op = UsdGeom.Xform.Define(stage, "/Face").AddTranslateOp()
    op.Set((start * dx, 0, 0), start)
    op.Set((end * dx, 0, 0), end)
    layer.Save()
    return path


def test_take_placement_arithmetic():
    from usdface.usd.stage import take_placement

    rate, start, end, offs = take_placement([{"fps": 30, "start": 0, "end": 90}, None,
                                             {"fps": 60, "start": 0, "end": 120}], None, [0.0, 0.0, 0.5])
    # 30 fps for 3 s and 60 fps for 2 s, the second starting 0.5 s in: the root runs at 60 fps over 0..180
    assert (rate, start, end, offs) == (60.0, 0.0, 180.0, [0.0, 0.0, 30.0])
    assert take_placement([None], None, [0.0])[:3] == (24.0, None, None)


def test_root_lines_up_takes_of_different_rates_in_seconds(tmp_path):
    from pxr import Usd, UsdGeom

    head = _take(tmp_path / "head.usda", 30, 0, 90, 1.0)       # 1 mm per 1/30 s
    motion = _take(tmp_path / "motion.usda", 60, 0, 120, 1.0)  # 1 mm per 1/60 s
    r = pipeline.run_stage("compose", {"layers": [motion, head]}, tmp_path / "face.usda",
                           {"offsets": "motion.usda=0.5"}, log=lambda m: None)
    assert r.metrics["fps"] == 60 and r.metrics["animated_takes"] == 2
    stage = Usd.Stage.Open(str(tmp_path / "face.usda"))
    assert stage.GetTimeCodesPerSecond() == 60
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, 180.0)
    # at 1.5 s (root time 90): the motion take (strongest) is 1.0 s into its own clock -> frame 60 -> 60 mm
    x = UsdGeom.Xformable(stage.GetPrimAtPath("/Face")).ComputeLocalToWorldTransform(90).ExtractTranslation()[0]
    assert x == pytest.approx(60.0)
    with pytest.raises(UsdFaceError, match="offsets name 'nope.usda'"):
        pipeline.run_stage("compose", {"layers": [head]}, tmp_path / "f2.usda", {"offsets": "nope.usda=1"})
    with pytest.raises(UsdFaceError, match="LAYER=SECONDS"):
        pipeline.run_stage("compose", {"layers": [head]}, tmp_path / "f2.usda", {"offsets": "head.usda=soon"})


def test_size_limits_are_lifted_only_deliberately(monkeypatch):
    from usdface.fit.stage import Params
    from usdface.render.stage import RenderParams

    monkeypatch.delenv(contract.ALLOW_LARGE_ENV, raising=False)
    with pytest.raises(UsdFaceError, match="over the size limit 4 .*USDFACE_ALLOW_LARGE=1 to allow up to 6"):
        contract.make_params(Params, {"level": 5})
    with pytest.raises(UsdFaceError, match="spp = 1000000 is over the size limit 65536"):
        contract.make_params(RenderParams, {"spp": 10**6})
    monkeypatch.setenv(contract.ALLOW_LARGE_ENV, "1")
    assert contract.make_params(Params, {"level": 5}).level == 5
    assert contract.make_params(RenderParams, {"spp": 10**6}).spp == 10**6
    with pytest.raises(UsdFaceError, match="level must be <= 6"):
        contract.make_params(Params, {"level": 7})  # the hard bound stays


def test_input_size_cap_is_lifted_only_deliberately(tmp_path, monkeypatch):
    f = tmp_path / "big.ply"
    f.write_bytes(b"x" * 100)
    monkeypatch.delenv(contract.ALLOW_LARGE_ENV, raising=False)
    with pytest.raises(UsdFaceError, match="over the 10 bytes limit .*USDFACE_ALLOW_LARGE=1"):
        files.check_input_file(f, max_bytes=10)
    monkeypatch.setenv(contract.ALLOW_LARGE_ENV, "1")
    assert files.check_input_file(f, max_bytes=10).st_size == 100


def test_registering_every_stage_imports_nothing_heavy():
    """``usdface --help`` builds every stage's sub-command; that must not import the renderer or plotting."""
    code = ("import sys, usdface.cli as c; c.build_parser(); "
            "print(' '.join(m for m in ('mitsuba', 'drjit', 'matplotlib', 'cv2', 'bpy', 'pyrender', 'OpenImageIO', "
            "'igl', 'embreex', 'pymeshlab', 'trimesh') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "", f"heavy modules imported by the registry: {r.stdout.strip()}"


def test_the_key_covers_input_paths_not_only_their_bytes(tmp_path):
    """Found in review: compose of a.usda, then of b.usda with the same bytes, was skipped, leaving a root that
    still sublayered a.usda."""
    a, b = tmp_path / "a.usda", tmp_path / "b.usda"
    for p in (a, b):
        p.write_text('#usda 1.0\n(\n    defaultPrim = "Face"\n    metersPerUnit = 0.001\n    upAxis = "Y"\n)\n\n'
                     'def Xform "Face"\n{\n}\n')
    out = tmp_path / "out"
    r1 = pipeline.run_stage("compose", {"layers": [a]}, out / "face.usda", create_folder=True, skip_current=True,
                            workspace=out, log=lambda m: None)
    r2 = pipeline.run_stage("compose", {"layers": [b]}, out / "face.usda", skip_current=True, workspace=out,
                            log=lambda m: None)
    assert not r1.extra.get("skipped") and not r2.extra.get("skipped")
    assert "../b.usda" in (out / "face.usda").read_text()


def test_a_malformed_journal_is_discarded_not_a_traceback(tmp_path):
    ws = pipeline.Workspace(tmp_path)
    ws.state_dir.mkdir()
    (ws.state_dir / "journal-x.json").write_text(json.dumps({"renames": [["x"]]}))
    (ws.state_dir / "journal-y.json").write_text(json.dumps({"renames": [["../../etc/t", "../../etc/passwd"]]}))
    with ws.locked():
        pass
    assert not ws.journals()


def test_a_shipped_include_does_not_depend_on_the_current_folder(tmp_path, monkeypatch):
    (tmp_path / "scan").mkdir()  # a folder named like the shipped recipe
    own = tmp_path / "mine.toml"
    own.write_text('[recipe]\ninclude = "scan"\n[stages.fit]\nparams = { level = 2 }\n')
    monkeypatch.chdir(tmp_path)
    r = pipeline.load_recipe(own)
    assert "render" in [s.id for s in r.steps]


# --------------------------------------------------------------------------- products known at run time

@dataclass
class ClipParams:
    """Parameters of the toy stage with run-time products."""

    clips: int = param(3, "how many clip files", min=0, max=20)
    tag: str = param("a", "written into every file")
    fail: str = param("", "where to fail (testing)", choices=("", "after_temps"))


def _clips_run(inputs, output, params: ClipParams) -> StageResult:
    from usdface.usd import stage as usdstage

    folder = output.path.with_name(f"{output.path.stem}.clips")
    for i in range(params.clips):
        output.add_product(f"clip_{i:04d}", folder / f"clip_{i:04d}.txt")
        output.temp(f"clip_{i:04d}").write_text(f"{params.tag}{i}")
    if params.fail:
        raise UsdFaceError("failing after writing the clips")
    return StageResult(layer=usdstage.new_stage(), metrics={"clips": params.clips})


CLIPS = Stage(name="clips", help="a toy stage adding products at run time", params=ClipParams, inputs={},
              output="toy.usda", suffixes=(".usda",), run=_clips_run)


def _clips(tmp_path, **params):
    return pipeline.run_stage(CLIPS, {}, tmp_path / "toy.usda", params or None, log=lambda m: None,
                              skip_current=True)


def _clip_files(tmp_path):
    folder = tmp_path / "toy.clips"
    return {p.name: p.read_text() for p in sorted(folder.glob("*"))} if folder.is_dir() else {}


def test_products_added_at_run_time_commit_hash_and_skip_like_declared_ones(tmp_path):
    r = _clips(tmp_path, clips=3)
    assert set(r.products) == {"main", "clip_0000", "clip_0001", "clip_0002"}
    assert _clip_files(tmp_path) == {"clip_0000.txt": "a0", "clip_0001.txt": "a1", "clip_0002.txt": "a2"}
    assert not [p for p in tmp_path.rglob(f"*{files.TEMP_MARK}*")]
    (state_file,) = (tmp_path / ".usdface" / "state").glob("toy.usda-*.json")
    state = json.loads(state_file.read_text())
    assert state["products"]["clip_0001"] == files.file_sha256(tmp_path / "toy.clips" / "clip_0001.txt")
    assert state["paths"]["clip_0002"] == "toy.clips/clip_0002.txt" and state["added"][0] == "clip_0000"
    from usdface.usd import stage as usdstage

    prov = usdstage.get_provenance(usdstage.open_stage(tmp_path / "toy.usda"))
    assert prov["metrics"]["outputs"]["clip_0002"]["path"] == "./toy.clips/clip_0002.txt"
    again = _clips(tmp_path, clips=3)
    assert again.extra.get("skipped") and set(again.products) == set(r.products)
    # a run-time product changed on disk makes the output stale, like a declared one
    (tmp_path / "toy.clips" / "clip_0001.txt").write_text("edited")
    assert not _clips(tmp_path, clips=3).extra.get("skipped")
    assert _clip_files(tmp_path)["clip_0001.txt"] == "a1"
    (tmp_path / "toy.clips" / "clip_0002.txt").unlink()
    assert not _clips(tmp_path, clips=3).extra.get("skipped")


def test_a_rerun_with_fewer_products_removes_the_stale_ones_only(tmp_path):
    _clips(tmp_path, clips=4)
    foreign = tmp_path / "toy.clips" / "mine.txt"  # not recorded by the state: never removed
    foreign.write_text("keep")
    other = tmp_path / "other.clips.txt"
    other.write_text("keep")
    r = _clips(tmp_path, clips=2, tag="b")
    assert set(r.products) == {"main", "clip_0000", "clip_0001"}
    assert _clip_files(tmp_path) == {"clip_0000.txt": "b0", "clip_0001.txt": "b1", "mine.txt": "keep"}
    assert other.read_text() == "keep"
    foreign.unlink()
    _clips(tmp_path, clips=0)
    assert not (tmp_path / "toy.clips").exists()  # the folder it leaves empty goes too
    assert (tmp_path / "toy.usda").is_file()


def test_a_stale_product_rewritten_by_someone_else_is_kept(tmp_path):
    # the previous run's clip_0002 was since overwritten (another stage or a person wrote that path):
    # it is no longer this output's product, so a shorter rerun leaves it alone
    _clips(tmp_path, clips=3)
    theirs = tmp_path / "toy.clips" / "clip_0002.txt"
    theirs.write_text("someone else's")
    _clips(tmp_path, clips=1, tag="b")
    assert _clip_files(tmp_path) == {"clip_0000.txt": "b0", "clip_0002.txt": "someone else's"}


def test_a_failed_run_leaves_the_old_set_of_run_time_products(tmp_path):
    _clips(tmp_path, clips=3)
    before = _clip_files(tmp_path)
    with pytest.raises(UsdFaceError):
        _clips(tmp_path, clips=1, tag="c", fail="after_temps")
    with pytest.raises(UsdFaceError):
        _clips(tmp_path, clips=5, tag="c", fail="after_temps")
    assert _clip_files(tmp_path) == before
    assert not [p for p in tmp_path.rglob(f"*{files.TEMP_MARK}*")]
    assert _clips(tmp_path, clips=3).extra.get("skipped")


def test_add_product_refuses_clashes_and_paths_outside_the_output_folder(tmp_path):
    out = contract.Output(tmp_path / "a.usda", {"notes": tmp_path / "a.txt"})
    assert out.add_product("clip", tmp_path / "c" / "x.txt") == tmp_path / "c" / "x.txt"
    assert out.temp("clip").parent == tmp_path / "c" and out.added == ["clip"]
    for name, path in [("main", tmp_path / "m.txt"), ("notes", tmp_path / "b.txt"), ("two", tmp_path / "a.txt"),
                       ("far", tmp_path.parent / "x.txt")]:
        with pytest.raises(ValueError):
            out.add_product(name, path)


def test_a_killed_commit_with_stale_products_is_rolled_forward(tmp_path):
    """Killed between the renames and the removal of the previous run's extra clips: the journal finishes both."""
    _clips(tmp_path, clips=3)
    ws = pipeline.Workspace(tmp_path)
    folder = tmp_path / "toy.clips"
    tmp0 = files.temp_name(folder / "clip_0000.txt")
    tmp0.write_text("new0")
    (ws.state_dir / "journal-toy.json").write_text(json.dumps(
        {"renames": [[os.path.relpath(tmp0, tmp_path), "toy.clips/clip_0000.txt"]],
         "removes": ["toy.clips/clip_0001.txt", "toy.clips/clip_0002.txt"]}))
    with ws.locked():
        pass
    assert _clip_files(tmp_path) == {"clip_0000.txt": "new0"}
    assert not ws.journals() and not tmp0.exists()
    # a journal naming a removal outside the workspace is foreign: dropped whole, nothing touched
    (ws.state_dir / "journal-x.json").write_text(json.dumps({"renames": [], "removes": ["../outside.txt"]}))
    (tmp_path.parent / "outside.txt").write_text("safe")
    with ws.locked():
        pass
    assert (tmp_path.parent / "outside.txt").read_text() == "safe" and not ws.journals()
    (tmp_path.parent / "outside.txt").unlink()


def test_a_run_killed_mid_commit_of_run_time_products_is_finished_by_the_next(tmp_path):
    """A real kill (SIGKILL from inside the commit) of a run going from 3 clips to 1: the next run rolls it forward."""
    _clips(tmp_path, clips=3)
    script = textwrap.dedent(f"""
        import os, signal, sys
        sys.path[:0] = [{str(REPO)!r}, {os.path.join(str(REPO), 'tests')!r}]
        from usdface import pipeline
        import test_pipeline as tp
        real = os.replace
        calls = []
        def replace(a, b):
            real(a, b)
            calls.append(b)
            if len(calls) == 3:  # the journal, the clip and the layer renamed, the state not yet
                os.kill(os.getpid(), signal.SIGKILL)
        os.replace = replace
        pipeline.run_stage(tp.CLIPS, {{}}, {str(tmp_path / 'toy.usda')!r}, {{"clips": 1, "tag": "k"}},
                           log=lambda m: None)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == -9, proc.stderr
    assert pipeline.Workspace(tmp_path).journals()
    r = _clips(tmp_path, clips=1, tag="k")
    assert r.extra.get("skipped")  # the roll-forward wrote the state: the killed run's products are current
    assert _clip_files(tmp_path) == {"clip_0000.txt": "k0"}
    assert not [p for p in tmp_path.rglob(f"*{files.TEMP_MARK}*")]


def test_a_product_pattern_expands_to_every_matching_product_in_name_order(tmp_path):
    r = pipeline.load_recipe(f"{REPO}/pipelines/sample.toml", ["capture.board_photos=3"])
    outputs = {s.id: tmp_path / s.output for s in r.steps}
    got = pipeline.resolve_refs("@capture.board_*", outputs, r.steps)
    assert [pathlib.Path(p).name for p in got] == ["view_00.jpg", "view_01.jpg", "view_02.jpg"]
    assert pipeline.resolve_refs("@capture.board", outputs, r.steps) == [str(tmp_path / "capture" / "board.json")]
    with pytest.raises(UsdFaceError, match=r"@capture.nothing_\*: no product of stage capture-sample matches"):
        pipeline.resolve_refs("@capture.nothing_*", outputs, r.steps)


def test_a_shared_temporary_folder_is_never_an_outer_workspace(tmp_path):
    """A stage once run straight in a sticky, world-writable folder (/tmp) leaves its state there; outputs in
    folders below it keep their own workspace (else every test under /tmp shared one lock)."""
    import os
    import stat

    from usdface.pipeline import STATE_DIR, find_workspace

    shared = tmp_path / "tmp"
    (shared / STATE_DIR).mkdir(parents=True)
    (shared / STATE_DIR / "lock").write_text("")
    below = shared / "pytest" / "test0"
    below.mkdir(parents=True)
    assert find_workspace(below) == shared  # an ordinary folder holding build state is the workspace
    os.chmod(shared, 0o1777)
    try:
        assert find_workspace(below) == below
        assert find_workspace(shared) == shared  # the folder itself still is, when the output is there
    finally:
        os.chmod(shared, stat.S_IRWXU)


def test_a_failed_run_removes_the_product_folders_it_made(tmp_path):
    """A stage that fails leaves no empty product folders behind (albedo.textures/, capture-sample's stills/,
    ...), and keeps folders that were there before or that hold something else."""
    from dataclasses import dataclass

    from usdface.contract import Stage
    from usdface.errors import UsdFaceError
    from usdface.pipeline import run_stage

    @dataclass
    class NoParams:
        pass

    made = []

    def run(inputs, output, params):
        made.extend(p.parent for p in output.products.values())
        output.temp("texture").write_text("half")
        raise UsdFaceError("the photographs are unusable")

    stage = Stage(name="failing", help="", params=NoParams, inputs={}, output="x.usda", suffixes=(".usda",), run=run,
                  products=lambda out, params: {"texture": out.parent / "x.textures" / "deep" / "a.exr",
                                                "other": out.parent / "keep" / "b.exr"})
    keep = tmp_path / "keep"
    keep.mkdir()
    (keep / "mine.txt").write_text("not usdface's")
    with pytest.raises(UsdFaceError, match="unusable"):
        run_stage(stage, {}, tmp_path / "x.usda", log=lambda m: None, workspace=tmp_path)
    assert (tmp_path / "x.textures" / "deep") in made  # the runner had made it for the stage
    assert not (tmp_path / "x.textures").exists()
    assert keep.is_dir() and (keep / "mine.txt").is_file() and len(list(keep.iterdir())) == 1


@pytest.mark.parametrize("value, options, want", [
    ("1:3", {}, (1.0, 3.0, 1.0)), ((2, 5), {}, (2.0, 5.0, 1.0)), ("-1e3:-5", {}, (-1000.0, -5.0, 1.0)),
    ("1:2:0.5", {"step": True}, (1.0, 2.0, 0.5)), ("4", {"single": True}, (4.0, 4.0, 1.0)),
    ("1:2:0.5", {}, "use A:B"), ("4", {}, "use A:B"), ("1-3", {"step": True, "single": True}, "(numbers)"),
    ("nan:1", {}, "must be finite"), ("1:inf", {}, "must be finite"), ("3:1", {}, "runs backwards"),
    ("1:2:0", {"step": True}, "STEP must be > 0"), ("1:2:3:4", {"step": True}, "use A:B or A:B:STEP"),
])
def test_one_frame_range_parser(value, options, want):
    """contract.parse_range is every command's frame-range reader (render, preview, gaze, motion)."""
    if isinstance(want, tuple):
        assert contract.parse_range(value, **options) == want
    else:
        with pytest.raises(UsdFaceError, match=want.replace("(", r"\(").replace(")", r"\)")):
            contract.parse_range(value, **options)


def test_a_renamed_parameter_keeps_its_old_name_for_a_release():
    """albedo's --c and --p are --merge-offset and --merge-power: the old names still set them (a recipe's
    --set, a script, the command line's unlisted old flag), each with a FutureWarning naming the new one."""
    from usdface.albedo.stage import AlbedoParams
    from usdface.cli import build_parser
    from usdface.errors import UsdFaceDeprecation

    with pytest.warns(UsdFaceDeprecation, match=r"stages.albedo: c is now merge_offset"):
        p = contract.make_params(AlbedoParams, {"c": "0.3", "merge_power": 2}, "stages.albedo: ")
    assert (p.merge_offset, p.merge_power) == (0.3, 2.0)
    with pytest.warns(UsdFaceDeprecation, match="--p is now --merge-power"):
        assert contract.make_params(AlbedoParams, {"p": 3}, "--").merge_power == 3.0
    parser = build_parser()
    args = parser.parse_args(["albedo", "a.jpg", "--face", "f.usda", "--camera", "c.json", "--lights", "l.json",
                              "--poses", "p.usda", "-o", "x.usda", "--c", "0.1"])
    assert args.old_c == "0.1" and args.param_merge_offset is None
    helptext = parser._subparsers._group_actions[0].choices["albedo"].format_help()
    assert "--merge-offset" in helptext and "--c " not in helptext and "--c\n" not in helptext


def test_a_renamed_input_keeps_its_old_role_for_a_release(tmp_path):
    """render's input is the shot and preview's the asset (both were `stage`): the old role still names them in
    run_stage and a recipe's inputs, with a FutureWarning; both names at once is an error."""
    from usdface.errors import UsdFaceDeprecation
    from usdface.pipeline.registry import get_stage
    from usdface.pipeline.runner import resolve_inputs

    render = get_stage("render")
    shot = tmp_path / "shot.usda"
    shot.write_text("#usda 1.0\n")
    assert resolve_inputs(render, {"shot": shot})["shot"] == shot
    with pytest.warns(UsdFaceDeprecation, match="input 'stage' is now 'shot'"):
        assert resolve_inputs(render, {"stage": shot})["shot"] == shot
    with pytest.raises(UsdFaceError, match="input 'shot' given twice"):
        with pytest.warns(UsdFaceDeprecation):
            resolve_inputs(render, {"shot": shot, "stage": shot})
    recipe = _including(tmp_path, '[stages.preview]\ninputs = { stage = "@fit" }\n')
    with pytest.warns(UsdFaceDeprecation, match="input 'stage' is now 'asset'"):
        steps = {s.id: s for s in pipeline.load_recipe(recipe).steps}
    assert steps["preview"].inputs == {"asset": "@fit"}


def test_old_and_new_names_meet_as_one_field(tmp_path):
    """An old name and its new one name one field: a new name set over an inherited old one (by --set or an
    including recipe) replaces it, both in one table or one call are an error, and a step's markers given as
    the motion step's old `eyes` input replace the inherited `markers`."""
    from usdface.albedo.stage import AlbedoParams
    from usdface.errors import UsdFaceDeprecation

    old = tmp_path / "old.toml"
    old.write_text('[recipe]\ninclude = "sample"\n[stages.capture]\nparams = { frames = 30 }\n'
                   '[stages.render]\ninputs = { stage = "my_shot.usda" }\n')
    with pytest.warns(UsdFaceDeprecation):
        steps = {s.id: s for s in pipeline.load_recipe(old, ["capture.frame_count=10",
                                                             "render.shot=other.usda"]).steps}
    assert steps["capture"].params["frame_count"] == 10 and "frames" not in steps["capture"].params
    assert steps["render"].inputs == {"shot": str(pathlib.Path("other.usda").absolute())}
    top = tmp_path / "top.toml"
    top.write_text('[recipe]\ninclude = "old.toml"\n[stages.capture]\nparams = { frame_count = 12 }\n')
    with pytest.warns(UsdFaceDeprecation):
        assert next(s for s in pipeline.load_recipe(top).steps if s.id == "capture").params["frame_count"] == 12
    twice = tmp_path / "twice.toml"
    twice.write_text('[recipe]\ninclude = "sample"\n[stages.albedo]\nparams = { c = 0.1, merge_offset = 0.3 }\n')
    with pytest.raises(UsdFaceError, match="twice.toml: stages.albedo: param 'merge_offset' is given twice"):
        with pytest.warns(UsdFaceDeprecation):
            pipeline.load_recipe(twice)
    with pytest.raises(UsdFaceError, match="merge_offset is given twice"):
        with pytest.warns(UsdFaceDeprecation):
            contract.make_params(AlbedoParams, {"merge_offset": 0.3, "c": 0.1})
    with pytest.warns(UsdFaceDeprecation, match="as the markers input"):
        motion = next(s for s in pipeline.load_recipe("sample", ["motion.eyes=take.c3d"]).steps if s.id == "motion")
    assert motion.inputs["markers"] == str(pathlib.Path("take.c3d").absolute()) and "eyes" not in motion.inputs
    bad = tmp_path / "bad.toml"
    (tmp_path / "base.toml").write_text('[stages.gaze]\noutput = "g.usdc"\nparams = "abc"\n')
    bad.write_text('[recipe]\ninclude = "base.toml"\n[stages.gaze]\ndrop = ["params.fps"]\n')
    with pytest.raises(UsdFaceError, match="the included params is not a table"):
        pipeline.load_recipe(bad)


def test_a_rename_alone_reruns_nothing(tmp_path):
    """A build recorded under the old names (albedo's samples and c, render's stage input) is current for the
    same values under the new ones: the key is compared once the recorded names take their new names."""
    import hashlib

    from usdface.pipeline.registry import get_stage
    from usdface.pipeline.runner import run_key, same_key

    albedo = get_stage("albedo")
    params = contract.make_params(albedo.params, {"merge_offset": 0.3, "texel_samples": 8})
    doc, key = run_key(albedo, params, {"face": "ab"}, {"face": {"path": "face.usda"}}, {})
    old = json.loads(json.dumps(doc))
    old["params"]["c"] = old["params"].pop("merge_offset")
    old["params"]["samples"] = old["params"].pop("texel_samples")
    digest = lambda d: hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()  # noqa: E731
    assert same_key(albedo, key, {"key": digest(old), "key_doc": old})
    assert not same_key(albedo, key, {"key": digest({**old, "params": {**old["params"], "c": 0.2}}),
                                      "key_doc": {**old, "params": {**old["params"], "c": 0.2}}})
    render = get_stage("render")
    r_params = contract.make_params(render.params, {})
    doc, key = run_key(render, r_params, {"shot": "cd"}, {"shot": {"path": "shot.usda"}}, {})
    old = {**doc, "inputs": {"stage": "cd"}, "input_paths": {"stage": "shot.usda"}}
    assert same_key(render, key, {"key": digest(old), "key_doc": old})
    assert not same_key(render, key, None) and not same_key(render, key, {"key": "x"})
    # a many-file input: its files are recorded as ROLE0, ROLE1, ... (track's footage was frames)
    track = get_stage("track")
    t_params = contract.make_params(track.params, {})
    doc, key = run_key(track, t_params, {"footage": ["a", "b"]},
                       {"footage0": {"path": "f0.png"}, "footage1": {"path": "f1.png"}}, {})
    old = {**doc, "inputs": {"frames": ["a", "b"]}, "input_paths": {"frames0": "f0.png", "frames1": "f1.png"}}
    assert same_key(track, key, {"key": digest(old), "key_doc": old})


# --------------------------------------------------------------------------- several rest layers for one input

@dataclass
class _NoParams:
    pass


def _who_run(inputs, output, params) -> StageResult:
    """Reads the composed ``face`` (one file, or several layers) and records what it composed to."""
    from usdface.usd import stage as usdstage

    face = usdstage.open_stage(inputs["face"])
    output.temp("who").write_text(face.GetPrimAtPath("/Face/Thing").GetAttribute("who").Get())
    return StageResult(layer=usdstage.new_stage(), metrics={"several": isinstance(inputs["face"], list)})


WHO = Stage(name="who", help="reads a rest face of several layers", params=_NoParams,
            inputs={"face": Input("the rest face, or several layers", (".usda",), positional=True, layers=True),
                    "one": Input("one file only", (".usda",), optional=True)},
            output="who.usda", suffixes=(".usda",), run=_who_run,
            products=lambda out, params: {"who": out.with_suffix(".who.txt")})


def _thing(path, who):
    path.write_text(f'#usda 1.0\n(\n    defaultPrim = "Face"\n    metersPerUnit = 0.001\n    upAxis = "Y"\n)\n\n'
                    f'def Xform "Face"\n{{\n    def Xform "Thing"\n    {{\n        custom string who = "{who}"\n'
                    f'    }}\n}}\n')
    return path


def test_an_input_of_several_layers_is_their_composition_strongest_first(tmp_path):
    """``Input(layers=True)``: one file stays one path (its key and provenance as a single input's), several
    are a list that the stage reads as one composition (the first the strongest), from run_stage, a recipe's
    list and the command line; an input without ``layers`` still takes one file."""
    from pxr import Sdf

    from usdface.pipeline.runner import resolve_inputs

    mouth, eyes = _thing(tmp_path / "mouth.usda", "mouth"), _thing(tmp_path / "eyes.usda", "eyes")
    for sub in "abc":
        (tmp_path / sub).mkdir()
    assert resolve_inputs(WHO, {"face": eyes})["face"] == eyes
    assert resolve_inputs(WHO, {"face": [eyes]})["face"] == eyes  # a list of one is one file
    assert resolve_inputs(WHO, {"face": [mouth, eyes]})["face"] == [mouth, eyes]
    with pytest.raises(UsdFaceError, match="nope.usda"):
        resolve_inputs(WHO, {"face": [mouth, tmp_path / "nope.usda"]})
    with pytest.raises(UsdFaceError, match="input 'face' names the layer .*mouth.usda twice"):
        resolve_inputs(WHO, {"face": [mouth, eyes, tmp_path / "." / "mouth.usda"]})
    one = pipeline.run_stage(WHO, {"face": eyes}, tmp_path / "a" / "who.usda", log=lambda m: None)
    assert (tmp_path / "a" / "who.who.txt").read_text() == "eyes" and not one.metrics["several"]
    two = pipeline.run_stage(WHO, {"face": [mouth, eyes]}, tmp_path / "b" / "who.usda", log=lambda m: None)
    assert (tmp_path / "b" / "who.who.txt").read_text() == "mouth" and two.metrics["several"]
    flipped = pipeline.run_stage(WHO, {"face": [eyes, mouth]}, tmp_path / "c" / "who.usda", log=lambda m: None)
    assert (tmp_path / "c" / "who.who.txt").read_text() == "eyes" and not flipped.extra.get("skipped")
    from usdface.pipeline.runner import prepare

    keys = [prepare(WHO, {"face": f}, tmp_path / "k.usda").key for f in ([mouth, eyes], [eyes, mouth], eyes, [eyes])]
    assert keys[0] != keys[1] and keys[2] == keys[3] != keys[0]  # the order counts; a list of one is one file
    record = Sdf.Layer.FindOrOpen(str(tmp_path / "b" / "who.usda")).customLayerData["usdface"]["inputs"]
    assert [record[k]["path"] for k in ("face0", "face1")] == ["../mouth.usda", "../eyes.usda"]
    assert Sdf.Layer.FindOrOpen(str(tmp_path / "a" / "who.usda")).customLayerData["usdface"]["inputs"]["face"][
        "path"] == "../eyes.usda"
    # a recipe's list, and the command line's --face A B
    from usdface.pipeline import recipe as recipe_mod

    assert recipe_mod._recipe_input(["@mouth", "@eyes"], WHO.inputs["face"], "") == ["@mouth", "@eyes"]
    assert recipe_mod._recipe_input(["@eyes"], WHO.inputs["face"], "") == "@eyes"
    with pytest.raises(UsdFaceError, match="input takes one file, got 2"):
        recipe_mod._recipe_input(["a.usda", "b.usda"], WHO.inputs["one"], "")
    for spec in (WHO.inputs["face"], WHO.inputs["one"]):  # an empty list is one line, not an IndexError
        with pytest.raises(UsdFaceError, match="got 0"):
            recipe_mod._recipe_input([], spec, "")
        with pytest.raises(UsdFaceError, match="empty list"):
            recipe_mod._override_input([], spec)
    import argparse

    from usdface import cli as cli_mod

    parser = argparse.ArgumentParser()
    cli_mod.add_stage_command(parser.add_subparsers(dest="command"), WHO)
    args = parser.parse_args(["who", str(mouth), str(eyes), "-o", str(tmp_path / "d.usda")])
    assert args.input_face == [str(mouth), str(eyes)]
    # a flag of several layers before the positional file: argparse's nargs="+" swallows it; given back
    take = Stage(name="take", help="t", params=_NoParams, run=_who_run, output="t.usda", suffixes=(".usda",),
                 inputs={"markers": Input("a take", (".txt", ".usda"), positional=True, optional=True),
                         "face": Input("layers", (".usda",), optional=True, layers=True)})
    parser = argparse.ArgumentParser()
    cli_mod.add_stage_command(parser.add_subparsers(dest="command"), take)
    args = parser.parse_args(["take", "--face", str(mouth), str(eyes), "take.txt", "-o", "t.usda"])
    assert args.input_markers is None and args.input_face[-1] == "take.txt"
    cli_mod._unswallow(take, args)
    assert args.input_markers == "take.txt" and args.input_face == [str(mouth), str(eyes)]
    args = parser.parse_args(["take", "--face", str(mouth), str(eyes), "-o", "t.usda"])
    cli_mod._unswallow(take, args)  # a layer the positional input also takes stays a layer
    assert args.input_markers is None and args.input_face == [str(mouth), str(eyes)]
