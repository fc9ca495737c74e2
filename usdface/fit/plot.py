"""The fit's convergence plot (``geometry.convergence.png``): the energy terms and the weights per iteration."""

from __future__ import annotations

import pathlib

import numpy as np


#: The plot's series: history key, legend label, colour (RGB), dashed, on the right-hand axis.
_PLOT_SERIES = (("E_d", "E_d (mm^2)", (31, 119, 180), False, False), ("E_s", "E_s (mm^2)", (255, 127, 14), False, False),
                ("E_c", "E_c (mm^2)", (44, 160, 44), False, False), ("E", "E total", (214, 39, 40), False, False),
                ("lam", "lambda (right)", (0, 0, 0), True, True), ("mu", "mu (right)", (110, 110, 110), True, True))


def _log_range(values):
    lo, hi = np.floor(np.log10(min(values))), np.ceil(np.log10(max(values)))
    return (lo, hi) if hi > lo else (lo - 1, hi + 1)


def _dashed(draw, xy, fill, dash=6.0):
    """A polyline drawn in dashes of ``dash`` pixels (a loop over its few segments)."""
    for (x0, y0), (x1, y1) in zip(xy[:-1], xy[1:]):
        length = float(np.hypot(x1 - x0, y1 - y0))
        for a in np.arange(0.0, length, 2 * dash):
            b = min(a + dash, length)
            draw.line([(x0 + (x1 - x0) * a / length, y0 + (y1 - y0) * a / length),
                       (x0 + (x1 - x0) * b / length, y0 + (y1 - y0) * b / length)], fill=fill, width=1)


def write_convergence_plot(history, path):
    """The energy terms (left, log scale) and the weights lambda and mu (right, log scale) per iteration,
    as a 660 x 396 PNG at ``path`` (the runner's temporary file).

    Drawn with Pillow's ImageDraw and its built-in font (tens of milliseconds; matplotlib's import and
    first figure cost 1-2 s of a fit command). The same fit gives the same bytes.
    """
    from PIL import Image, ImageDraw, ImageFont

    width, height, left, right, top, bottom = 660, 396, 70, 590, 34, 340
    img = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default(size=11)
    it = np.array([h["iteration"] + 1 for h in history], np.float64)
    x_lo, x_hi = 1.0, max(float(it.max()), 2.0)
    sx = lambda x: left + (x - x_lo) / (x_hi - x_lo) * (right - left)  # noqa: E731
    ranges = {}
    for side, keys in ((False, ("E_d", "E_s", "E_c", "E")), (True, ("lam", "mu"))):
        ranges[side] = _log_range([max(h[k], 1e-12) for h in history for k in keys])
    sy = lambda v, side: bottom - (np.log10(max(v, 1e-12)) - ranges[side][0]) / (ranges[side][1] - ranges[side][0]) * (bottom - top)  # noqa: E731,E501
    draw.rectangle([left, top, right, bottom], outline=(0, 0, 0))
    for side, x_text, anchor in ((False, left - 6, "rm"), (True, right + 6, "lm")):
        lo, hi = ranges[side]
        for e in np.arange(lo, hi + 1):
            y = sy(10.0 ** e, side)
            if not side:
                draw.line([(left, y), (right, y)], fill=(225, 225, 225))
            draw.line([(left - 4, y), (left, y)] if not side else [(right, y), (right + 4, y)], fill=(0, 0, 0))
            draw.text((x_text, y), f"1e{int(e)}", fill=(0, 0, 0), font=font, anchor=anchor)
    for x in range(1, int(x_hi) + 1, max(1, int(x_hi) // 10)):
        draw.line([(sx(x), bottom), (sx(x), bottom + 4)], fill=(0, 0, 0))
        draw.text((sx(x), bottom + 6), str(x), fill=(0, 0, 0), font=font, anchor="mt")
    draw.text(((left + right) / 2, bottom + 24), "iteration", fill=(0, 0, 0), font=font, anchor="mt")
    draw.text(((left + right) / 2, 12), "usdface fit: energy terms", fill=(0, 0, 0), font=font, anchor="mt")
    for n, (key, label, colour, dashed, side) in enumerate(_PLOT_SERIES):
        xy = [(sx(x), sy(h[key], side)) for x, h in zip(it, history)]
        if dashed:
            _dashed(draw, xy, colour)
        elif len(xy) > 1:
            draw.line(xy, fill=colour, width=2)
        ly = top + 10 + 14 * n  # the legend, top right inside the axes
        if dashed:
            _dashed(draw, [(right - 130, ly), (right - 106, ly)], colour, dash=4.0)
        else:
            draw.line([(right - 130, ly), (right - 106, ly)], fill=colour, width=2)
        draw.text((right - 100, ly), label, fill=(0, 0, 0), font=font, anchor="lm")
    img.save(path, format="PNG", optimize=False)
    return pathlib.Path(path)
