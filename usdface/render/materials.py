"""USD materials to Mitsuba BSDFs.

A material's surface is looked up in this order:

1. ``outputs:usdface:surface`` (render context ``usdface``) connected to the
   usdface skin shader (``info:id = usdface:LafortuneSkin``, or a
   ``sourceAsset`` shader whose sub-identifier is ``LafortuneSkin``; see
   :mod:`usdface.usd.material`) -> the ``lafortune`` plugin
   (:mod:`usdface.render.lafortune`) with its albedo and specular textures;
2. ``outputs:surface`` connected to a ``UsdPreviewSurface`` -> the closest
   built-in Mitsuba BSDF:

   - no specular lobe (metallic workflow with ``metallic = 0`` and ``ior = 1``,
     or specular workflow with ``specularColor = 0``): ``diffuse``;
   - metallic workflow, a dielectric (``metallic = 0``, no ``clearcoat``; the
     usdface skin's preview, ``ior = 1.4``): the layering of Blender/Cycles'
     Principled BSDF (what the preview becomes there), the ``cycleslayer``
     plugin (:mod:`usdface.render.layered`): a GGX reflection lobe
     (``roughplastic`` without its diffuse part, ``alpha = roughness^2``, the
     dielectric Fresnel of ``ior``) over a Lambertian ``diffuseColor`` scaled
     by ``1 - E(mu_i)``, ``E`` the lobe's directional albedo at the view
     direction (:func:`dielectric_ggx_directional_albedo`), as Cycles scales
     it; no light from below the triangle's plane (Cycles' test, which
     Mitsuba's built-in BSDFs lack). Measured against Cycles
     (tests/render/test_cycles.py), where Mitsuba's ``principled`` (Disney
     diffuse, retro-reflection) is 6 % brighter;
   - metallic workflow otherwise: ``principled`` (``base_color``,
     ``roughness``, ``metallic``, ``specular = F0(ior) / 0.08``, ``clearcoat``);
   - specular workflow: ``roughplastic`` (``diffuse_reflectance``,
     ``alpha = roughness^2``, ``int_ior = ior``, specular scaled so that its
     normal-incidence reflectance is ``specularColor``, a constant or a texture
     (the albedo layer's specular map: ``specularColor / F0(int_ior)``);
   - ``opacity < 1`` wraps the BSDF in ``mask``; ``emissiveColor`` makes the
     mesh an ``area`` emitter; ``normal`` and ``displacement`` are ignored;
   - every opaque BSDF is wrapped in ``twosided`` (DCC assets are often seen
     from the back of a face); the skin shader stays one-sided, as skin is;

3. cornea materials (material or mesh name containing ``cornea``, or a
   ``bool usdface:cornea = true`` on the material) -> ``thindielectric``
   (specular reflection, straight transmission without refraction);
4. anything else (an unknown shader id) -> grey diffuse with a warning; meshes
   without a bound material use their constant ``primvars:displayColor`` (or grey).

Textures (``UsdUVTexture``) are read with OpenImageIO from
``inputs:file``'s resolved path (relative to the layer that authored it),
decoded to linear (``sourceColorSpace`` ``sRGB``, or ``auto`` for 8-bit files),
scaled and biased, and handed to Mitsuba as ``bitmap`` textures with
``raw = true``. USD's ``st`` has its origin at the image's bottom left; the
adapter writes ``v = 1 - t`` into Mitsuba's meshes (Mitsuba's origin is the
top left). ``UsdTransform2d`` (scale, rotation, translation) becomes the
bitmap's ``to_uv``.
"""

from __future__ import annotations

import functools
import math
import os
import warnings
from dataclasses import dataclass

import numpy as np

from usdface.errors import UsdFaceError
from usdface.io.image import read_image

#: Grey of the fallback material (Hydra's fallback display colour).
FALLBACK_GREY = 0.5
#: Refractive index of the cornea (Le Grand's eye model).
CORNEA_IOR = 1.376
LAFORTUNE_ID = "usdface:LafortuneSkin"
LAFORTUNE_SUBID = "LafortuneSkin"

_WRAP = {"repeat": "repeat", "mirror": "mirror", "clamp": "clamp", "black": "clamp", "useMetadata": "repeat"}


@dataclass
class MaterialInfo:
    """The Mitsuba side of a bound material."""

    name: str
    kind: str  # "lafortune", "preview", "diffuse", "cornea", "fallback", "display"
    bsdf: dict
    emission: dict | None = None


def _shader_id(shader) -> str:
    sid = shader.GetIdAttr().Get()
    if sid:
        return str(sid)
    for st in shader.GetSourceTypes():
        sub = shader.GetPrim().GetAttribute(f"info:{st}:sourceAsset:subIdentifier").Get()
        if sub:
            return f"usdface:{sub}" if str(sub) == LAFORTUNE_SUBID else str(sub)
    return ""


class MaterialResolver:
    """Resolves the material bound to each mesh into Mitsuba dicts (cached per material)."""

    def __init__(self, time, have_lafortune: bool = True, bitmaps: dict | None = None):
        self.time = time
        self.have_lafortune = have_lafortune
        self.cache: dict[str, MaterialInfo] = {}
        #: texture bitmaps by file (its inode, size and modification time), colour space, scale, bias, channels;
        #: a dict shared by the resolvers of several frames (``MeshReader.bitmaps``) reads each file once
        self.bitmaps: dict[tuple, object] = {} if bitmaps is None else bitmaps
        self.warned: set[str] = set()

    def warn(self, message: str) -> None:
        if message not in self.warned:
            self.warned.add(message)
            warnings.warn(message, stacklevel=4)

    # -- binding --------------------------------------------------------------------------------------
    def for_prim(self, prim, subset=None) -> MaterialInfo:
        """The material of a mesh prim (or of one of its ``GeomSubset``s)."""
        from pxr import UsdShade

        target = subset.GetPrim() if subset is not None else prim
        material, _ = UsdShade.MaterialBindingAPI(target).ComputeBoundMaterial(UsdShade.Tokens.full)
        if (not material) and subset is not None:
            material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial(UsdShade.Tokens.full)
        if not material:
            return self._display(prim)
        key = str(material.GetPath())
        if "cornea" in prim.GetName().lower():
            key += "#cornea"
        if key not in self.cache:
            self.cache[key] = self._material(material, prim)
        return self.cache[key]

    def _display(self, prim) -> MaterialInfo:
        from pxr import UsdGeom

        pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
        c = np.full(3, FALLBACK_GREY)
        if pv and pv.HasValue():
            vals = np.asarray(pv.ComputeFlattened(self.time), np.float64).reshape(-1, 3)
            if len(vals):
                c = vals.mean(axis=0)
        return MaterialInfo(f"{prim.GetPath()}.displayColor", "display",
                            _twosided({"type": "diffuse", "reflectance": _rgb(c)}))

    def _material(self, material, prim) -> MaterialInfo:
        name = str(material.GetPath())
        flag = material.GetPrim().GetAttribute("usdface:cornea")
        if (flag and flag.Get()) or "cornea" in material.GetPrim().GetName().lower() \
                or "cornea" in prim.GetName().lower():
            return MaterialInfo(name, "cornea", {"type": "thindielectric", "int_ior": CORNEA_IOR, "ext_ior": 1.0})
        out = material.GetSurfaceOutput("usdface")
        if out and out.HasConnectedSource():
            shader, _, _ = out.GetConnectedSource()
            shader = _as_shader(shader)
            if _shader_id(shader) == LAFORTUNE_ID:
                return self._lafortune(name, shader)
            self.warn(f"material {name}: outputs:usdface:surface is connected to an unknown shader "
                      f"({_shader_id(shader) or 'no id'}); trying outputs:surface")
        out = material.GetSurfaceOutput()
        if out and out.HasConnectedSource():
            shader = _as_shader(out.GetConnectedSource()[0])
            sid = _shader_id(shader)
            if sid == "UsdPreviewSurface":
                return self._preview(name, shader)
            if sid == LAFORTUNE_ID:
                return self._lafortune(name, shader)
            self.warn(f"material {name}: unknown shader {sid or '(no info:id)'} at {shader.GetPath()}; "
                      f"rendering it as grey diffuse")
        else:
            self.warn(f"material {name} has no surface shader; rendering it as grey diffuse")
        return MaterialInfo(name, "fallback", _twosided({"type": "diffuse", "reflectance": _rgb([FALLBACK_GREY] * 3)}))

    # -- inputs ---------------------------------------------------------------------------------------
    def _input(self, shader, name, channels, gain: float = 1.0):
        """Constant value (float or (3,) array), a Mitsuba texture dict, or None when not authored.

        ``channels`` is 1 (float input) or 3 (colour input); a texture's values are multiplied by
        ``gain`` (after its own scale and bias; constants are returned as authored).
        """
        from pxr import UsdShade

        inp = shader.GetInput(name)
        if not inp:
            return None
        attrs = inp.GetValueProducingAttributes()
        if not attrs:
            return None
        attr = attrs[0]
        if UsdShade.Output.IsOutput(attr):
            src = UsdShade.Shader(attr.GetPrim())
            out_name = attr.GetBaseName()
            sid = _shader_id(src)
            if sid == "UsdUVTexture":
                return self._texture(src, out_name, channels, gain)
            if sid.startswith("UsdPrimvarReader"):
                fb = src.GetInput("fallback")
                v = fb.Get(self.time) if fb else None
                self.warn(f"shader {shader.GetPath()}: {name} reads a primvar through {src.GetPath()}; "
                          "only its fallback value is used")
                return None if v is None else _const(v, channels)
            self.warn(f"shader {shader.GetPath()}: {name} is connected to an unsupported {sid or 'shader'} "
                      f"({src.GetPath()}); using its default")
            return None
        v = attr.Get(self.time)
        return None if v is None else _const(v, channels)

    def _texture(self, tex, output, channels, gain: float = 1.0):
        where = str(tex.GetPath())
        fattr = tex.GetInput("file")
        value = fattr.Get(self.time) if fattr else None
        if value is None or not value.path:
            self.warn(f"texture {where} has no inputs:file; using its fallback")
            fb = tex.GetInput("fallback")
            v = np.asarray(fb.Get(self.time) if fb and fb.Get(self.time) is not None else (0, 0, 0, 1), np.float64)
            return _pick_const(v * gain, output, channels)
        path = value.resolvedPath
        from pxr import Ar

        # a file inside a .usdz (package.usdz[textures/a.exr]) is read through Ar (see local_file below)
        if not path or not (os.path.isfile(path) or (Ar.IsPackageRelativePath(path)
                                                     and Ar.GetResolver().OpenAsset(Ar.ResolvedPath(path)))):
            layer = fattr.GetAttr().GetPropertyStack(self.time)
            origin = layer[0].layer.realPath or layer[0].layer.identifier if layer else "?"
            raise UsdFaceError(f"texture file not found (inputs:file of {where}, authored in {origin})",
                               value.path)
        cs = _token(tex, "sourceColorSpace", "auto", self.time)
        scale = _get4(tex, "scale", (1, 1, 1, 1), self.time)
        bias = _get4(tex, "bias", (0, 0, 0, 0), self.time)
        wrap_s = _token(tex, "wrapS", "useMetadata", self.time)
        wrap_t = _token(tex, "wrapT", "useMetadata", self.time)
        if wrap_s != wrap_t:
            self.warn(f"texture {where}: wrapS {wrap_s} and wrapT {wrap_t} differ; Mitsuba has one wrap mode, "
                      f"using {wrap_s}")
        if "black" in (wrap_s, wrap_t):
            self.warn(f"texture {where}: wrap mode black is not supported; using clamp")
        scale, bias = scale * np.float32(gain), bias * np.float32(gain)
        try:
            st = os.stat(path)
            stamp = (st.st_ino, st.st_size, st.st_mtime_ns)
        except OSError:  # inside a package: the package's own stamp is not needed within one run
            stamp = None
        key = (path, stamp, cs, tuple(scale), tuple(bias), output, channels)
        if key not in self.bitmaps:
            from usdface.usd.package import local_file

            with local_file(path) as real:
                img = read_image(real, cs)
            c = img.shape[2]
            full = np.concatenate([img, np.ones_like(img[..., :1])], axis=2) if c in (1, 3) else img
            if c == 1:
                full = np.concatenate([np.repeat(img, 3, axis=2), np.ones_like(img)], axis=2)
            elif c == 2:
                full = np.concatenate([np.repeat(img[..., :1], 3, axis=2), img[..., 1:2]], axis=2)
            full = full[..., :4] * np.asarray(scale, np.float32) + np.asarray(bias, np.float32)
            pick = {"r": [0], "g": [1], "b": [2], "a": [3], "rgb": [0, 1, 2]}.get(output, [0, 1, 2])
            data = full[..., pick]
            if channels == 3 and data.shape[2] == 1:
                data = np.repeat(data, 3, axis=2)
            elif channels == 1 and data.shape[2] == 3:
                data = data[..., :1]
            import mitsuba as mi

            self.bitmaps[key] = mi.Bitmap(np.ascontiguousarray(data, np.float32))
        out = {"type": "bitmap", "bitmap": self.bitmaps[key], "raw": True, "filter_type": "bilinear",
               "wrap_mode": _WRAP.get(wrap_s, "repeat")}
        to_uv = self._st_transform(tex)
        if to_uv is not None:
            import mitsuba as mi

            out["to_uv"] = mi.ScalarTransform3f(to_uv)
        return out

    def _st_transform(self, tex):
        """Mitsuba ``to_uv`` for a ``UsdTransform2d`` feeding ``inputs:st`` (None when there is none)."""
        from pxr import UsdShade

        st = tex.GetInput("st")
        if not st:
            return None
        attrs = st.GetValueProducingAttributes()
        if not attrs or not UsdShade.Output.IsOutput(attrs[0]):
            return None
        src = UsdShade.Shader(attrs[0].GetPrim())
        if _shader_id(src) != "UsdTransform2d":
            if _shader_id(src).startswith("UsdPrimvarReader"):
                var = src.GetInput("varname")
                vn = var.Get(self.time) if var else None
                if vn and str(vn) != "st":
                    self.warn(f"texture {tex.GetPath()} reads primvar {vn}; the adapter uses primvars:st")
            return None
        sx, sy = _value(src, "scale", (1.0, 1.0), self.time)
        rot = math.radians(float(_value(src, "rotation", 0.0, self.time)))
        tx, ty = _value(src, "translation", (0.0, 0.0), self.time)
        c, s = math.cos(rot), math.sin(rot)
        a = np.array([[c * sx, -s * sy, tx], [s * sx, c * sy, ty], [0, 0, 1]], np.float64)
        flip = np.array([[1, 0, 0], [0, -1, 1], [0, 0, 1]], np.float64)  # (s, t) <-> (u, 1 - t)
        return flip @ a @ flip

    # -- shaders ----------------------------------------------------------------------------------------
    def _lafortune(self, name, shader) -> MaterialInfo:
        from usdface.shading.skin import SKIN_CXY, SKIN_CZ, SKIN_N, SKIN_RHO_D

        albedo = self._input(shader, "albedo", 3)
        specular = self._input(shader, "specular", 1)
        lobes = {}
        for key, default in (("lobeCxy", SKIN_CXY), ("lobeCz", SKIN_CZ), ("lobeN", SKIN_N)):
            inp = shader.GetInput(key)
            v = inp.Get(self.time) if inp else None
            lobes[key] = np.asarray(v, np.float64).reshape(-1, 3) if v is not None and len(v) else np.asarray(default)
        k = {len(v) for v in lobes.values()}
        if len(k) != 1:
            raise UsdFaceError(f"shader {shader.GetPath()}: lobeCxy, lobeCz and lobeN have different lengths "
                               f"({', '.join(str(len(v)) for v in lobes.values())})")
        albedo_tex = _tex(albedo if albedo is not None else SKIN_RHO_D, 3)
        if not self.have_lafortune:
            self.warn(f"material {name}: the lafortune BSDF is not available; rendering skin as roughplastic")
            return MaterialInfo(name, "lafortune-fallback", {"type": "roughplastic", "diffuse_reflectance": albedo_tex,
                                                              "alpha": 0.3, "int_ior": 1.4})
        bsdf = {"type": "lafortune", "albedo": albedo_tex, "lobes": int(k.pop())}
        if specular is not None:
            bsdf["specular"] = _tex(specular, 1)
        for i in range(bsdf["lobes"]):
            bsdf[f"cxy_{i}"] = [float(x) for x in lobes["lobeCxy"][i]]
            bsdf[f"cz_{i}"] = [float(x) for x in lobes["lobeCz"][i]]
            bsdf[f"n_{i}"] = [float(x) for x in lobes["lobeN"][i]]
        return MaterialInfo(name, "lafortune", bsdf)

    def _preview(self, name, shader) -> MaterialInfo:
        get = lambda n, c, d: (lambda v: d if v is None else v)(self._input(shader, n, c))  # noqa: E731
        diffuse = get("diffuseColor", 3, np.array([0.18, 0.18, 0.18]))
        roughness = get("roughness", 1, 0.5)
        metallic = get("metallic", 1, 0.0)
        ior = get("ior", 1, 1.5)
        opacity = get("opacity", 1, 1.0)
        emissive = get("emissiveColor", 3, np.zeros(3))
        clearcoat = get("clearcoat", 1, 0.0)
        use_spec = get("useSpecularWorkflow", 1, 0)
        for ignored in ("normal", "displacement", "occlusion"):
            inp = shader.GetInput(ignored)
            if inp and inp.HasConnectedSource():
                self.warn(f"shader {shader.GetPath()}: inputs:{ignored} is ignored by the renderer")
        ior_v = _scalar(ior, 1.5, f"{shader.GetPath()}.ior", self)
        if _is_const(use_spec) and float(np.mean(use_spec)) >= 0.5:
            spec = get("specularColor", 3, np.zeros(3))
            if _is_const(spec) and np.allclose(spec, 0):
                bsdf = {"type": "diffuse", "reflectance": _tex(diffuse, 3)}
                kind = "diffuse"
            else:
                int_ior = ior_v if ior_v > 1 else 1.5
                f0 = ((int_ior - 1) / (int_ior + 1)) ** 2
                # roughplastic's specular_reflectance scales the Fresnel term of its int_ior (F0 = f0):
                # specularColor / f0 makes the normal-incidence reflectance specularColor, textured too
                # (the albedo layer's specular map, scaled to skin's 0.028).
                spec_scale = _tex(spec / f0, 3) if _is_const(spec) else self._input(shader, "specularColor", 3,
                                                                                        gain=1.0 / f0)
                r = _scalar(roughness, 0.5, f"{shader.GetPath()}.roughness", self)
                bsdf = {"type": "roughplastic", "diffuse_reflectance": _tex(diffuse, 3),
                        "specular_reflectance": spec_scale, "alpha": max(r * r, 1e-3),
                        "int_ior": int_ior, "nonlinear": False}
                kind = "preview"
        else:
            if _is_const(metallic) and float(metallic) == 0 and abs(ior_v - 1.0) < 1e-6 and _is_const(clearcoat) \
                    and float(clearcoat) == 0:
                bsdf = {"type": "diffuse", "reflectance": _tex(diffuse, 3)}
                kind = "diffuse"
            elif _is_const(metallic) and float(metallic) == 0 and _is_const(clearcoat) and float(clearcoat) == 0 \
                    and ior_v > 1.0:
                # A dielectric: Blender/Cycles' Principled BSDF layering (see the module docstring); an ior
                # below 1 (no outside-in Fresnel of a dense medium) stays with the principled BSDF below.
                r = _scalar(roughness, 0.5, f"{shader.GetPath()}.roughness", self)
                alpha = max(r * r, 1e-3)
                bsdf = {"type": "cycleslayer", "eta": ior_v, "alpha": alpha,
                        "diffuse": _twosided({"type": "diffuse", "reflectance": _tex(diffuse, 3)}),
                        "specular": _twosided({"type": "roughplastic", "diffuse_reflectance": _rgb([0.0] * 3),
                                               "specular_reflectance": 1.0, "alpha": alpha, "int_ior": ior_v,
                                               "distribution": "ggx", "nonlinear": False})}
                kind = "preview"
            else:
                f0 = ((ior_v - 1) / (ior_v + 1)) ** 2
                bsdf = {"type": "principled", "base_color": _tex(diffuse, 3), "roughness": _tex(roughness, 1),
                        "metallic": _tex(metallic, 1), "specular": float(np.clip(f0 / 0.08, 0, 1)),
                        "clearcoat": _tex(clearcoat, 1)}
                kind = "preview"
        if bsdf["type"] != "cycleslayer":  # its parts are two-sided already
            bsdf = _twosided(bsdf)
        if not (_is_const(opacity) and float(opacity) >= 1.0):
            bsdf = {"type": "mask", "opacity": _tex(opacity, 1), "bsdf": bsdf}
        emission = None
        if not (_is_const(emissive) and np.allclose(emissive, 0)):
            emission = {"type": "area", "radiance": _tex(emissive, 3)}
        return MaterialInfo(name, kind, bsdf, emission)


def _fresnel_dielectric(cos_i, eta):
    """Unpolarised Fresnel reflectance of a dielectric of relative index ``eta`` > 1 (arrays of cosines)."""
    g = np.sqrt(np.maximum(eta * eta - 1 + cos_i * cos_i, 0.0))
    a = (g - cos_i) / (g + cos_i)
    b = (cos_i * (g + cos_i) - 1) / (cos_i * (g - cos_i) + 1)
    return 0.5 * a * a * (1 + b * b)


@functools.lru_cache(maxsize=64)
def dielectric_ggx_albedo(eta: float, alpha: float, n: int = 64) -> float:
    """Cosine-weighted hemispherical average ``2 int E(mu_o) mu_o dmu_o`` of the directional albedo
    ``E(mu_o) = int F(wi.h) D(h) G(wi, wo) / (4 mu_o) dwi`` of a single-scattering GGX reflection lobe
    (Trowbridge-Reitz D of roughness ``alpha``, Smith G) with the dielectric Fresnel of ``eta``.

    Integrated over the half vector, distributed as ``D(h) cos(theta_h)`` (``cos^2 theta_h =
    (1 - u) / (1 + (alpha^2 - 1) u)``, u uniform), where the integrand ``F G (wo.h) / (mu_o cos theta_h)``
    is smooth: Gauss-Legendre in (mu_o, u, phi), ``n`` nodes each; 0 for ``eta <= 1``. Measured: 0.0511
    for skin's preview (eta 1.4, alpha 0.45^2; 128 nodes agree to 1e-6); 0.0768 as alpha -> 0 (the
    mirror's cosine-averaged Fresnel).
    """
    if eta <= 1.0:
        return 0.0
    x, w = np.polynomial.legendre.leggauss(n)
    t, wt = 0.5 * (x + 1), 0.5 * w                  # nodes on [0, 1]
    return float(np.sum(2 * dielectric_ggx_directional_albedo(t, eta, alpha, n) * t * wt))


def dielectric_ggx_directional_albedo(mu, eta: float, alpha: float, n: int = 64) -> np.ndarray:
    """The directional albedo ``E(mu_o)`` (see :func:`dielectric_ggx_albedo`) at the cosines ``mu`` (M,) in
    (0, 1]: shape (M,); Gauss-Legendre in (u, phi), ``n`` nodes each."""
    mu = np.clip(np.asarray(mu, np.float64).ravel(), 1e-4, 1.0)
    if eta <= 1.0:
        return np.zeros_like(mu)
    x, w = np.polynomial.legendre.leggauss(n)
    t, wt = 0.5 * (x + 1), 0.5 * w                  # nodes on [0, 1]
    mo, u, ph = np.meshgrid(mu, t, 2 * np.pi * t, indexing="ij")  # (M, n, n): mu_o, u, phi
    a2 = alpha * alpha
    ch = np.sqrt((1 - u) / (1 + (a2 - 1) * u))
    sh = np.sqrt(1 - ch * ch)
    so = np.sqrt(1 - mo * mo)
    oh = so * sh * np.cos(ph) + mo * ch              # wo . h
    mi_ = 2 * oh * ch - mo                           # wi = 2 (wo.h) h - wo, its cosine
    lam = lambda c: (np.sqrt(1 + a2 * (1 - c * c) / (c * c)) - 1) / 2  # noqa: E731  (Smith's Lambda)
    ok = (mi_ > 1e-9) & (oh > 0)
    mi_ = np.where(ok, mi_, 1.0)
    g = 1 / (1 + lam(mi_) + lam(mo))
    f = np.where(ok, _fresnel_dielectric(np.maximum(oh, 0), eta) * g * oh / (mo * ch), 0.0)
    return np.einsum("oup,u,p->o", f, wt, wt)        # E(mu_o): the phi nodes' weights sum to 1 (2 pi / 2 pi)


def _as_shader(connectable):
    from pxr import UsdShade

    return UsdShade.Shader(connectable.GetPrim())


def _value(shader, name, default, time):
    inp = shader.GetInput(name)
    v = inp.Get(time) if inp else None
    return default if v is None else v


def _token(shader, name, default, time):
    return str(_value(shader, name, default, time) or default)


def _get4(tex, name, default, time):
    inp = tex.GetInput(name)
    v = inp.Get(time) if inp else None
    return np.asarray(default if v is None else v, np.float32)


def _const(v, channels):
    a = np.asarray(v, np.float64).ravel()
    if channels == 1:
        return float(a[0]) if a.size else 0.0
    return np.broadcast_to(a[:3] if a.size >= 3 else a[:1], (3,)).astype(np.float64)


def _pick_const(v, output, channels):
    idx = {"r": 0, "g": 1, "b": 2, "a": 3}.get(output)
    if idx is not None:
        return _const(v[idx:idx + 1], channels)
    return _const(v[:3], channels)


def _is_const(v) -> bool:
    return not isinstance(v, dict)


def _scalar(v, default, where, resolver):
    if _is_const(v):
        return float(np.mean(v))
    resolver.warn(f"{where} is textured but Mitsuba needs a constant here; using {default}")
    return float(default)


def _rgb(c):
    return {"type": "rgb", "value": [float(x) for x in np.broadcast_to(np.asarray(c, np.float64), (3,))]}


def _tex(v, channels):
    if isinstance(v, dict):
        return v
    if channels == 1:
        return float(np.mean(v))
    return _rgb(v)


def _twosided(bsdf):
    return {"type": "twosided", "bsdf": bsdf}
