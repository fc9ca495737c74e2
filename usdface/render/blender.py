"""The Cycles settings of usdface's comparisons against Blender (``tests/render/test_cycles.py``,
``docs/pictures.py``), as bpy script text to append to a script that has imported a stage.

Direct light only (``max_bounces = 0``, as usdface's ``direct`` integrator), no denoising and no adaptive
sampling (the noise estimate needs plain Monte Carlo), the ``Standard`` view with no look, exposure or
gamma (linear pixels), a 32-bit EXR. The text expects ``bpy``, ``sc`` (the scene), ``spp``, ``w``, ``h``,
``seed`` and ``out`` (the EXR's path) to be defined where it runs.
"""

from __future__ import annotations

import textwrap

CYCLES_RENDER = """\
sc.render.engine = 'CYCLES'
sc.cycles.device = 'CPU'
sc.cycles.samples = spp
sc.cycles.use_denoising = False
sc.cycles.use_adaptive_sampling = False
sc.cycles.max_bounces = 0
sc.cycles.seed = seed
sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = w, h, 100
sc.view_settings.view_transform = 'Standard'
sc.view_settings.look = 'None'
sc.view_settings.exposure = 0.0
sc.view_settings.gamma = 1.0
sc.render.image_settings.file_format = 'OPEN_EXR'
sc.render.image_settings.color_depth = '32'
sc.render.filepath = out
bpy.ops.render.render(write_still=True)
"""


def cycles_render(indent: str = "") -> str:
    """:data:`CYCLES_RENDER` indented by ``indent`` (inside a loop over renders)."""
    return textwrap.indent(CYCLES_RENDER, indent)
