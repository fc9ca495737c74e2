"""Property-based fuzzing of the USD commands (``check``, ``subdivide``) with Hypothesis.

Valid small layers (a Loop grid patch with FaceMeshAPI and UVs, still or animated, text ``.usda``
and crate ``.usdc``) are mutated: bytes flipped, truncated, inserted, deleted; in text layers also
attribute types swapped, array entries replaced by negative, huge, NaN or infinite numbers, lines
dropped or repeated, and sublayers that are missing, cyclic or the layer itself. Each case runs
``usdface check`` and ``usdface subdivide`` in this process (``usdface.cli.main``), and asserts the
command-line contract: exit status 0 or 1; on 1, exactly one line on standard error (file
descriptor 2, so USD's own printing counts), ``usdface: error: PATH: ...`` naming the file, under
400 characters, and no output file; on 0, only ``usdface: warning:`` lines on standard error. Any
other exception escaping ``main`` fails the test.

Profiles (``tests/conftest.py``): ``ci`` by default (seeded, the whole file in well under a
minute) and ``nightly`` (``HYPOTHESIS_PROFILE=nightly``, random seeds, many more cases).
"""

from __future__ import annotations

import itertools
import re

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pxr import Sdf, Vt

import hostile
from usdface import cli
from usdface.usd import stage as S

#: Cases per test: half the profile's max_examples (ci: 600 -> 300; nightly: 5000 -> 2500).
EXAMPLES = max(settings().max_examples // 2, 10)
#: capfd is reused across a test's cases (each case reads and clears it first).
FUZZ = settings(max_examples=EXAMPLES,
                suppress_health_check=list(settings().suppress_health_check) + [HealthCheck.function_scoped_fixture])

_NAMES = itertools.count()


def _base_layers():
    """The valid layers the mutations start from: {name: bytes}."""
    import tempfile
    import pathlib

    out = {}
    with tempfile.TemporaryDirectory() as d:
        for animated in (False, True):
            st_, p, f = hostile.valid_stage(n=3, animated=animated, only_samples=animated)
            mesh = st_.GetPrimAtPath(S.CONTROL)
            from pxr import UsdGeom

            UsdGeom.Mesh(mesh).CreateCreaseIndicesAttr(Vt.IntArray([0, 1, 2]))
            UsdGeom.Mesh(mesh).CreateCreaseLengthsAttr(Vt.IntArray([3]))
            UsdGeom.Mesh(mesh).CreateCreaseSharpnessesAttr(Vt.FloatArray([10.0]))
            for ext in (".usda", ".usdc"):
                name = f"{'take' if animated else 'still'}{ext}"
                out[name] = S.save_atomic(st_, pathlib.Path(d) / name).read_bytes()
    return out


BASES = _base_layers()

_TYPES = ["int[]", "int", "float", "float[]", "double3[]", "point3f[]", "string", "token", "token[]", "bool",
          "texCoord2f[]", "int2[]", "matrix4d", "asset", "half[]", "uchar[]", "int64[]", "color3f[]"]
_NUMBERS = ["-1", "-3", "0", "2", "4", "9", "255", "65536", "2147483647", "2147483648", "-2147483649",
            "4294967296", "1e30", "nan", "inf", "-inf", "1e400", "3.5", "-0"]
_SUBLAYERS = ["@./nothere.usda@", "@./SELF@", "@./SELF@, @./SELF@", "@@", "@/dev/null@", "@./@", "@../../x.usdc@"]


@st.composite
def byte_mutations(draw, data: bytes) -> bytes:
    """``data`` with one to four flips, truncations, insertions, deletions or duplications."""
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["flip", "flip", "truncate", "insert", "delete", "dup", "zero"]))
        n = len(data)
        if not n:
            break
        i = draw(st.integers(0, n - 1))
        if kind == "flip":
            data = data[:i] + bytes([draw(st.integers(0, 255))]) + data[i + 1:]
        elif kind == "truncate":
            data = data[:i]
        elif kind == "insert":
            data = data[:i] + draw(st.binary(min_size=1, max_size=16)) + data[i:]
        elif kind == "delete":
            data = data[:i] + data[i + draw(st.integers(1, 16)):]
        elif kind == "dup":
            data = data[:i] + data[i:i + draw(st.integers(1, 32))] * 2 + data[i + 32:]
        else:  # a run of zero or 0xff bytes (counts and offsets become 0 or huge)
            k = draw(st.integers(1, 8))
            data = data[:i] + bytes([draw(st.sampled_from([0, 255]))]) * k + data[i + k:]
        event(f"bytes: {kind}")
    return data


@st.composite
def text_mutations(draw, text: str) -> str:
    """A text layer with one to four structural edits: types swapped, numbers replaced, lines dropped or
    repeated, sublayers added."""
    for _ in range(draw(st.integers(1, 4))):
        lines = text.splitlines()
        kind = draw(st.sampled_from(["type", "number", "number", "drop", "repeat", "sublayer", "interp"]))
        event(f"text: {kind}")
        if kind == "type":
            typed = [i for i, line in enumerate(lines) if re.match(r"\s*(uniform\s+)?[\w\[\]]+\s+[\w:]+\s*=", line)]
            if typed:
                i = draw(st.sampled_from(typed))
                lines[i] = re.sub(r"^(\s*(?:uniform\s+)?)[\w\[\]]+", lambda m: m.group(1) + draw(st.sampled_from(_TYPES)),
                                  lines[i], count=1)
        elif kind == "number":
            spans = [(i, m.span()) for i, line in enumerate(lines) for m in re.finditer(r"-?\d+(\.\d+)?(e-?\d+)?", line)]
            if spans:
                i, (a, b) = draw(st.sampled_from(spans))
                lines[i] = lines[i][:a] + draw(st.sampled_from(_NUMBERS)) + lines[i][b:]
        elif kind == "drop" and len(lines) > 1:
            del lines[draw(st.integers(0, len(lines) - 1))]
        elif kind == "repeat" and lines:
            i = draw(st.integers(0, len(lines) - 1))
            lines.insert(i, lines[i])
        elif kind == "sublayer" and lines:
            lines.insert(2, f"    subLayers = [{draw(st.sampled_from(_SUBLAYERS))}]")
        elif kind == "interp":
            text = text.replace('interpolation = "faceVarying"',
                                f'interpolation = "{draw(st.sampled_from(["vertex", "uniform", "constant", "bogus"]))}"')
            continue
        text = "\n".join(lines) + "\n"
    return text


def _write(folder, name: str, data: bytes):
    path = folder / f"{next(_NAMES):05d}_{name}"
    data = data.replace(b"./SELF", f"./{path.name}".encode())
    path.write_bytes(data)
    return path


def run_main(argv, capfd):
    """``usdface.cli.main(argv)`` in this process: (status, stdout, stderr lines)."""
    capfd.readouterr()
    try:
        status = cli.main([str(a) for a in argv])
    except SystemExit as exc:  # argparse
        status = exc.code
    out, err = capfd.readouterr()
    return status, out, [line for line in err.splitlines() if line.strip()]


def assert_contract(status, err, path, output=None):
    """The command-line contract for a run on ``path`` (see the module docstring)."""
    assert status in (0, 1), (status, err)
    assert not any("Traceback" in line for line in err), err
    if status == 1:
        assert len(err) == 1, err
        assert err[0].startswith("usdface: error: "), err
        assert path.name in err[0], err
        assert len(err[0]) < 400, err[0]
        assert output is None or not output.exists(), err
        event("failed: " + re.sub(r"[\d/._~-]+", "#", err[0].split(": ", 3)[-1])[:50])
    else:
        assert all(line.startswith("usdface: warning: ") for line in err), err
        event("succeeded")


def check_and_subdivide(folder, path, capfd, level=1, limit=False):
    status, out, err = run_main(["check", path], capfd)
    if status == 1 and not err:  # check read the file and reports its problems
        summary = re.fullmatch(rf"{re.escape(str(path))}: (\d+) errors, \d+ warnings", out.splitlines()[-1])
        assert summary and int(summary.group(1)) >= 1, out
        event("check: problems reported")
    else:
        assert_contract(status, err, path)
        if status == 0:
            assert "0 errors" in out.splitlines()[-1], out
    output = folder / f"{path.stem}.out.usda"
    args = ["subdivide", path, "-o", output, "--level", level] + (["--limit"] if limit else [])
    status, out, err = run_main(args, capfd)
    assert_contract(status, err, path, output)
    if status == 0:
        assert output.exists() and f"wrote {output}" in out
        output.unlink()


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz_usd")


@FUZZ
@given(data=st.data())
def test_fuzz_crate_bytes(folder, capfd, data):
    name = data.draw(st.sampled_from(sorted(n for n in BASES if n.endswith(".usdc"))))
    path = _write(folder, name, data.draw(byte_mutations(BASES[name])))
    check_and_subdivide(folder, path, capfd)


@FUZZ
@given(data=st.data())
def test_fuzz_text_bytes(folder, capfd, data):
    name = data.draw(st.sampled_from(sorted(n for n in BASES if n.endswith(".usda"))))
    path = _write(folder, name, data.draw(byte_mutations(BASES[name])))
    check_and_subdivide(folder, path, capfd)


@FUZZ
@given(data=st.data())
def test_fuzz_text_structure(folder, capfd, data):
    name = data.draw(st.sampled_from(sorted(n for n in BASES if n.endswith(".usda"))))
    text = data.draw(text_mutations(BASES[name].decode()))
    path = _write(folder, name, text.encode())
    level = data.draw(st.sampled_from([0, 1, 2]))
    check_and_subdivide(folder, path, capfd, level=level, limit=level == 0 or data.draw(st.booleans()))


@FUZZ
@given(data=st.data())
def test_fuzz_crate_from_text_structure(folder, capfd, data):
    """Structural edits saved as crate files (what a writer with a bug would produce); the text must
    parse for the crate to be written, so only parsable mutations reach the commands."""
    name = data.draw(st.sampled_from(sorted(n for n in BASES if n.endswith(".usda"))))
    text = data.draw(text_mutations(BASES[name].decode()))
    layer = Sdf.Layer.CreateAnonymous(".usda")
    try:
        ok = layer.ImportFromString(text.replace("./SELF", "./nothere"))
    except Exception:  # noqa: BLE001  (USD refuses the text: nothing to save)
        ok = False
    if not ok:
        event("text did not parse")
        return
    path = folder / f"{next(_NAMES):05d}_{name[:-5]}.usdc"
    assert layer.Export(str(path))
    check_and_subdivide(folder, path, capfd, level=data.draw(st.sampled_from([1, 2])))


def test_bases_are_valid(folder, capfd):
    """The starting layers pass both commands (otherwise the fuzzing would test nothing)."""
    for name, data in BASES.items():
        path = _write(folder, name, data)
        status, out, err = run_main(["check", path], capfd)
        assert status == 0 and err == [], (out, err)
        status, out, err = run_main(["subdivide", path, "-o", folder / "b.usda", "--level", "1"], capfd)
        assert status == 0 and err == [], (out, err)
