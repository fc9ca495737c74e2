"""io.image: photographs read as measured data, and the sRGB encode of the PNG writer."""

import numpy as np
import pytest

from usdface.errors import UsdFaceError


def test_read_photo_rgb_kinds(tmp_path):
    """8-bit stays codes, 16-bit rounds to codes, float stays linear; grey becomes RGB; NaN is refused."""
    from usdface.io import image as ioimage
    import OpenImageIO as oiio

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    ioimage.write_png(rgb, tmp_path / "a.png")
    np.testing.assert_array_equal(ioimage.read_photo_rgb(tmp_path / "a.png"), rgb)
    grey16 = (rng.integers(0, 256, (6, 8)) * 257).astype(np.uint16)
    out = oiio.ImageOutput.create(str(tmp_path / "g.tif"))
    out.open(str(tmp_path / "g.tif"), oiio.ImageSpec(8, 6, 1, oiio.UINT16))
    out.write_image(grey16[..., None])
    out.close()
    g = ioimage.read_photo_rgb(tmp_path / "g.tif")
    assert g.dtype == np.uint8 and g.shape == (6, 8, 3)
    np.testing.assert_array_equal(g[..., 1], grey16 // 257)
    lin = rng.random((6, 8, 3)).astype(np.float32) * 4
    ioimage.write_exr(lin, tmp_path / "l.exr")
    np.testing.assert_array_equal(ioimage.read_photo_rgb(tmp_path / "l.exr"), lin)
    lin[2, 3, 1] = np.nan
    ioimage.write_exr(lin, tmp_path / "n.exr")
    with pytest.raises(UsdFaceError, match="NaN"):
        ioimage.read_photo_rgb(tmp_path / "n.exr")


def test_srgb_encode_matches_colour_science():
    """The numpy sRGB encode is colour-science's to float precision, and PNG writing no longer imports colour."""
    import subprocess
    import sys

    import colour

    from usdface.io.image import srgb_encode, to_srgb8

    x = np.concatenate([np.linspace(0, 1, 100001), [0.0031308, 0.0031309, -0.5, 2.0]])
    np.testing.assert_allclose(srgb_encode(x), colour.cctf_encoding(np.clip(x, 0, 1), function="sRGB"), atol=2e-6)
    codes = to_srgb8(np.repeat(x[:, None], 3, axis=1)[None])[0, :, 0].astype(int)
    ref = np.round(colour.cctf_encoding(np.clip(x, 0, 1), function="sRGB") * 255).astype(int)
    assert np.abs(codes - ref).max() <= 1 and np.mean(codes != ref) < 1e-3
    code = ("import os, sys, tempfile, numpy as np; from usdface.io.image import write_png; "
            "write_png(np.full((4, 4, 3), 0.5, np.float32), os.path.join(tempfile.mkdtemp(), 'a.png')); "
            "print('colour' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
