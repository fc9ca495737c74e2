"""Builds shared by the whole test session: made once, by whichever xdist worker asks first (a file lock
makes the others wait for it), and then read, never written, by every test that needs them.

A shared build lives in a folder of pytest's temporary root for this run (shared by all workers, removed
with the run's other temporary folders); a marker file written last says the build is complete, so a
build that failed half-way is made again from scratch by the next test that asks. The hermetic guard
(tests/hermetic.py) refuses writes into a shared folder except while it is being built: a test that must
change something copies it first.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import pathlib
import shutil
import subprocess
import sys
from typing import Callable

#: Set by tests/conftest.py at the session's start: pytest's temporary root of this run (all workers').
ROOT: pathlib.Path | None = None
#: The hermetic guard (tests/hermetic.py), told which shared folders are read-only.
GUARD = None
REPO = pathlib.Path(__file__).resolve().parent.parent
DONE = ".complete.json"


def folder_of(name: str) -> pathlib.Path:
    if ROOT is None:
        raise RuntimeError("tests/shared.py: ROOT is set by tests/conftest.py at the session's start")
    return ROOT / "shared" / name


@contextlib.contextmanager
def _locked(path: pathlib.Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        fcntl.flock(f, fcntl.LOCK_EX)  # blocks while another worker builds the same thing
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def shared(name: str, build: Callable[[pathlib.Path], dict]) -> dict:
    """The result of ``build(folder)`` (a JSON-able dict, e.g. product paths as strings), built once per
    session into ``folder_of(name)``; every later call, from any worker, returns the recorded dict. A build
    that raised is recorded too: later calls raise its error again instead of building it once more."""
    folder = folder_of(name)
    done, failed = folder / DONE, folder.parent / f"{name}.failed.txt"
    real = os.path.realpath(folder)
    with _locked(folder.parent / f"{name}.lock"):
        if failed.is_file():
            raise RuntimeError(f"the shared build {name!r} failed earlier in this run:\n{failed.read_text()}")
        if not done.is_file():
            if folder.exists():
                shutil.rmtree(folder)  # a build killed half-way: start again
            folder.mkdir(parents=True)
            if GUARD is not None:
                GUARD.building.add(real)
            try:
                result = build(folder)
            except BaseException as exc:
                failed.write_text(f"{type(exc).__name__}: {exc}"[-20000:])
                raise
            finally:
                if GUARD is not None:
                    GUARD.building.discard(real)
            tmp = folder / (DONE + ".tmp")
            tmp.write_text(json.dumps(result))
            os.replace(tmp, done)  # the marker appears whole, last
        if GUARD is not None:
            GUARD.read_only.add(real)
        return json.loads(done.read_text())


def key(**params) -> str:
    """A short folder name for a build's parameters."""
    text = json.dumps(params, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


# --------------------------------------------------------------------------- the builds

def rest_face(seed: int, *, level: int = 3, noise_mm: float = 0.2, eyes_seed: int = 3, texture_size: int = 512,
              **subject_kw) -> dict[str, pathlib.Path]:
    """A simulated subject (``make_subject``), its fit at ``level`` and the eyes stage's stitched rest face,
    through the runner as the CLI runs them; returns the paths (``subject`` folder, ``scan``, ``landmarks``,
    ``truth``, ``geometry``, ``eyes``), each taken from what the stage returned."""
    from conftest import run_stage

    from usdface.simulators import subject

    def build(d: pathlib.Path) -> dict:
        paths = subject.make_subject(d / "subject", seed=seed, noise_mm=noise_mm, **subject_kw)
        fit = run_stage("fit", {"scan": paths["scan"], "landmarks": paths["landmarks"]}, d / "geometry.usda",
                        level=level)
        eyes = run_stage("eyes", {"geometry": fit.path}, d / "eyes.usda", seed=eyes_seed, texture_size=texture_size)
        return {**{k: str(v) for k, v in paths.items()}, "subject": str(d / "subject"), "geometry": str(fit.path),
                "eyes": str(eyes.path)}

    name = f"rest-{seed}-{key(level=level, noise=noise_mm, eyes=eyes_seed, tex=texture_size, **subject_kw)}"
    return {k: pathlib.Path(v) for k, v in shared(name, build).items()}


#: The README's demo (``usdface demo``) at its defaults but the samples per pixel of its picture.
DEMO_SPP = 4


def demo() -> dict[str, pathlib.Path]:
    """The README's demo, built once per session by ``usdface demo -o DIR --spp 4`` in a fresh process (as a
    user runs it); returns ``folder`` and each recipe step's main product, read back from the build's own
    state (``pipeline.build`` over the finished build skips every stage and reports their paths)."""

    def build(d: pathlib.Path) -> dict:
        out = d / "demo"
        r = subprocess.run([sys.executable, "-m", "usdface.cli", "demo", "-o", str(out), "--spp", str(DEMO_SPP)],
                           capture_output=True, text=True, timeout=1500, cwd=REPO)
        if r.returncode != 0:
            raise RuntimeError(f"usdface demo failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
        return {"folder": str(out), "stdout": r.stdout, **{k: str(v) for k, v in demo_products(out).items()}}

    got = shared("demo", build)
    return {k: (v if k == "stdout" else pathlib.Path(v)) for k, v in got.items()}


def demo_products(out: pathlib.Path) -> dict[str, pathlib.Path]:
    """Each step of the demo's recipe and its main product, from the build's state: the runner's skip keys
    find every stage current (nothing runs) and return the paths it recorded."""
    from usdface import pipeline
    from usdface.cli import demo_sets

    result = pipeline.build(pipeline.find_recipe("sample"), out, demo_sets(spp=DEMO_SPP), log=lambda m: None)
    if result.ran:
        raise RuntimeError(f"the demo's build was not current: {result.ran} ran again")
    # and the companions, as ``step.product`` (``mocap.truth``: the take's truth.npz)
    return {k: r.path for k, r in result.results.items()} | {
        f"{k}.{name}": p for k, r in result.results.items() for name, p in r.products.items() if name != "main"}


#: The sample recipe at small settings, so that a whole build takes one and a half to three minutes on 2
#: cores (the reference of tests/test_build.py, tests/test_build_resume.py and tests/test_wheel.py).
SMALL_SETS = ["render.spp=2", "render.resolution=[48, 48]", "preview.size=[48, 48]", "fit.level=2",
              "gaze.frames=0:30", "capture.frame_count=8", "capture.board_photos=8", "mocap.frame_count=30",
              "mocap.truth_stride=30", "photos.photos=3", "photos.width=960", "photos.height=720",
              "photos.texture_size=64", "photos.board_photos=8", "photos.bracket=3", "albedo.size=64"]


def build_env() -> dict[str, str]:
    """The environment of a build's process: this one's (its TMPDIR below the run's temporary root, as
    tests/hermetic.py set it), with SOURCE_DATE_EPOCH fixing the EXR's DateTime."""
    return {**os.environ, "SOURCE_DATE_EPOCH": "0"}


def build_args(recipe, out, *extra, command=None) -> list[str]:
    """``usdface build RECIPE -o OUT --set ...`` with :data:`SMALL_SETS` and ``extra``; ``command`` is how
    usdface is run (default ``python -m usdface.cli`` of this environment)."""
    args = [*(command or [sys.executable, "-m", "usdface.cli"]), "build", str(recipe), "-o", str(out)]
    for s in [*SMALL_SETS, *extra]:
        args += ["--set", s]
    return args


def run_build(out, *extra, check: bool = True, timeout: float = 600) -> subprocess.CompletedProcess:
    """The repository's pipelines/sample.toml at :data:`SMALL_SETS` (and ``extra``) into ``out``, in a fresh
    process; with ``check`` a non-zero exit fails the test with the build's stderr."""
    r = subprocess.run(build_args(REPO / "pipelines" / "sample.toml", out, *extra), capture_output=True,
                       text=True, env=build_env(), timeout=timeout)
    if check:
        assert r.returncode == 0, r.stderr
    return r


def small_build() -> pathlib.Path:
    """The sample recipe at :data:`SMALL_SETS`, built once per session by the installed wheel
    (:func:`installed_wheel`: the shipped recipe by name, from a folder outside the repository, without
    PYTHONPATH), as a user who installed usdface runs it; returns its folder. One build serves both as the wheel's
    own (tests/test_wheel.py) and as the reference of tests/test_build.py and tests/test_build_resume.py, whose
    rebuilds and kill-and-resume runs are the source tree's (``python -m usdface.cli``, the repository's
    pipelines/sample.toml by path): a resumed build equal to the reference byte for byte is also the source
    tree equal to the wheel, stage by stage."""

    def build(d: pathlib.Path) -> dict:
        try:
            usdface = [str(installed_wheel() / "usdface")]
        except Exception as exc:  # pip's error, its timeout, a missing setuptools: recorded, raised again later
            # no wheel (tests/test_wheel.py fails, saying why): the source tree builds the reference instead, so
            # that the build tests still test the build
            r = run_build(d / "build", check=False, timeout=1200)
            by = f"the source tree (the wheel failed: {exc})"
        else:
            env = {k: v for k, v in build_env().items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
            r = subprocess.run(build_args("sample", "build", command=usdface), cwd=d, env=env,
                               capture_output=True, text=True, timeout=1200)
            by = "wheel"
        if r.returncode != 0:
            raise RuntimeError(f"the small sample build failed ({r.returncode}):\n{r.stderr[-3000:]}")
        return {"folder": str(d / "build"), "stdout": r.stdout, "by": by}

    return pathlib.Path(shared("small-build", build)["folder"])


def small_build_record() -> dict:
    """What the shared small build (:func:`small_build`) printed (``stdout``) and who built it (``by``: ``wheel``, or
    the source tree when the wheel could not be built)."""
    small_build()
    return json.loads((folder_of("small-build") / DONE).read_text())


# --------------------------------------------------------------------------- the wheel

def _has_setuptools_77() -> bool:
    try:
        import setuptools
    except ImportError:
        return False
    return int(setuptools.__version__.split(".")[0]) >= 77


def build_wheel(folder: pathlib.Path) -> pathlib.Path:
    """Build usdface's wheel from this checkout into ``folder``; returns the ``.whl``.

    The sources are copied first (setuptools builds in the source folder, and a stale ``build/`` there would
    put deleted modules into the wheel). Without build isolation when this environment has setuptools >= 77
    (offline); otherwise pip's isolated build, which fetches setuptools from the package index (or pip's cache).
    """
    src = folder / "src"
    shutil.copytree(REPO / "usdface", src / "usdface", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, src / name)
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(folder), str(src)]
    if _has_setuptools_77():
        cmd.insert(4, "--no-build-isolation")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=folder)
    if proc.returncode != 0:
        raise RuntimeError(f"pip wheel failed:\n{proc.stdout[-3000:]}{proc.stderr[-3000:]}")
    wheels = sorted(folder.glob("usdface-*.whl"))
    if len(wheels) != 1:
        raise RuntimeError(f"pip wheel wrote {wheels}, not one wheel")
    return wheels[0]


def fresh_venv(folder: pathlib.Path, wheel: pathlib.Path) -> pathlib.Path:
    """A new virtual environment in ``folder`` with ``wheel`` installed and this environment's site-packages (the
    dependencies, without their usdface) appended to its path; returns its bin folder."""
    import site
    import sysconfig

    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(folder)], check=True, timeout=120)
    py = folder / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    # A plain path line: the folder is appended to sys.path, but its own .pth files (the editable usdface's
    # finder among them) are not run, and the venv's own site-packages comes first.
    deps = [p for p in {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()}
            if os.path.isdir(p)]
    pathlib.Path(purelib, "test-environment.pth").write_text("\n".join(sorted(deps)) + "\n")
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--quiet", "--no-deps",
                           "--ignore-installed", "--no-compile", str(wheel)], capture_output=True, text=True,
                          timeout=300)
    if proc.returncode != 0:
        raise RuntimeError(f"pip install of the wheel failed:\n{proc.stdout[-3000:]}{proc.stderr[-3000:]}")
    return folder / "bin"


def installed_wheel() -> pathlib.Path:
    """The bin folder of a fresh virtual environment with usdface's wheel, built from this checkout, installed
    (once per session: tests/test_wheel.py checks it, :func:`small_build` builds with it)."""

    def build(d: pathlib.Path) -> dict:
        return {"bin": str(fresh_venv(d / "venv", build_wheel(d)))}

    return pathlib.Path(shared("wheel", build)["bin"])


def products(folder: pathlib.Path, skip=()) -> dict[str, bytes]:
    """Every file a build wrote (relative name -> bytes), its .usdface state aside, and the names in ``skip``."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and ".usdface" not in p.relative_to(folder).parts and p.name not in skip}
