"""Measured skin reflectance: the three-lobe RGB Lafortune fit.

The fit is the one shipped with pbrt-v1's ``skin`` material. Its source does not
state where it comes from; it is thought to be the Cornell skin measurements of
Marschner et al. (1999), the measurements the paper's skin BRDF is built on.
Values are copied from shared/STACK.md ("Skin parameters"); ``Cx = Cy = Cxy``
(the fit is isotropic).

Measured energy balance (``tests/shading/test_lafortune.py`` re-measures it):
the fit conserves energy. Its directional albedo (diffuse plus lobes, the
white-furnace value) rises monotonically from (0.460, 0.324, 0.354) (R, G, B)
at normal incidence to (0.706, 0.574, 0.580) at grazing incidence, so it never
exceeds 1. Lobe 1 (``Cz < 0``) is zero at normal incidence and carries most of the
grazing rise (0.25 in R at grazing), lobe 2 is a broad backward lobe (about
0.03), lobe 3 the sharp forward (off-specular) highlight (at most 0.03).
:func:`usdface.shading.lafortune.energy_clamped` leaves it unchanged.
"""

from __future__ import annotations

import numpy as np

from usdface.shading.lafortune import LafortuneParams

#: Diffuse reflectance rho_d (R, G, B).
SKIN_RHO_D = np.array([0.428425, 0.301341, 0.331054])

#: Lobe coefficients, shape (3 lobes, 3 channels).
SKIN_CXY = np.array([[-1.131747, -1.016939, -0.966018],
                     [-0.546570, -0.643533, -0.638934],
                     [-0.998888, -1.020153, -1.027479]])
SKIN_CZ = np.array([[-1.209182, -1.462488, -1.222419],
                    [0.380123, 0.410559, 0.437367],
                    [0.857998, 0.703913, 0.573625]])
SKIN_N = np.array([[6.421658, 3.699932, 3.524889],
                   [3.685044, 4.266495, 4.539742],
                   [64.208486, 63.919687, 43.809866]])

#: The measured skin BRDF as fitted (not energy clamped).
SKIN = LafortuneParams(rho_d=SKIN_RHO_D, cx=SKIN_CXY, cy=SKIN_CXY, cz=SKIN_CZ, n=SKIN_N)


def skin() -> LafortuneParams:
    """The measured three-lobe RGB skin fit (:data:`SKIN`)."""
    return SKIN
