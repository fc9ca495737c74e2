"""Fuzzing every stage's command-line options (Hypothesis): the CLI contract holds for any option value.

For each registered stage (:func:`usdface.pipeline.stages`) option values are drawn from its ``Params``
fields: valid values, the bounds and just past them, NaN, infinities, huge and 400-digit numbers,
negatives, wrong types, empty and very long strings, unicode, a wrong number of values for pairs.
``usdface.cli.main`` runs in-process on small valid inputs made once per module, and must

- exit 0, 1 or argparse's 2 (an unparsable command line: one `usdface: error:` line naming the command's --help);
- on 1 print exactly one ``usdface: error:`` line under 300 characters (warnings aside), never a
  traceback (an exception escaping ``main`` fails the test);
- on failure leave nothing behind: no output, no companion, no ``.usdface~`` temporary file.

Slow stages (render, fit, subject, preview) get few examples and cheap settings (``--spp 1
--resolution 8 8``, ``--iterations 1 --level 1``): for the options that set the cost, the valid values
drawn are the cheapest ones. ``HYPOTHESIS_PROFILE=nightly`` draws 20 times as many examples, unseeded
(``USDFACE_FUZZ_SCALE=N``: N times as many).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import pathlib
import shutil
import tempfile
import typing

import numpy as np
import pytest

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from usdface import cli, contract, pipeline
from usdface.files import TEMP_MARK

#: Examples per stage are EXAMPLES times this: 1 by default (about 25 s on 2 cores), 20 in the nightly
#: profile (about 8 minutes); USDFACE_FUZZ_SCALE=N sets it for a run of a chosen length.
SCALE = int(os.environ.get("USDFACE_FUZZ_SCALE") or (20 if os.environ.get("HYPOTHESIS_PROFILE") == "nightly" else 1))

#: Examples per stage in the default (ci) profile.
EXAMPLES = {"basemesh": 40, "subject": 8, "fit": 30, "material": 200, "compose": 200, "shot": 100, "render": 100,
            "preview": 20, "eyes": 12, "gaze": 60, "motion": 20, "hat": 20, "track": 30, "board": 30, "calibrate": 8,
            "camera": 60, "capture-sample": 3, "motion-sample": 3, "albedo-sample": 3,
            "albedo": 8, "edit": 40, "mouth": 30}
#: Options that set a run's cost: their valid values are drawn from the cheapest ones.
CHEAP = {"fit": {"level": (1, 1), "project_level": (1, 1), "iterations": (1, 2)},
         "render": {"spp": (1, 2), "resolution": (1, 8), "max_depth": (1, 2)},
         "preview": {"size": (1, 8)}, "eyes": {"texture_size": (64, 64)}, "motion": {"max_frames": (1, 30)},
         "hat": {"dpi": (72, 100)}, "board": {"dpi": (25, 60)},
         "capture-sample": {"seed": (0, 0), "frame_count": (1, 2), "width": (64, 128), "height": (64, 128),
                            "stills": (0, 1), "stills_width": (64, 128), "stills_height": (64, 128),
                            "board_photos": (0, 1), "clicks": (1, 1)},
         "motion-sample": {"seed": (0, 0), "frame_count": (1, 5), "markers": (12, 20), "truth_stride": (1, 5)},
         "albedo-sample": {"seed": (0, 0), "photos": (1, 1), "width": (64, 96), "height": (64, 96),
                           "texture_size": (16, 32), "spp": (1, 1), "bracket": (0, 1), "board_photos": (0, 0),
                           "clicks": (1, 1)},
         "albedo": {"size": (16, 32), "texel_samples": (1, 2), "light_rays": (4, 4)}}
#: Options always given (first, so that a drawn value of the same option overrides them).
BASE_OPTIONS = {"fit": ["--iterations", "1", "--level", "1", "--project-level", "1"],
                "render": ["--spp", "1", "--resolution", "8", "8"],
                "preview": ["--size", "8", "8"], "eyes": ["--texture-size", "64"], "gaze": ["--frames", "0:20"],
                "capture-sample": ["--frame-count", "2", "--width", "96", "--height", "64", "--stills", "0",
                                   "--board-photos", "1"],
                "motion-sample": ["--frame-count", "3", "--markers", "20"],
                "albedo-sample": ["--photos", "1", "--width", "64", "--height", "64", "--texture-size", "16",
                                  "--spp", "1", "--bracket", "0", "--board-photos", "0"],
                "albedo": ["--size", "16"]}
STATS = {"cases": 0, "by_rc": {}}


# --------------------------------------------------------------------------- inputs, made once

@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """Small valid inputs: a base layer (``basemesh``), a shot over it, a material, a scan + landmarks."""
    from usdface.io.landmarks import write_landmarks
    from usdface.io.ply import write_ply
    from usdface.simulators.makehuman import FACE_REFERENCE_PATH

    d = tmp_path_factory.mktemp("fuzz_inputs")
    assert cli.main(["basemesh", "-o", str(d / "base.usda")]) == 0
    assert cli.main(["shot", str(d / "base.usda"), "-o", str(d / "shot.usda")]) == 0
    ref = np.load(FACE_REFERENCE_PATH)
    write_ply(d / "scan.ply", ref["points"].astype(float), ref["faces"].astype(np.int64), comments=("units mm",))
    write_landmarks(d / "landmarks.json",
                    {str(n): p.astype(float) for n, p in zip(ref["landmark_names"], ref["landmarks"])})
    # a small geometry layer, its eyes and a short take, for the eyes, gaze and motion stages
    assert cli.main(["fit", str(d / "scan.ply"), "--landmarks", str(d / "landmarks.json"), "-o",
                     str(d / "geometry.usda"), "--iterations", "2", "--level", "1"]) == 0
    assert cli.main(["eyes", str(d / "geometry.usda"), "-o", str(d / "eyes.usda"), "--texture-size", "64"]) == 0
    assert cli.main(["gaze", str(d / "eyes.usda"), "-o", str(d / "gaze.usdc"), "--frames", "0:20"]) == 0
    # two frames of the hat's front target (a pinhole camera), for the track stage
    import cv2

    from usdface.capture.hat import default_hat, target_image
    from usdface.io.capture import Camera, write_json

    hat = default_hat()
    img = target_image(hat.targets[0].board, 1.5)
    frame = np.full((160, 240), 128, np.uint8)
    frame[30:30 + img.shape[0], 20:20 + img.shape[1]] = img
    for i in range(2):
        cv2.imwrite(str(d / f"frame{i}.png"), frame)
    write_json(Camera((240, 160), (300.0, 300.0), (119.5, 79.5), np.zeros(5)).to_dict(), d / "camera.json")
    write_json(hat.to_dict(), d / "hat.json")
    # a few small board photographs and their calibration, for the calibrate and camera stages
    from usdface.simulators import calibration as simcal

    sim = simcal.simulate_board_photos(5, 6, camera=simcal.default_camera(5, (640, 480)), hard=False)
    for name, img in zip(sim["names"], sim["images"]):
        cv2.imwrite(str(d / name), img)
    assert cli.main(["calibrate", *[str(d / n) for n in sim["names"]], "-o", str(d / "calibrated.json")]) == 0
    # one small albedo photograph of the eyes layer, its rig, and a pose layer naming it (the pose is the
    # simulator's: a hat too small to track at this size), for the albedo stage
    (d / "asample").mkdir()
    assert cli.main(["albedo-sample", str(d / "eyes.usda"), "-o", str(d / "asample" / "truth.json"), "--photos", "1",
                     "--width", "96", "--height", "72", "--texture-size", "16", "--spp", "1", "--bracket", "2",
                     "--board-photos", "0"]) == 0
    import json

    from usdface.io.capture import read_camera_dict
    from usdface.usd import capture as usdcap
    from usdface.usd import stage as usdstage

    truth = json.loads((d / "asample" / "truth.json").read_text())
    poses = usdstage.new_stage()
    usdcap.write_head_motion(poses, [0.0], np.asarray(truth["head_to_cam"]), {}, 0.0, files=["photo_00.jpg"],
                             cam_to_world=np.eye(4), head_to_hat=np.linalg.inv(np.asarray(truth["hat_to_head"])),
                             camera=read_camera_dict(truth["camera"]))
    poses.GetRootLayer().Export(str(d / "asample" / "poses.usda"))
    return d


def _stage_args(name: str, d: pathlib.Path) -> list[str]:
    """The inputs of stage ``name`` on the command line."""
    return {"basemesh": ["--base", str(d / "base.usda")],
            "subject": [],
            "fit": [str(d / "scan.ply"), "--landmarks", str(d / "landmarks.json")],
            "material": [],
            "compose": [str(d / "base.usda")],
            "shot": [str(d / "base.usda")],
            "render": [str(d / "shot.usda")],
            "preview": [str(d / "shot.usda")],
            "eyes": [str(d / "geometry.usda")],
            "gaze": [str(d / "eyes.usda")],
            "mouth": [str(d / "eyes.usda")],
            "motion": ["--eyes", str(d / "eyes.usda"), "--gaze", str(d / "gaze.usdc")],
            "hat": [],
            "track": [str(d / "frame0.png"), str(d / "frame1.png"), "--camera", str(d / "camera.json"), "--hat",
                      str(d / "hat.json")],
            "board": [],
            "calibrate": [*[str(d / f"view{i:02d}.jpg") for i in range(6)]],
            "camera": [str(d / "calibrated.json")],
            "capture-sample": [],
            "motion-sample": [],
            "albedo-sample": [str(d / "eyes.usda")],
            "edit": [str(d / "geometry.usda"), "--asset", str(d / "geometry.usda")],
            "albedo": [str(d / "asample" / "photos" / "photo_00.jpg"), "--face", str(d / "eyes.usda"), "--camera",
                       str(d / "asample" / "camera_truth.json"), "--lights", str(d / "asample" / "lights.json"),
                       "--poses", str(d / "asample" / "poses.usda"), "--bracket",
                       *[str(d / "asample" / "bracket" / f"exposure_{k}.jpg") for k in range(2)]]}[name]


# --------------------------------------------------------------------------- option values

BAD_TEXT = st.sampled_from(["", " ", "nan", "NaN", "inf", "-inf", "+inf", "1e400", "-1e400", "1e-400", "0x10",
                            "1_000", "1,5", "abc", "None", "true", "[]", "--", "-", "\x00", "é", "π", "１２",
                            "٣", "1" * 400, "-" + "9" * 400, "9" * 400 + ".5", "x" * 5000, "🙂" * 300,
                            "1:2", "nan:1", "0:inf", "1:1e9", "1:2:0", "2:1", "1:2:-1", "::", "1e309:1e309"])
TEXT = st.one_of(BAD_TEXT, st.text(max_size=30), st.text(min_size=300, max_size=3000))


def _fmt(v) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def _number(t, meta, cheap):
    """Strings for one number of type ``t`` (int or float) with the field's bounds."""
    lo, hi = meta.get("min"), meta.get("max")
    if cheap:
        lo, hi = cheap
    valid_lo = lo if lo is not None else -1000
    valid_hi = hi if hi is not None else 1000
    if t is int:
        valid = st.integers(int(math.ceil(valid_lo)), int(math.floor(valid_hi)))
        edges = [x for x in (lo, hi) if x is not None]
        edges = [int(x) for x in edges] + [int(x) + d for x in edges for d in (-1, 1)]
        odd = st.sampled_from(["0", "-1", "1.5", "2.0", "1e3", str(2 ** 63), str(2 ** 64 + 5), "9" * 400])
    else:
        valid = st.floats(valid_lo, valid_hi, allow_nan=False, allow_infinity=False)
        edges = [x for x in (lo, hi) if x is not None]
        edges = edges + [x + d for x in edges for d in (-1e-9, 1e-9, -1, 1)]
        odd = st.sampled_from(["0", "-0", "-1", "1e300", "-1e300", "5e-324", "1e-320", "9" * 400, "1e400"])
    if cheap:  # the valid draws stay cheap; the bounds outside the cheap range are still tried invalid
        lo, hi = meta.get("min"), meta.get("max")
        edges = [x for x in edges if not (lo is not None and hi is not None and lo <= x <= hi)]
        edges += [x for x in (lo - 1 if lo is not None else None, hi + 1 if hi is not None else None) if x is not None]
    parts = [valid.map(_fmt), odd, BAD_TEXT, st.floats().map(_fmt), st.integers().map(str)]
    if edges:
        parts.insert(1, st.sampled_from(edges).map(_fmt))
    return st.one_of(*parts)


def _option(stage_name: str, f: dataclasses.Field, t):
    """Strategy for the argv words of one option (its flag and values), or an empty list (not given)."""
    meta = f.metadata
    flag = meta.get("flag") or "--" + f.name.replace("_", "-")
    cheap = CHEAP.get(stage_name, {}).get(f.name)
    if t is bool:
        return st.sampled_from([[], [flag]])
    origin = typing.get_origin(t)
    if origin is typing.Union or (origin is not None and type(None) in typing.get_args(t)):
        t = [a for a in typing.get_args(t) if a is not type(None)][0]
        origin = typing.get_origin(t)
    if origin is tuple:
        args = typing.get_args(t)
        one = _number(args[0], meta, cheap) if args[0] in (int, float) else TEXT
        good = st.lists(one, min_size=len(args), max_size=len(args))
        wrong = st.lists(one, min_size=0, max_size=len(args) + 2)  # argparse: too few -> 2; too many -> 2
        return st.one_of(good, good, wrong).map(lambda vs: [flag, *vs])
    if t in (int, float):
        return _number(t, meta, cheap).map(lambda v: [flag, v])
    choices = meta.get("choices")
    values = st.one_of(st.sampled_from([c for c in choices]), TEXT) if choices else TEXT
    return values.map(lambda v: [flag, v])


def _options(stage) -> st.SearchStrategy:
    """A list of argv words: some of the stage's options, each drawn by :func:`_option`, in any order."""
    hints = typing.get_type_hints(stage.params)
    opts = [_option(stage.name, f, hints[f.name]) for f in contract.param_fields(stage.params)
            if f.metadata.get("cli", True)]
    if not opts:
        return st.just([])
    return st.lists(st.one_of(*opts), max_size=4).map(lambda chunks: [w for c in chunks for w in c])


def _outputs(stage) -> st.SearchStrategy:
    """The ``-o`` value, relative to a fresh folder: mostly the default name, sometimes a bad one."""
    main = stage.output
    return st.one_of(st.just(main), st.just(main), st.just(main),
                     st.sampled_from([pathlib.Path(main).stem + ".txt", "missing/" + main, "sub", "",
                                      "x" * 200 + pathlib.Path(main).suffix, "é" + main]))


# --------------------------------------------------------------------------- the contract

def _files(folder: pathlib.Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and ".usdface" not in p.relative_to(folder).parts[:1]}


def _dirs(folder: pathlib.Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_dir()
                  and ".usdface" not in p.relative_to(folder).parts[:1])


def _check_contract(argv, rc, out, err, folder, before, dirs_before=None, writes=True):
    """The CLI contract for one run (module docstring); ``dirs_before``: the folders before the run, which a
    failed run must not add to (no output folder made for a run that fails); ``writes``: a success writes
    something."""
    STATS["cases"] += 1
    STATS["by_rc"][rc] = STATS["by_rc"].get(rc, 0) + 1
    where = f"argv={argv!r}\nstdout={out[-2000:]!r}\nstderr={err[-2000:]!r}"
    assert rc in (0, 1, 2), where
    assert "Traceback" not in out + err, where
    temps = [p for p in folder.rglob("*") if TEMP_MARK in p.name]
    assert not temps, f"temporary files left: {temps}\n{where}"
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if rc == 2:  # a usage error: one line like every other error, naming the command and its help
        assert len(lines) == 1 and lines[0].startswith("usdface: error:") and "--help)" in lines[0], where
    if rc == 1:
        errors = [ln for ln in lines if ln.startswith("usdface: error:")]
        assert len(errors) == 1, where
        assert len(errors[0]) < 300, where
        others = [ln for ln in lines if not ln.startswith(("usdface: error:", "usdface: warning:"))]
        assert not others, where
    if rc != 0:
        assert _files(folder) == before, f"a failed run changed the folder\n{where}"
        if dirs_before is not None:
            assert _dirs(folder) == dirs_before, f"a failed run made folders\n{where}"
    elif writes:
        assert _files(folder) != before, f"exit 0 but nothing written\n{where}"


def _run(capsys, argv):
    capsys.readouterr()
    try:
        rc = cli.main(argv)
    except SystemExit as exc:  # argparse
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


@contextlib.contextmanager
def _folder(root: pathlib.Path):
    d = pathlib.Path(tempfile.mkdtemp(dir=root))
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


def _make_test(name):
    stage = pipeline.get_stage(name)

    # capsys is read (and so emptied) around every example: a function-scoped fixture is safe here.
    @settings(max_examples=EXAMPLES[name] * SCALE,
              suppress_health_check=[*settings.default.suppress_health_check, HealthCheck.function_scoped_fixture])
    @given(options=_options(stage), output=_outputs(stage), existing=st.booleans())
    def test(inputs, capsys, options, output, existing):
        with _folder(inputs) as folder:
            if output == "sub":
                (folder / "sub").mkdir()
            elif existing and output:  # an output that is there already must survive a failed run
                (folder / output).parent.mkdir(parents=True, exist_ok=True)
                with contextlib.suppress(OSError):
                    (folder / output).write_bytes(b"old output")
            before, dirs = _files(folder), _dirs(folder)
            argv = [name, *_stage_args(name, inputs), "-o", str(folder / output) if output else "",
                    *BASE_OPTIONS.get(name, []), *options]
            rc, out, err = _run(capsys, argv)
            _check_contract(argv, rc, out, err, folder, before, dirs)

    test.__name__ = f"test_fuzz_{name}_options"
    return test


for _name in pipeline.REGISTRY:
    globals()[f"test_fuzz_{_name}_options"] = _make_test(_name)


# --------------------------------------------------------------------------- -o naming an input

#: Examples per stage of the overwrite property (stages with file inputs).
OVERWRITE_EXAMPLES = 6
_COPIES: dict[str, pathlib.Path] = {}


def _inputs_copy(inputs: pathlib.Path, name: str) -> pathlib.Path:
    """A copy of the module's inputs for one stage's overwrite property (made once per stage), so that a run
    that did overwrite an input cannot spoil the inputs of the other tests."""
    if name not in _COPIES:
        _COPIES[name] = pathlib.Path(shutil.copytree(inputs, inputs.parent / f"{inputs.name}-{name}", symlinks=True))
    return _COPIES[name]


def _spell(target: pathlib.Path, folder: pathlib.Path, how: str) -> str:
    """``-o`` naming ``target``: the path itself, through ``..``, a symbolic link or a hard link to it."""
    if how == "same":
        return str(target)
    if how == "dotdot":
        return str(target.parent / "x" / ".." / target.name) if (target.parent / "x").is_dir() else \
            str(target.parent / "." / target.name)
    link = folder / ("link-" + target.name)
    if how == "symlink":
        link.symlink_to(target)
    else:
        os.link(target, link)
    return str(link)


def _make_overwrite_test(name):
    stage = pipeline.get_stage(name)

    @settings(max_examples=OVERWRITE_EXAMPLES * SCALE,
              suppress_health_check=[*settings.default.suppress_health_check, HealthCheck.function_scoped_fixture])
    @given(pick=st.integers(0, 50), how=st.sampled_from(["same", "dotdot", "symlink", "hardlink"]),
           options=_options(stage))
    def test(inputs, capsys, pick, how, options):
        work = _inputs_copy(inputs, name)
        args = _stage_args(name, work)
        files = [a for a in args if os.path.isfile(a)]
        target = pathlib.Path(files[pick % len(files)])
        with _folder(inputs.parent) as folder:
            before = target.read_bytes()
            out = _spell(target, folder, how)
            argv = [name, *args, "-o", out, *BASE_OPTIONS.get(name, []), *options]
            rc, stdout, err = _run(capsys, argv)
            where = f"argv={argv!r}\nstdout={stdout[-2000:]!r}\nstderr={err[-2000:]!r}"
            assert rc in (1, 2), f"-o naming an input ({how}) was not refused\n{where}"
            assert target.read_bytes() == before, f"the input was overwritten\n{where}"
            assert "Traceback" not in stdout + err, where
            if rc == 1:
                assert len([ln for ln in err.splitlines() if ln.startswith("usdface: error:")]) == 1, where
            assert not [p for p in work.rglob("*") if TEMP_MARK in p.name], where

    test.__name__ = f"test_fuzz_{name}_output_naming_an_input"
    return test


for _name in pipeline.REGISTRY:
    if any(os.path.sep in a or a.endswith((".usda", ".json", ".png", ".jpg", ".ply"))
           for a in _stage_args(_name, pathlib.Path("/inputs"))):
        globals()[f"test_fuzz_{_name}_output_naming_an_input"] = _make_overwrite_test(_name)


# --------------------------------------------------------------------------- the hand-written commands
# (not registered stages: subdivide, package, check, env, build; demo is a whole build of the sample, and
# fails fast only on what argparse refuses)

HAND = {
    "subdivide": lambda d: st.tuples(_outputs_named("base2.usda", ".usda"),
                                     st.lists(st.one_of(_number(int, {"min": 0, "max": 3}, (0, 2)).map(
                                         lambda v: ["--level", v]), st.just(["--limit"]),
                                         _number(int, {"min": 1}, (1, 10 ** 7)).map(lambda v: ["--max-triangles", v])),
                                         max_size=3)).map(
        lambda t: ["subdivide", str(d / "base.usda"), "-o", t[0], *[w for c in t[1] for w in c]]),
    "package": lambda d: st.tuples(st.sampled_from(["base.usda", "shot.usda", "scan.ply", "nothere.usda"]),
                                   _outputs_named("face.usdz", ".usdz"), st.booleans()).map(
        lambda t: ["package", str(d / t[0]), "-o", t[1], *(["--arkit"] if t[2] else [])]),
    "check": lambda d: st.tuples(st.sampled_from(["base.usda", "shot.usda", "eyes.usda", "scan.ply", "nothere.usda",
                                                  "landmarks.json", ""]), st.booleans()).map(
        lambda t: ["check", str(d / t[0]) if t[0] else "", *(["-v"] if t[1] else [])]),
    "env": lambda d: st.one_of(st.just([]), st.sampled_from(["sh", "fish"]).map(lambda v: ["--shell", v]),
                               TEXT.map(lambda v: ["--shell", v])).map(lambda w: ["env", *w]),
    "build": lambda d: st.tuples(
        _outputs_named("build", ""),
        st.lists(st.one_of(
            st.tuples(st.sampled_from(["basemesh", "material", "compose", "nosuch", "", "basemesh.x"]),
                      st.sampled_from(["level", "output", "inputs", "params", "seed", "", "x" * 300]),
                      TEXT).map(lambda t: ["--set", f"{t[0]}.{t[1]}={t[2]}"]),
            TEXT.map(lambda v: ["--set", v]),
            st.sampled_from(["basemesh", "material", "compose", "nosuch", ""]).map(lambda v: ["--only", v]),
            st.just(["--force"])), max_size=3)).map(
        lambda t: ["build", str(d / "tiny.toml"), "-o", t[0], *[w for c in t[1] for w in c]]),
}
HAND_EXAMPLES = {"subdivide": 25, "package": 15, "check": 20, "env": 15, "build": 25}
#: A recipe of three cheap stages for ``build``.
TINY_RECIPE = """[recipe]
description = "three cheap stages"

[stages.basemesh]
output = "base.usda"

[stages.material]
output = "material.usda"

[stages.compose]
output = "face.usda"
inputs = { layers = ["@basemesh", "@material"] }
"""


def _outputs_named(main: str, suffix: str) -> st.SearchStrategy:
    """A relative ``-o`` (resolved in the example's folder): mostly ``main``, sometimes a bad name."""
    return st.one_of(st.just(main), st.just(main), st.sampled_from(
        ["missing/" + main, "sub", "", "x" * 300 + suffix, "é" + main, main + ".txt"]))


def _make_hand_test(command):
    @settings(max_examples=HAND_EXAMPLES[command] * SCALE,
              suppress_health_check=[*settings.default.suppress_health_check, HealthCheck.function_scoped_fixture])
    @given(data=st.data())
    def test(inputs, capsys, data):
        if not (inputs / "tiny.toml").exists():
            (inputs / "tiny.toml").write_text(TINY_RECIPE)
        argv = data.draw(HAND[command](inputs))
        with _folder(inputs.parent) as folder:
            (folder / "sub").mkdir()
            if "-o" in argv:
                i = argv.index("-o") + 1
                argv[i] = str(folder / argv[i]) if argv[i] else ""
            before, dirs = _files(folder), _dirs(folder)
            rc, out, err = _run(capsys, argv)
            if command == "build":  # a build that fails at a later stage keeps the stages it finished
                before = _files(folder) if rc != 0 else before
                dirs = _dirs(folder) if rc != 0 else dirs
            _check_contract(argv, rc, out, err, folder, before, dirs, writes=command not in ("check", "env"))
            if command in ("check", "env"):
                assert _files(folder) == before, argv

    test.__name__ = f"test_fuzz_{command}_command"
    return test


for _command in HAND:
    globals()[f"test_fuzz_{_command}_command"] = _make_hand_test(_command)


@pytest.fixture(scope="module", autouse=True)
def _report():
    """Print how many cases ran and their exit statuses (``-s`` shows it)."""
    yield
    print(f"\nfuzz: {STATS['cases']} cases, exit statuses {dict(sorted(STATS['by_rc'].items()))}")


# Found by this fuzzer in code outside usdface/render (files.py, the runner's export): reported to the
# lead; strict, so that they fail (XPASS) the day they are fixed and their marks are removed.
def test_output_name_too_long_for_the_file_system(inputs, capsys, tmp_path):
    argv = ["material", "-o", str(tmp_path / ("x" * 300 + ".usda"))]
    rc, out, err = _run(capsys, argv)
    _check_contract(argv, rc, out, err, tmp_path, {})


def test_output_name_whose_temporary_name_is_too_long(inputs, capsys, tmp_path):
    argv = ["material", "-o", str(tmp_path / ("x" * 235 + ".usda"))]
    rc, out, err = _run(capsys, argv)
    _check_contract(argv, rc, out, err, tmp_path, {})
