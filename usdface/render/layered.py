"""``cycleslayer``: a diffuse base under a glossy lobe, as Blender/Cycles' Principled BSDF layers them, as a
Mitsuba 3 BSDF plugin. Scene-dict parameters::

    {"type": "cycleslayer",
     "diffuse": {...},    # the base (e.g. twosided diffuse, reflectance (1 - E) diffuseColor)
     "specular": {...}}   # the lobe (e.g. twosided roughplastic without its diffuse part)

Further parameters: ``eta`` and ``alpha`` of the lobe (floats). The value is
``v ((1 - E(mu_i)) f_diffuse + f_specular)`` (each a nested BSDF's value times cosine), ``E(mu_i)`` the
lobe's directional albedo at the viewer's cosine (single-scattering GGX with the dielectric Fresnel of
``eta``, :func:`usdface.render.materials.dielectric_ggx_directional_albedo`, tabulated): Cycles'
Principled BSDF dims the layer under its dielectric lobe by the lobe's albedo at the view direction.
Sampling picks either nested BSDF with probability 1/2 and weighs by the mixture's pdf
``v (p_diffuse + p_specular) / 2``.

``v`` keeps light on the viewer's side of the *geometric* surface, as Cycles does: with ``n_g`` the
triangle's normal, ``w_i`` (viewer) and ``w_o`` (light) in world space,
``v = [(n_g . w_i)(n_g . w_o) > 0] and [(n_g . w_i) cos_theta_s(w_i) > 0]`` (the second: the shading
normal on the viewer's side too). That is the validity test of Cycles' microfacet closure
(``bsdf_microfacet_eval`` in ``intern/cycles/kernel/closure/bsdf_microfacet.h``, written without
orientation: Cycles turns both normals to the viewer first); for the diffuse layer Cycles gets the same
result by other means (measured on the demo face under the rim light: its shadow-terminator geometry offset,
``shadow_terminator_geometry_offset`` 0.1 by default, darkens the eyelid creases; with the offset at 0 they
light up, the jaw border stays black).

Why: with smooth shading normals a point whose shading normal sees a light that its triangle's plane hides
(``n_g . w_o < 0 < n_s . w_o``: near terminators, in creases, and along a mesh's open border, where nothing
shadows the light) is lit by Mitsuba's built-in BSDFs, which test the shading frame only. On the demo face
under the rim light (behind the head, which the face mesh does not close) that made a row of bright dots
along the jaw's border and light in the eyelid creases where Cycles is black.
"""

from __future__ import annotations

import numpy as np

from usdface.errors import UsdFaceError
from usdface.render.materials import dielectric_ggx_directional_albedo
from usdface.render.mitsuba_setup import mitsuba

mi = mitsuba()
import drjit as dr  # noqa: E402  (after mitsuba(), which points Dr.Jit at a working LLVM)

#: The variant this module's class was made for (``mi.BSDF`` differs between variants).
VARIANT = mi.variant()
if VARIANT is None:
    raise UsdFaceError("no Mitsuba variant is set: call usdface.render.select_variant() (or mi.set_variant) "
                       "before importing usdface.render.layered")


#: Entries of the ``1 - E(mu)`` table.
TABLE = 65


class CyclesLayer(mi.BSDF):
    """``diffuse + v specular`` (see the module docstring)."""

    def __init__(self, props):
        super().__init__(props)
        self.diffuse = props["diffuse"]
        self.specular = props["specular"]
        # 1 - E(mu) on a uniform grid of mu in [0, 1] (the lobe's directional albedo; 0 without "eta")
        eta, alpha = float(props.get("eta", 1.0)), float(props.get("alpha", 0.1))
        self.one_minus_e = mi.Float(1.0 - dielectric_ggx_directional_albedo(np.linspace(0, 1, TABLE), eta, alpha))
        self.m_components = [*[self.diffuse.flags(i) for i in range(self.diffuse.component_count())],
                             *[self.specular.flags(i) for i in range(self.specular.component_count())]]
        self.m_flags = self.diffuse.flags() | self.specular.flags()

    def _valid(self, si, wo):
        """Cycles' microfacet test (module docstring), per lane."""
        a = dr.dot(si.n, si.to_world(si.wi))
        return (a * dr.dot(si.n, si.to_world(wo)) > 0) & (a * mi.Frame3f.cos_theta(si.wi) > 0)

    def _base_weight(self, si):
        """``1 - E(|cos theta_i|)``, linear in the table."""
        x = dr.clip(dr.abs(mi.Frame3f.cos_theta(si.wi)), 0.0, 1.0) * (TABLE - 1)
        i = mi.UInt32(dr.minimum(dr.floor(x), TABLE - 2))
        f = x - mi.Float(i)
        return dr.lerp(dr.gather(mi.Float, self.one_minus_e, i), dr.gather(mi.Float, self.one_minus_e, i + 1), f)

    def eval_pdf(self, ctx, si, wo, active=True):
        valid = self._valid(si, wo)
        fd, pd = self.diffuse.eval_pdf(ctx, si, wo, active & valid)
        fs, ps = self.specular.eval_pdf(ctx, si, wo, active & valid)
        return dr.select(valid, fd * self._base_weight(si) + fs, 0.0), dr.select(valid, 0.5 * (pd + ps), 0.0)

    def eval(self, ctx, si, wo, active=True):
        return self.eval_pdf(ctx, si, wo, active)[0]

    def pdf(self, ctx, si, wo, active=True):
        return self.eval_pdf(ctx, si, wo, active)[1]

    def sample(self, ctx, si, sample1, sample2, active=True):
        pick = sample1 < 0.5
        s1 = dr.select(pick, 2.0 * sample1, 2.0 * sample1 - 1.0)
        bd, _ = self.diffuse.sample(ctx, si, s1, sample2, active & pick)
        bsp, _ = self.specular.sample(ctx, si, s1, sample2, active & ~pick)
        bs = mi.BSDFSample3f()
        bs.wo = dr.select(pick, bd.wo, bsp.wo)
        bs.eta = 1.0
        bs.sampled_type = dr.select(pick, bd.sampled_type, bsp.sampled_type)
        bs.sampled_component = dr.select(pick, bd.sampled_component,
                                         bsp.sampled_component + self.diffuse.component_count())
        ok = active & dr.select(pick, bd.pdf > 0, bsp.pdf > 0)
        value, pdf = self.eval_pdf(ctx, si, bs.wo, ok)
        ok &= pdf > 0
        bs.pdf = dr.select(ok, pdf, 0.0)
        return bs, dr.select(ok, value / dr.select(ok, pdf, 1.0), 0.0)

    def eval_diffuse_reflectance(self, si, active=True):
        return self.diffuse.eval_diffuse_reflectance(si, active) * self._base_weight(si)

    def traverse(self, callback):
        callback.put("diffuse", self.diffuse, mi.ParamFlags.Differentiable)
        callback.put("specular", self.specular, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys):
        pass

    def to_string(self):
        return f"CyclesLayer[diffuse={self.diffuse}, specular={self.specular}]"


mi.register_bsdf("cycleslayer", lambda props: CyclesLayer(props))
