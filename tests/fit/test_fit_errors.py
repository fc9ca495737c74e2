"""Bad input to ``usdface fit``: one-line errors, exit status 1, no layer written."""

import json

import numpy as np
import pytest

from usdface.io.landmarks import write_landmarks
from usdface.io.ply import write_ply
from usdface.simulators.makehuman import FACE_REFERENCE_PATH


@pytest.fixture(scope="module")
def reference():
    d = np.load(FACE_REFERENCE_PATH)
    return (d["points"].astype(float), d["faces"].astype(np.int64),
            {str(n): p.astype(float) for n, p in zip(d["landmark_names"], d["landmarks"])})


def _inputs(tmp_path, reference, scan_points=None, landmarks=None, faces=True):
    pts, tris, lms = reference
    scan = tmp_path / "scan.ply"
    p = pts if scan_points is None else scan_points
    write_ply(scan, p, tris if faces and scan_points is None else None, comments=("units mm",))
    lm = tmp_path / "landmarks.json"
    write_landmarks(lm, lms if landmarks is None else landmarks)
    return scan, lm


def _fails(cli, tmp_path, scan, lm, *needles):
    out = tmp_path / "geometry.usda"
    r = cli("fit", scan, "--landmarks", lm, "-o", out)
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    assert not out.exists()
    assert not list(tmp_path.glob(".geometry*")) and not list(tmp_path.glob("*.png"))
    return lines[0]


def test_empty_scan(tmp_path, reference, cli):
    scan, lm = _inputs(tmp_path, reference)
    scan.write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                    "property float z\nend_header\n")
    _fails(cli, tmp_path, scan, lm, "scan.ply")


def test_all_nan_scan(tmp_path, reference, cli):
    pts = np.full((100, 3), np.nan)
    scan, lm = _inputs(tmp_path, reference, scan_points=pts)
    _fails(cli, tmp_path, scan, lm, "scan.ply")


def test_landmarks_in_wrong_units(tmp_path, reference, cli):
    lms = {k: v / 1000.0 for k, v in reference[2].items()}  # metres, labelled millimetres
    scan, lm = _inputs(tmp_path, reference, landmarks=lms)
    _fails(cli, tmp_path, scan, lm, "scan.ply", "units")


def test_unknown_landmark_name(tmp_path, reference, cli):
    lms = dict(reference[2])
    lms["nose_tip"] = lms.pop("pronasale")
    scan, lm = _inputs(tmp_path, reference, landmarks=lms)
    line = _fails(cli, tmp_path, scan, lm, "landmarks.json", "nose_tip")
    assert "pronasale" in line or "known" in line


def test_too_few_landmarks(tmp_path, reference, cli):
    lms = {k: reference[2][k] for k in ("pronasale", "nasion", "menton", "cheilion_r", "cheilion_l")}
    scan, lm = _inputs(tmp_path, reference, landmarks=lms)
    _fails(cli, tmp_path, scan, lm, "landmarks.json", "6")


def test_scan_not_overlapping_landmarks(tmp_path, reference, cli):
    pts = reference[0] + np.array([400.0, 0, 0])
    scan, lm = _inputs(tmp_path, reference, scan_points=pts)
    _fails(cli, tmp_path, scan, lm, "scan.ply", "overlap")


def test_missing_files(tmp_path, reference, cli):
    scan, lm = _inputs(tmp_path, reference)
    _fails(cli, tmp_path, tmp_path / "nope.ply", lm, "nope.ply")
    _fails(cli, tmp_path, scan, tmp_path / "nope.json", "nope.json")


def test_existing_output_survives_failure(tmp_path, reference, cli):
    scan, lm = _inputs(tmp_path, reference)
    out = tmp_path / "geometry.usda"
    out.write_text("#usda 1.0\n")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"units": "mm", "points": {"pronasale": [0, 0]}}))
    r = cli("fit", scan, "--landmarks", bad, "-o", out)
    assert r.returncode == 1
    assert out.read_text() == "#usda 1.0\n"
