"""The few colour-science formulas usdface needs, in numpy: the sRGB transfer function's inverse, the sRGB
primaries' matrix, blackbody chromaticities (Kang et al. 2002), and the ColorChecker patches' reflectances.

``import colour`` costs about 2.3 s (it imports its plotting package, and matplotlib with it) in every command
that touched one of these; the formulas are a few lines each. tests/io/test_colour.py checks every one against
colour-science (0.4.7), which stays the reference: the patch table (``resources/colour/colourcheckers.json``)
is colour-science's spectral data integrated by :func:`tabulate_patches` (``python -m usdface.io.colour``
writes it again).
"""

from __future__ import annotations

import functools
import json
import pathlib

import numpy as np

from usdface.errors import UsdFaceError

#: IEC 61966-2-1's sRGB matrices, as the standard rounds them to four decimals (and colour-science uses them):
#: linear sRGB to CIE XYZ, and its published inverse (not the exact inverse: the two differ by about 1e-4).
SRGB_TO_XYZ = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
XYZ_TO_SRGB = np.array([[3.2406, -1.5372, -0.4986], [-0.9689, 1.8758, 0.0415], [0.0557, -0.2040, 1.0570]])
PATCHES_PATH = pathlib.Path(__file__).resolve().parent.parent / "resources" / "colour" / "colourcheckers.json"


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """The inverse sRGB transfer function (IEC 61966-2-1) of values in [0, 1] (clipped): ``x / 12.92`` up to
    12.92 x 0.0031308 (the encoding's own break point), ``((x + 0.055) / 1.055) ^ 2.4`` above; computed in
    float64 and returned as float32, as colour-science's ``cctf_decoding`` (bit for bit)."""
    x = np.clip(np.asarray(encoded, np.float64), 0.0, 1.0)
    return np.where(x <= 12.92 * 0.0031308, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _xyz_of_xy(xy: np.ndarray) -> np.ndarray:
    """CIE XYZ (..., 3) of unit luminance (Y = 1) of chromaticities xy (..., 2)."""
    xy = np.asarray(xy, np.float64)
    return np.stack([xy[..., 0] / xy[..., 1], np.ones(xy.shape[:-1]),
                     (1.0 - xy[..., 0] - xy[..., 1]) / xy[..., 1]], axis=-1)


def xyz_to_linear_srgb(xyz: np.ndarray) -> np.ndarray:
    """CIE XYZ (..., 3) to linear sRGB (..., 3) (:data:`XYZ_TO_SRGB`), no chromatic adaptation (D65 in, D65 out)."""
    return np.asarray(xyz, np.float64) @ XYZ_TO_SRGB.T


def blackbody_xy(kelvin) -> np.ndarray:
    """CIE 1931 xy of a blackbody at ``kelvin`` (Kang et al. 2002's cubic fits, valid 1667-25000 K): (..., 2)."""
    T = np.asarray(kelvin, np.float64)
    x = np.where(T <= 4000.0, -0.2661239e9 / T ** 3 - 0.2343589e6 / T ** 2 + 0.8776956e3 / T + 0.179910,
                 -3.0258469e9 / T ** 3 + 2.1070379e6 / T ** 2 + 0.2226347e3 / T + 0.240390)
    y = np.select([T <= 2222.0, T <= 4000.0],
                  [-1.1063814 * x ** 3 - 1.34811020 * x ** 2 + 2.18555832 * x - 0.20219683,
                   -0.9549476 * x ** 3 - 1.37418593 * x ** 2 + 2.09137015 * x - 0.16748867],
                  3.0817580 * x ** 3 - 5.87338670 * x ** 2 + 3.75112997 * x - 0.37001483)
    return np.stack([x, y], axis=-1)


def blackbody_rgb(kelvin: float) -> np.ndarray:
    """Linear sRGB (3,) of a blackbody at ``kelvin`` (clamped to 1667-25000 K), unit luminance (Y = 1),
    negative components clipped to 0."""
    xyz = _xyz_of_xy(blackbody_xy(float(np.clip(kelvin, 1667.0, 25000.0))))
    return np.clip(xyz_to_linear_srgb(xyz), 0.0, None)


@functools.lru_cache(maxsize=1)
def _patches() -> dict:
    with open(PATCHES_PATH, encoding="utf-8") as f:
        return json.load(f)["charts"]


def charts() -> list[str]:
    """The ColorChecker charts of :func:`patch_reflectance` (colour-science's ``SDS_COLOURCHECKERS``)."""
    return sorted(_patches())


def patch_reflectance(name: str, chart: str = "ColorChecker N Ohta", path=None, where: str = "") -> np.ndarray:
    """A ColorChecker patch's linear sRGB reflectance under D65 (3,): colour-science's spectral data
    integrated with the CIE 1931 2-degree observer, tabulated (:func:`tabulate_patches`)."""
    table = _patches()
    key = _lookup(table, chart)
    if key is None:
        raise UsdFaceError(f"{where}unknown chart {chart!r} (colour-science has {', '.join(sorted(table))})", path)
    patch = _lookup(table[key], name)
    if patch is None:
        raise UsdFaceError(f"{where}chart {chart!r} has no patch {name!r} (it has {', '.join(sorted(table[key]))})",
                           path)
    return np.asarray(table[key][patch], np.float64)


def _canonical(name: str) -> str:
    return "".join(c for c in str(name).lower() if c.isalnum())


def _lookup(table: dict, name: str):
    """The key of ``table`` that ``name`` names: exactly, ignoring case, or ignoring case, spaces and
    punctuation (as colour-science's ``CanonicalMapping`` looks names up); None when none does."""
    if name in table:
        return name
    for fold in (str.lower, _canonical):
        hits = [k for k in table if fold(k) == fold(str(name))]
        if len(hits) == 1:
            return hits[0]
    return None


def tabulate_patches() -> dict:
    """Every patch of colour-science's ``SDS_COLOURCHECKERS``: its spectral reflectance integrated under D65
    with the CIE 1931 2-degree observer (``sd_to_XYZ``), to linear sRGB without chromatic adaptation.
    Returns ``{chart: {patch: [r, g, b]}}``. Imports colour-science (seconds)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # colour warns without matplotlib, and on spectral shape alignment
        import colour

        cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
        d65 = colour.SDS_ILLUMINANTS["D65"]
        srgb = colour.RGB_COLOURSPACES["sRGB"]
        out = {}
        for chart, sds in colour.SDS_COLOURCHECKERS.items():
            out[chart] = {}
            for name, sd in sds.items():
                xyz = colour.sd_to_XYZ(sd, cmfs, d65) / 100.0
                rgb = colour.XYZ_to_RGB(xyz, srgb, srgb.whitepoint, chromatic_adaptation_transform=None,
                                        apply_cctf_encoding=False)
                out[chart][name] = [float(v) for v in rgb]
    return out


def write_patch_table(path=PATCHES_PATH) -> pathlib.Path:
    """Write :func:`tabulate_patches` as the shipped table."""
    import colour

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"usdface": "colourcheckers", "source": f"colour-science {colour.__version__}: SDS_COLOURCHECKERS, "
            "sd_to_XYZ under D65 with the CIE 1931 2 Degree Standard Observer, XYZ_to_RGB sRGB (linear, no "
            "chromatic adaptation)", "charts": tabulate_patches()}
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return path


if __name__ == "__main__":
    print(write_patch_table())
