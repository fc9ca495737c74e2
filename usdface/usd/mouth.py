"""The mouth layer: ``/Face/Mouth`` (upper arch, jaw, oral cavity) and its materials ``/Face/Looks/Mouth*``.

- ``/Face/Mouth`` (``Scope``)

  - ``Upper`` (``Xform``, rigid with the head): ``Teeth``, ``Gums``;
  - ``Jaw`` (``Xform``): ``xformOpOrder = [xformOp:translate:pivot, xformOp:translate:slide, xformOp:orient:jaw,
    !invert!xformOp:translate:pivot]``, p' = c + slide + R (p - c): the jaw turns by ``orient:jaw`` about the
    temporomandibular axis (through ``translate:pivot`` c, the two condyles in ``usdface:jaw:condyles``) and
    glides by ``translate:slide`` (head frame; along ``usdface:jaw:glide``); identity at rest, time-sampled by
    the motion stage. It carries ``Teeth``,
    ``Gums`` and ``Tongue``, whose points are in the head's frame (the ops cancel at rest);
  - ``Cavity`` (``Mesh``): the oral cavity's wall, seen from inside (its normals face the cavity); its first
    ``usdface:mouth:rimCount`` points are the skin's mouth boundary (``primvars:fromSkin`` names each one's skin
    vertex, -1 elsewhere), so nothing shows through the seam; ``primvars:rimOf`` names each vertex's meridian
    (the rim vertex whose lip it lies behind) and ``primvars:jawShare`` how much of the jaw's motion it takes (1
    on the floor, 0 on the palate); ``primvars:displayColor`` its albedo darkened
    with depth, which the viewers' preview surface reads.

- ``/Face/Looks/MouthEnamel``, ``MouthGums``, ``MouthTongue``, ``MouthCavity``: the skin material's network
  (:func:`usdface.usd.material.write_skin_material`): the Lafortune shader for the renderer, with one Phong-like
  lobe per tissue (:func:`usdface.shading.lafortune.phong_lobe`), and a ``UsdPreviewSurface`` for viewers.

Every mesh has default purpose (the same in the render and the proxy view), vertex normals and a cylindrical
``primvars:st`` about the mouth's up axis (for DCC tools; no texture reads it).
"""

from __future__ import annotations

import numpy as np

MOUTH = "/Face/Mouth"
JAW = "/Face/Mouth/Jaw"
UPPER = "/Face/Mouth/Upper"
CAVITY = "/Face/Mouth/Cavity"
#: The op the motion stage time-samples (the jaw's rotation about its hinge) and the slide after it.
JAW_OP = "xformOp:orient:jaw"
SLIDE_OP = "xformOp:translate:slide"
CONDYLES = "usdface:jaw:condyles"
GLIDE = "usdface:jaw:glide"
FRAME = "usdface:mouth:frame"
RIM_COUNT = "usdface:mouth:rimCount"
SCALE = "usdface:mouth:scale"

#: Per tissue: diffuse albedo (linear RGB), the lobe's normal-incidence reflectance and roughness, the
#: preview's refractive index. The albedos are approximate CIELAB colours of dental colourimetry converted to
#: linear sRGB: enamel about L* 75, b* 18 (a Vita A2 shade), attached gingiva about L* 52, a* 28, the tongue's
#: dorsum and the buccal mucosa darker and redder (Paravina & Powers, "Esthetic Color Training in Dentistry",
#: 2004). The specular lobes are a wet surface's: water's normal-incidence reflectance 0.02 over mucosa
#: (saliva, n = 1.33), 0.04 over enamel (n = 1.63 under its film), sharp (roughness 0.1-0.15), the tongue's
#: papillae rougher (0.3).
TISSUES = {
    "Enamel": {"albedo": (0.53, 0.47, 0.33), "rho_s": 0.04, "alpha": 0.10, "ior": 1.5},
    "Gums": {"albedo": (0.36, 0.14, 0.12), "rho_s": 0.02, "alpha": 0.12, "ior": 1.33},
    "Tongue": {"albedo": (0.32, 0.13, 0.12), "rho_s": 0.02, "alpha": 0.30, "ior": 1.33},
    "Cavity": {"albedo": (0.30, 0.10, 0.10), "rho_s": 0.02, "alpha": 0.15, "ior": 1.33},
}


def _materials(stage, definition, enamel=None):
    from pxr import Sdf, UsdShade

    from usdface.shading.lafortune import phong_lobe
    from usdface.usd import material as usdmaterial

    out = {}
    for name, t in TISSUES.items():
        albedo = enamel if name == "Enamel" and enamel is not None else t["albedo"]
        out[name] = usdmaterial.write_skin_material(
            stage, f"/Face/Looks/Mouth{name}", lobes=phong_lobe(t["rho_s"], t["alpha"]), albedo=albedo,
            definition=definition, preview_ior=t["ior"], preview_roughness=t["alpha"] ** 0.5)
    # the cavity's preview reads its vertex colours (the albedo darkened with depth): viewers have no light
    # transport to darken it
    mp = out["Cavity"].GetPath()
    reader = UsdShade.Shader.Define(stage, mp.AppendChild("ShadeReader"))
    reader.CreateIdAttr("UsdPrimvarReader_float3")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("displayColor")
    reader.CreateInput("fallback", Sdf.ValueTypeNames.Float3).Set(tuple(map(float, TISSUES["Cavity"]["albedo"])))
    preview = UsdShade.Shader(stage.GetPrimAtPath(mp.AppendChild("Preview")))
    preview.GetInput("diffuseColor").ConnectToSource(reader.CreateOutput("result", Sdf.ValueTypeNames.Float3))
    return out


def _uv(points, frame):
    """(N, 2) per-vertex ``st`` for DCC tools (no texture reads them): a cylindrical projection about the mouth
    frame's up axis, u the angle round it from behind, v the height over 60 mm."""
    local = (np.asarray(points, np.float64) - frame.origin) @ frame.axes
    u = 0.5 + np.arctan2(local[:, 0], local[:, 2]) / (2 * np.pi)
    v = 0.5 + local[:, 1] / 60.0
    return np.c_[u, v]


def _mesh(stage, path, points, faces, material, frame, primvars=None):
    from usdface.geometry.query import vertex_normals
    from usdface.usd import material as usdmaterial
    from usdface.usd import mesh as usdmesh

    mesh = usdmesh.write_render_mesh(stage, path, points, faces, uv=_uv(points, frame),
                                     normals=vertex_normals(points, faces), primvars=primvars)
    usdmaterial.bind_material(mesh, material)
    return mesh


def write_mouth_layer(mouth: dict, rim_vertices, *, definition: str, enamel=None):
    """The mouth layer (a new ``Usd.Stage``): ``mouth`` the meshes of :func:`usdface.mouth.model.build_mouth`
    (head frame), ``rim_vertices`` (R,) the skin's vertex at each of the cavity's first R points, ``definition``
    the Lafortune shader's definition as authored (a path relative to the layer), ``enamel`` the teeth's albedo
    (default :data:`TISSUES`')."""
    from pxr import Gf, Sdf, UsdGeom, Vt

    from usdface.usd import stage as usdstage

    stage = usdstage.new_stage()
    UsdGeom.Scope.Define(stage, MOUTH)
    UsdGeom.Scope.Define(stage, usdstage.LOOKS)
    mats = _materials(stage, definition, enamel)
    UsdGeom.Xform.Define(stage, UPPER)
    frame = mouth["frame"]
    _mesh(stage, f"{UPPER}/Teeth", *mouth["upper_teeth"], mats["Enamel"], frame)
    _mesh(stage, f"{UPPER}/Gums", *mouth["upper_gums"], mats["Gums"], frame)

    jaw = UsdGeom.Xform.Define(stage, JAW)
    left, right = (np.asarray(c, np.float64) for c in mouth["hinge"])
    pivot = 0.5 * (left + right)
    # p' = c + slide + R (p - c): the condyles glide by the slide, the jaw turns about them
    jaw.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble, "pivot").Set(Gf.Vec3d(*map(float, pivot)))
    jaw.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble, "slide").Set(Gf.Vec3d(0.0, 0.0, 0.0))
    jaw.AddOrientOp(UsdGeom.XformOp.PrecisionDouble, "jaw").Set(Gf.Quatd(1.0, 0.0, 0.0, 0.0))  # small turns too
    jaw.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble, "pivot", isInverseOp=True)
    jaw.GetPrim().CreateAttribute(CONDYLES, Sdf.ValueTypeNames.Point3dArray, custom=True).Set(
        Vt.Vec3dArray.FromNumpy(np.stack([left, right])))
    # the jaw's glide along the articular eminence as it opens wide: forward and down at 35 degrees to the mouth
    # frame's forward (the eminence's inclination to the Frankfort plane, about 30-40 degrees: Katsavrias 2002,
    # Angle Orthod 72:258; the mouth frame's forward, square to subnasale-pogonion, lies some degrees below the
    # Frankfort plane's, 17 on the demo's face, so this glide is that much steeper than the eminence)
    glide = frame.axes @ np.array([0.0, -np.sin(np.radians(35.0)), np.cos(np.radians(35.0))])
    jaw.GetPrim().CreateAttribute(GLIDE, Sdf.ValueTypeNames.Vector3d, custom=True).Set(Gf.Vec3d(*map(float, glide)))
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = frame.axes, frame.origin
    stage.GetPrimAtPath(MOUTH).CreateAttribute(FRAME, Sdf.ValueTypeNames.Matrix4d, custom=True).Set(
        Gf.Matrix4d(*m.T.ravel().tolist()))  # USD's row vectors: the transpose
    _mesh(stage, f"{JAW}/Teeth", *mouth["lower_teeth"], mats["Enamel"], frame)
    _mesh(stage, f"{JAW}/Gums", *mouth["lower_gums"], mats["Gums"], frame)
    _mesh(stage, f"{JAW}/Tongue", *mouth["tongue"], mats["Tongue"], frame)

    points, faces = mouth["cavity"]
    shade = np.asarray(mouth["cavity_shade"], np.float64)[:, None] * np.asarray(TISSUES["Cavity"]["albedo"])
    cavity = _mesh(stage, CAVITY, points, faces, mats["Cavity"], frame)
    colour = cavity.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex)
    colour.Set(Vt.Vec3fArray.FromNumpy(shade.astype(np.float32)))
    rim = np.asarray(rim_vertices, np.int64)
    from_skin = np.full(len(points), -1, np.int32)
    from_skin[:len(rim)] = rim
    api = UsdGeom.PrimvarsAPI(cavity)
    api.CreatePrimvar("fromSkin", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex).Set(
        Vt.IntArray.FromNumpy(from_skin))
    # each wall vertex's meridian: the rim vertex whose lip it lies behind (-1 at the back's apex)
    rim_of = np.full(len(points), -1, np.int32)
    rim_of[:len(points) - 1] = np.tile(np.arange(len(rim), dtype=np.int32), (len(points) - 1) // len(rim))
    api.CreatePrimvar("rimOf", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex).Set(Vt.IntArray.FromNumpy(rim_of))
    api.CreatePrimvar("jawShare", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
        Vt.FloatArray.FromNumpy(np.asarray(mouth["cavity_jaw"], np.float32)))
    stage.GetPrimAtPath(MOUTH).CreateAttribute(SCALE, Sdf.ValueTypeNames.Double, custom=True).Set(float(frame.scale))
    cavity.GetPrim().CreateAttribute(RIM_COUNT, Sdf.ValueTypeNames.Int, custom=True).Set(int(len(rim)))
    return stage


def read_mouth(stage, source=None):
    """The rest asset's mouth (``/Face/Mouth``), or None without one: a dict of ``cavity`` (points (C, 3), faces
    (T, 3)), ``rim`` (R,) the skin vertex under each of the cavity's first R points, ``rim_of`` (C,) each wall
    vertex's rim vertex (its meridian; -1 at the apex), ``jaw_share`` (C,) the share of the jaw's motion each takes,
    ``scale`` the mouth's, ``condyles`` (2, 3),
    ``pivot`` (3,), ``glide`` (3,) unit, ``frame`` (origin (3,), axes (3, 3): the mouth frame's columns),
    ``lower_teeth``, ``upper_teeth``, ``tongue``, ``lower_gums``, ``upper_gums`` (points (N, 3) in the head frame at
    rest, faces (T, 3))."""
    from pxr import UsdGeom

    from usdface.errors import UsdFaceError
    from usdface.usd import mesh as usdmesh

    if not stage.GetPrimAtPath(MOUTH):
        return None
    cav = stage.GetPrimAtPath(CAVITY)
    jaw = stage.GetPrimAtPath(JAW)
    if not cav or not cav.IsA(UsdGeom.Mesh) or not jaw:
        raise UsdFaceError(f"{MOUTH} has no Cavity mesh or no Jaw: give the mouth stage's layer", source)
    points, faces = usdmesh.read_mesh_arrays(UsdGeom.Mesh(cav), source=source)[:2]
    n = cav.GetAttribute(RIM_COUNT).Get()
    pv, ro, js = (UsdGeom.PrimvarsAPI(cav).GetPrimvar(k) for k in ("fromSkin", "rimOf", "jawShare"))
    from_skin = np.asarray(pv.Get()) if pv else None
    rim_of = np.asarray(ro.Get()) if ro else None
    jaw_share = np.asarray(js.Get(), np.float64) if js else None
    scale = stage.GetPrimAtPath(MOUTH).GetAttribute(SCALE).Get()
    condyles = jaw.GetAttribute(CONDYLES).Get()
    glide = jaw.GetAttribute(GLIDE).Get()
    frame = stage.GetPrimAtPath(MOUTH).GetAttribute(FRAME).Get()
    if n is None or from_skin is None or len(from_skin) != len(points) or condyles is None or len(condyles) != 2 \
            or glide is None or frame is None or not 8 <= n <= len(points) or (from_skin[:n] < 0).any() \
            or rim_of is None or len(rim_of) != len(points) or rim_of.max(initial=-1) >= n \
            or not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0) \
            or jaw_share is None or len(jaw_share) != len(points) or not np.isfinite(jaw_share).all():
        raise UsdFaceError(f"{MOUTH} lacks its rim (rimCount, primvars:fromSkin, rimOf, jawShare), its condyles, "
                           "glide, frame or scale: give the mouth stage's layer", source)
    c = np.asarray(condyles, np.float64)
    axis, g = c[0] - c[1], np.asarray(glide, np.float64)
    if not (np.isfinite(c).all() and np.isfinite(g).all() and np.isfinite(np.asarray(frame, np.float64)).all()):
        raise UsdFaceError(f"{JAW}: its condyles, glide or the mouth's frame are not finite numbers", source)
    # written as "not (... >= ...)" so that NaN fails too
    if not (np.linalg.norm(axis) >= 1.0 and np.linalg.norm(np.cross(axis, g)) >= 0.1 * np.linalg.norm(axis)
            * np.linalg.norm(g) > 0):
        raise UsdFaceError(f"{JAW}: its condyles coincide or its glide runs along their axis", source)
    m = np.asarray(frame, np.float64).T
    parts = {}
    for key, path in (("lower_teeth", f"{JAW}/Teeth"), ("upper_teeth", f"{UPPER}/Teeth"), ("tongue", f"{JAW}/Tongue"),
                      ("lower_gums", f"{JAW}/Gums"), ("upper_gums", f"{UPPER}/Gums")):
        prim = stage.GetPrimAtPath(path)
        parts[key] = (usdmesh.read_mesh_arrays(UsdGeom.Mesh(prim), source=source)[:2] if prim and prim.IsA(UsdGeom.Mesh)
                      else (np.zeros((0, 3)), np.zeros((0, 3), np.int64)))
    return {"cavity": (np.asarray(points, np.float64), np.asarray(faces, np.int64)),
            "rim": np.asarray(from_skin[:n], np.int64), "rim_of": rim_of.astype(np.int64), "scale": float(scale),
            "jaw_share": np.clip(jaw_share, 0.0, 1.0),
            "condyles": c, "pivot": c.mean(axis=0),
            "glide": np.asarray(glide, np.float64) / np.linalg.norm(glide), "frame": (m[:3, 3], m[:3, :3]),
            **parts}


def write_jaw_samples(layer, times, quats, slides) -> None:
    """The jaw's animation in a motion layer (an ``Sdf.Layer``): time samples of ``orient:jaw`` (``quats`` (F, 4)
    as x, y, z, w) and ``translate:slide`` (``slides`` (F, 3), mm, head frame) on ``/Face/Mouth/Jaw``."""
    from pxr import Gf, Sdf

    spec = Sdf.CreatePrimInLayer(layer, JAW)
    for s in (spec, spec.nameParent, spec.nameParent.nameParent):
        s.specifier = Sdf.SpecifierOver
    orient = Sdf.AttributeSpec(spec, JAW_OP, Sdf.ValueTypeNames.Quatd)
    slide = Sdf.AttributeSpec(spec, SLIDE_OP, Sdf.ValueTypeNames.Double3)
    q = np.asarray(quats, np.float64)
    d = np.asarray(slides, np.float64)
    for k, t in enumerate(np.asarray(times, np.float64).tolist()):  # Sdf has no bulk time-sample setter
        layer.SetTimeSample(orient.path, t, Gf.Quatd(float(q[k, 3]), float(q[k, 0]), float(q[k, 1]), float(q[k, 2])))
        layer.SetTimeSample(slide.path, t, Gf.Vec3d(*map(float, d[k])))
