"""A composed USD stage at a time code -> a Mitsuba scene dict.

Mitsuba has no USD loader; this is ours. It reads, at one time code:

- every renderable ``UsdGeomMesh`` (purpose ``default`` or ``render``, visible):
  ``subdivisionScheme = loop`` meshes are refined with usdface's own Loop
  operators (:mod:`usdface.geometry.loop`) ``loop_level`` times and put on
  their limit surface with exact limit normals (a vertex ``primvars:displacement``
  of the refined mesh's size is applied along them); ``none`` meshes (the usdface
  render mesh, whose points are displaced already) render as given, with
  their authored normals; Catmull-Clark / bilinear meshes of ordinary assets
  are fan-triangulated and rendered with smooth normals, with a warning that
  they are not refined. Points go to world space with the prim's
  local-to-world transform at the time code; ``GeomSubset`` material bindings
  split a mesh.
- materials (:mod:`usdface.render.materials`), ``UsdLux`` lights
  (:mod:`usdface.render.lights`), the camera (:mod:`usdface.render.camera`).

Integrators: ``direct`` (Mitsuba's ``direct``: one light sample and one BSDF
sample per camera sample combined by multiple importance sampling, no
interreflection, as the paper renders) and ``path`` (``path``, ``max_depth``).
For measurements, ``direct-light`` and ``direct-bsdf`` are Mitsuba's ``direct``
with only light samples or only BSDF samples (with one strategy at zero the
MIS weight of the other is 1).

Eyes: a cornea (see :mod:`usdface.render.materials`) is Mitsuba's
``thindielectric``: specular reflection, straight transmission. Its
transmission is a *null* interaction in Mitsuba, which only ``volpath``
follows (for camera and shadow rays, without counting a bounce); a scene with a
cornea therefore renders with ``volpath`` (``max_depth = 2`` for ``direct``:
still direct lighting with MIS, now through the cornea).

Time codes outside the authored samples are clamped by USD (it holds the
first or last sample); the adapter warns when that happens.
"""

from __future__ import annotations

import dataclasses
import time as _time
import warnings
from dataclasses import dataclass, field

import numpy as np

from usdface.errors import UsdFaceError
from usdface.geometry.query import vertex_normals
from usdface.io.common import fan_corners
from usdface.render import camera as cammod
from usdface.render import lights as lightmod
from usdface.render.materials import MaterialResolver

INTEGRATORS = ("direct", "path", "direct-light", "direct-bsdf")
DEFAULT_LOOP_LEVEL = 2
_NO_CAMERA = "no camera in {stage}: using a default framing camera"


@dataclass
class MeshData:
    """A triangle mesh in world space, ready for Mitsuba.

    points (V, 3), faces (F, 3), normals (V, 3) or None, uv (V, 2) or None
    (Mitsuba convention, ``v = 1 - t``).
    """

    path: str
    points: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None
    uv: np.ndarray | None = None
    material_prim: object = None
    subset: object = None
    note: str = ""


@dataclass
class SceneBuild:
    """What :func:`build_scene` made: the Mitsuba dict and what went into it."""

    scene: dict
    camera: cammod.CameraInfo
    meshes: list
    lights: list
    materials: dict
    time: float | None
    resolution: tuple
    spp: int
    integrator: str
    warnings: list = field(default_factory=list)
    source: str | None = None
    shape_paths: dict = field(default_factory=dict)
    #: scene key of each mesh shape -> its material's kind (``"cornea"``, ``"lafortune"``, ...)
    shape_kinds: dict = field(default_factory=dict)
    #: the film's pixel filter (``"gaussian"``, or ``"box"`` for the denoiser)
    rfilter: str = "gaussian"

    def metadata(self) -> dict:
        out = {"timeCode": "default" if self.time is None else f"{self.time:g}", "spp": self.spp,
               "integrator": self.integrator, "resolution": f"{self.resolution[0]} {self.resolution[1]}",
               "meshes": len(self.meshes), "lights": len(self.lights),
               "mitsubaIntegrator": " ".join(f"{k}={v}" for k, v in self.scene["integrator"].items())}
        out.update(self.camera.metadata(self.resolution))
        return out


def mitsuba(variant: str | None = None):
    """Mitsuba with a variant set (``llvm_ad_rgb`` where it works) and the ``lafortune`` BSDF registered."""
    from usdface.render import mitsuba_setup

    mi = mitsuba_setup.mitsuba()
    if variant:
        if mi.variant() != variant:
            mi.set_variant(variant)
            mitsuba_setup.use_lafortune()
    elif mi.variant() is None:
        mitsuba_setup.select_variant()
    return mi


def _have_lafortune(mi) -> bool:
    try:
        from usdface.render import mitsuba_setup

        mitsuba_setup.use_lafortune()
        mi.load_dict({"type": "lafortune"})
        return True
    except Exception:
        return False


# -- time ----------------------------------------------------------------------------------------------
def resolve_time(stage, time):
    """The ``Usd.TimeCode`` for ``time`` (None: the stage's start, or the earliest sample)."""
    from pxr import Usd

    if time is None:
        if stage.HasAuthoredTimeCodeRange():
            return Usd.TimeCode(stage.GetStartTimeCode())
        return Usd.TimeCode.EarliestTime()
    return Usd.TimeCode(float(time))


def _sample_range(attrs):
    lo, hi = np.inf, -np.inf
    for a in attrs:
        n = a.GetNumTimeSamples()
        if n:
            ts = a.GetTimeSamples()
            lo, hi = min(lo, ts[0]), max(hi, ts[-1])
    return (lo, hi) if lo <= hi else None


def _check_time(stage, time, attrs, source):
    if time.IsDefault() or time.IsEarliestTime():
        return None
    t = time.GetValue()
    rng = None
    if stage.HasAuthoredTimeCodeRange():
        rng = (stage.GetStartTimeCode(), stage.GetEndTimeCode())
    samples = _sample_range(attrs)
    if samples is not None:
        rng = samples if rng is None else (min(rng[0], samples[0]), max(rng[1], samples[1]))
    if rng is not None and not (rng[0] <= t <= rng[1]):
        held = "first" if t < rng[0] else "last"
        msg = (f"{source or 'stage'}: time {t:g} is outside the time samples {rng[0]:g}..{rng[1]:g}; "
               f"USD holds the {held} sample")
        warnings.warn(msg, stacklevel=3)
        return msg
    return None


# -- meshes --------------------------------------------------------------------------------------------
def renderable_prims(stage, time):
    """Mesh prims whose computed purpose is default/render and that are visible at ``time`` (instance proxies
    included).

    Both are USD's computed values: visibility is inherited (an invisible prim hides its subtree), the purpose is
    the prim's own authored one, else its nearest ancestor's (``UsdGeomImageable.ComputePurposeInfo``), so a
    ``render`` child of a ``proxy`` parent renders, and a variant (``lod``) that authors them is followed."""
    from pxr import Usd, UsdGeom

    out, skipped = [], []
    it = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()))
    purposes = {}  # prim path -> its computed PurposeInfo, so each prim asks only its parent's
    for prim in it:
        if prim.IsA(UsdGeom.Imageable):
            img = UsdGeom.Imageable(prim)
            if img.GetVisibilityAttr().Get(time) == UsdGeom.Tokens.invisible:
                it.PruneChildren()
                continue
            parent = purposes.get(prim.GetParent().GetPath())
            info = img.ComputePurposeInfo(parent) if parent is not None else img.ComputePurposeInfo()
            purposes[prim.GetPath()] = info
            if info.purpose in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
                continue
        if prim.IsA(UsdGeom.Mesh):
            out.append(prim)
        elif prim.IsA(UsdGeom.Gprim) or prim.IsA(UsdGeom.PointInstancer):
            skipped.append(f"{prim.GetPath()} ({prim.GetTypeName()})")
    return out, skipped


def _static(prim) -> bool:
    """True when no attribute of the mesh ``prim`` or of its GeomSubsets may vary with time."""
    from pxr import UsdGeom

    prims = [prim, *(c for c in prim.GetChildren() if c.IsA(UsdGeom.Subset))]
    return not any(a.ValueMightBeTimeVarying() for q in prims for a in q.GetAttributes())


class MeshReader:
    """Reads meshes into world-space triangles. One reader serves the frames of one stage: it caches Loop
    operators across time codes, the triangulation of a polygonal mesh none of whose attributes is time-varying
    (only its transform is applied per frame), and the texture bitmaps (``bitmaps``, for
    :class:`usdface.render.materials.MaterialResolver`)."""

    def __init__(self, loop_level=DEFAULT_LOOP_LEVEL, source=None):
        self.loop_level = int(loop_level)
        self.source = source
        self._loop_cache: dict = {}
        self._static: dict = {}
        self.bitmaps: dict = {}

    def read(self, prim, time) -> list[MeshData]:
        from pxr import UsdGeom

        from usdface.usd import schema
        from usdface.usd.basemesh import check_face_size

        mesh = UsdGeom.Mesh(prim)
        scheme = mesh.GetSubdivisionSchemeAttr().Get()
        m = cammod.usd_matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))
        cammod.check_transform(m, f"mesh {prim.GetPath()}", self.source)
        if scheme == UsdGeom.Tokens.loop and self.loop_level > 0:
            parts = [self._loop(mesh, time)]
        else:
            key = (prim.GetStage().GetRootLayer().identifier, str(prim.GetPath()), str(scheme))
            if key in self._static:
                parts = [dataclasses.replace(p) for p in self._static[key]]
            else:
                parts = self._poly(mesh, time, smooth=scheme not in (UsdGeom.Tokens.none,))
                if scheme not in (UsdGeom.Tokens.none, UsdGeom.Tokens.loop) and parts:
                    parts[0].note = (f"mesh {prim.GetPath()}: subdivisionScheme {scheme} is not refined "
                                     f"(rendered as its triangulated cage with smooth normals)")
                if _static(prim):
                    for p in parts:  # shared by later frames: read-only, so that nothing edits them in place
                        for a in (p.points, p.faces, p.normals, p.uv):
                            if a is not None:
                                a.setflags(write=False)
                    self._static[key] = [dataclasses.replace(p) for p in parts]
        if parts and prim.HasAPI(schema.FACE_MESH_API):  # a usdface face: its size says whether its units are right
            check_face_size(parts[0].points, prim, self.source)
        for p in parts:
            p.points = p.points @ m[:3, :3].T + m[:3, 3]
            if p.normals is not None:
                nm = np.linalg.inv(m[:3, :3]).T
                n = p.normals @ nm.T
                p.normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
            if np.linalg.det(m[:3, :3]) < 0:
                p.faces = p.faces[:, ::-1].copy()
        return parts

    def _loop(self, mesh, time) -> MeshData:
        from pxr import UsdGeom

        from usdface.geometry import loop
        from usdface.usd.mesh import read_loop_mesh

        data = read_loop_mesh(mesh, time, self.source)
        key = (data.path, data.faces.shape, hash(data.faces.tobytes()), hash(data.sharp_edges.tobytes()))
        if key not in self._loop_cache:
            levels = loop.subdivision_levels(data.faces, len(data.points), data.sharp_edges, self.loop_level,
                                             uv=data.uv, uv_indices=data.uv_indices)
            fine = levels[-1]
            limit = (loop.limit_matrix(fine.faces, fine.n_vertices, fine.sharp_edges) @ fine.matrix).tocsr()
            self._loop_cache[key] = (fine, limit)
        fine, limit = self._loop_cache[key]
        q = fine.matrix @ data.points
        points = limit @ data.points
        normals = loop.limit_normals(fine.faces, q, fine.sharp_edges)
        pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("displacement")
        if pv and pv.HasValue():
            d = np.asarray(pv.ComputeFlattened(time), np.float64).ravel()
            if len(d) == len(points):
                points = points + d[:, None] * normals
                normals = None  # the displaced surface's normals: let Mitsuba shade from the geometry
            else:
                warnings.warn(f"mesh {data.path}: primvars:displacement has {len(d)} values, the level-"
                              f"{self.loop_level} surface {len(points)} vertices; not applied", stacklevel=4)
        if normals is None:
            normals = vertex_normals(points, fine.faces)
        faces, pts, nrm, uv = _split_corners(fine.faces, points, normals, fine.uv, fine.uv_indices)
        return MeshData(data.path, pts, faces, nrm, uv, mesh.GetPrim())

    def _poly(self, mesh, time, smooth) -> list[MeshData]:
        from pxr import UsdGeom

        from usdface.usd.mesh import read_polygons

        where = str(mesh.GetPath())
        points, counts, indices = read_polygons(mesh, time, self.source)
        # Fan triangulation: triangle j of face f uses corners (0, j + 1, j + 2) of f.
        corners, face_of_tri = fan_corners(counts)
        if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
            corners = corners[:, ::-1]
        vert = indices[corners]
        normals, n_corner = self._normals(mesh, time, points, indices, corners, face_of_tri)
        if normals is None and smooth:
            normals, n_corner = vertex_normals(points, vert), vert
        uv, uv_corner = self._uv(mesh, time, indices, corners, face_of_tri)
        out = []
        groups = self._subsets(mesh, face_of_tri, len(counts))
        for subset, tri_mask in groups:
            sel = np.flatnonzero(tri_mask)
            if not len(sel):
                continue
            faces, pts, nrm, uvs = _split_keys(points, vert[sel], normals, None if n_corner is None else n_corner[sel],
                                               uv, None if uv_corner is None else uv_corner[sel])
            out.append(MeshData(where if subset is None else str(subset.GetPath()), pts, faces, nrm, uvs,
                                mesh.GetPrim(), subset))
        return out

    def _normals(self, mesh, time, points, indices, corners, face_of_tri):
        from pxr import UsdGeom

        pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals")
        if pv and pv.HasValue():
            vals = np.asarray(pv.Get(time), np.float64).reshape(-1, 3)
            interp = pv.GetInterpolation()
            idx = np.asarray(pv.GetIndices(time), np.int64) if pv.IsIndexed() else None
        else:
            a = mesh.GetNormalsAttr()
            v = a.Get(time)
            if v is None or len(v) == 0:
                return None, None
            vals, interp, idx = np.asarray(v, np.float64).reshape(-1, 3), mesh.GetNormalsInterpolation(), None
        elem = _corner_elements(interp, indices, corners, face_of_tri)
        if idx is not None:
            elem = idx[elem]
        if elem.max() >= len(vals):
            warnings.warn(f"mesh {mesh.GetPath()}: too few normals for their interpolation; ignored", stacklevel=4)
            return None, None
        return vals, elem

    def _uv(self, mesh, time, indices, corners, face_of_tri):
        from pxr import UsdGeom

        pv = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
        if not (pv and pv.HasValue()):
            return None, None
        vals = np.asarray(pv.Get(time), np.float64).reshape(-1, 2)
        interp = pv.GetInterpolation()
        elem = _corner_elements(interp, indices, corners, face_of_tri)
        if pv.IsIndexed():
            elem = np.asarray(pv.GetIndices(time), np.int64)[elem]
        if len(elem) and elem.max() >= len(vals):
            raise UsdFaceError(f"mesh {mesh.GetPath()}: primvars:st has too few values for its interpolation",
                               self.source)
        return to_mitsuba_uv(vals), elem

    def _subsets(self, mesh, face_of_tri, n_faces):
        from pxr import UsdGeom, UsdShade

        subsets = UsdShade.MaterialBindingAPI(mesh.GetPrim()).GetMaterialBindSubsets()
        if not subsets:
            return [(None, np.ones(len(face_of_tri), bool))]
        groups, covered = [], np.zeros(n_faces, bool)
        for s in subsets:
            if s.GetElementTypeAttr().Get() != UsdGeom.Tokens.face:
                continue
            idx = np.asarray(s.GetIndicesAttr().Get() or [], np.int64)
            idx = idx[(idx >= 0) & (idx < n_faces)]
            mask = np.zeros(n_faces, bool)
            mask[idx] = True
            mask &= ~covered
            covered |= mask
            groups.append((s, mask[face_of_tri]))
        if not covered.all():
            groups.append((None, (~covered)[face_of_tri]))
        return groups


def check_mesh(data: MeshData, source=None) -> None:
    """Check a world-space mesh before Mitsuba sees it; raise :class:`UsdFaceError` naming the stage and prim.

    Points, normals and uvs must be finite and the faces must index the points (the USD readers check
    the authored values; this catches what a transform, a displacement or a primvar made of them).
    """
    what = f"mesh {data.path}"
    if not np.isfinite(data.points).all():
        raise UsdFaceError(f"{what}: NaN or infinite points in world space (check its points, "
                           "primvars:displacement and transform)", source)
    if len(data.faces) and (data.faces.min() < 0 or data.faces.max() >= len(data.points)):
        raise UsdFaceError(f"{what}: faces index points it does not have", source)
    if data.normals is not None and not np.isfinite(data.normals).all():
        raise UsdFaceError(f"{what}: NaN or infinite normals (check its normals or primvars:normals)", source)
    if data.uv is not None and not np.isfinite(data.uv).all():
        raise UsdFaceError(f"{what}: NaN or infinite texture coordinates (check its primvars:st)", source)


def _corner_elements(interp, indices, corners, face_of_tri):
    """Index of the primvar element each triangle corner reads, by interpolation: (T, 3) int array.

    ``indices`` are the face-vertex indices, ``corners`` (T, 3) each triangle corner's
    position in them, ``face_of_tri`` (T,) the polygon each triangle came from.
    """
    from pxr import UsdGeom

    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        return indices[corners]
    if interp == UsdGeom.Tokens.faceVarying:
        return corners
    if interp == UsdGeom.Tokens.uniform:
        return np.repeat(face_of_tri[:, None], 3, axis=1)
    return np.zeros_like(corners)  # constant


def to_mitsuba_uv(st):
    """USD ``st`` (origin bottom left) -> Mitsuba ``uv`` (origin top left): ``(s, 1 - t)``."""
    st = np.asarray(st, np.float64)
    return np.stack([st[:, 0], 1.0 - st[:, 1]], axis=1)


def _split_keys(points, vert, normals, n_corner, uv, uv_corner):
    """Unique (vertex, normal, uv) corner combinations -> Mitsuba vertices (Mitsuba has per-vertex attributes only)."""
    keys = [vert.reshape(-1)]
    if n_corner is not None:
        keys.append(n_corner.reshape(-1))
    if uv_corner is not None:
        keys.append(uv_corner.reshape(-1))
    k = np.stack(keys, axis=1)
    uniq, inverse = np.unique(k, axis=0, return_inverse=True)
    faces = inverse.reshape(-1, 3)
    pts = points[uniq[:, 0]]
    col = 1
    nrm = None
    if n_corner is not None:
        nrm = normals[uniq[:, col]]
        col += 1
    uvs = uv[uniq[:, col]] if uv_corner is not None else None
    return faces, pts, nrm, uvs


def _split_corners(faces, points, normals, uv, uv_indices):
    """Loop output: per-vertex points/normals, face-varying (USD) uv -> Mitsuba vertices."""
    if uv is None:
        return faces, points, normals, None
    if uv_indices is None:
        return faces, points, normals, to_mitsuba_uv(uv)
    f, p, _, u = _split_keys(points, faces, None, None, to_mitsuba_uv(uv), uv_indices)
    # normals follow the vertex
    k = np.stack([faces.reshape(-1), uv_indices.reshape(-1)], axis=1)
    uniq = np.unique(k, axis=0)
    return f, p, normals[uniq[:, 0]], u


def mitsuba_mesh(mi, data: MeshData, bsdf, emitter=None):
    """A ``mi.Mesh`` from world-space arrays (no per-element Python loop); ``bsdf`` is a dict or a loaded BSDF."""
    name = data.path.strip("/").replace("/", "_") or "mesh"
    has_n = data.normals is not None
    has_uv = data.uv is not None
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf) if isinstance(bsdf, dict) else bsdf
    if emitter is not None:
        props["emitter"] = mi.load_dict(emitter)
    mesh = mi.Mesh(name, len(data.points), len(data.faces), props=props, has_vertex_normals=has_n,
                   has_vertex_texcoords=has_uv)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(data.points, np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(data.faces, np.uint32).ravel())
    if has_n:
        params["vertex_normals"] = mi.Float(np.ascontiguousarray(data.normals, np.float32).ravel())
    if has_uv:
        params["vertex_texcoords"] = mi.Float(np.ascontiguousarray(data.uv, np.float32).ravel())
    params.update()
    return mesh


def integrator_dict(integrator="direct", max_depth=8) -> dict:
    """Mitsuba integrator for ``direct`` (MIS), ``direct-light``, ``direct-bsdf`` or ``path``."""
    if integrator == "direct":
        return {"type": "direct", "emitter_samples": 1, "bsdf_samples": 1}
    if integrator == "direct-light":
        return {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}
    if integrator == "direct-bsdf":
        return {"type": "direct", "emitter_samples": 0, "bsdf_samples": 1}
    if integrator == "path":
        return {"type": "path", "max_depth": int(max_depth)}
    raise UsdFaceError(f"unknown integrator {integrator!r} (use one of {', '.join(INTEGRATORS)})")


def stage_bounds(stage, time, reader=None, source=None):
    """World-space box (lo, hi) of the renderable meshes' points (the limit surface's for Loop meshes),
    or None when there are none; a mesh the renderer would refuse (NaN or far points, a Loop mesh that
    is not triangles) is :class:`UsdFaceError` naming ``source`` now, before anything is framed."""
    from pxr import UsdGeom

    from usdface.usd import schema
    from usdface.usd.basemesh import check_face_size
    from usdface.usd.mesh import check_points

    prims, _ = renderable_prims(stage, time)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for prim in prims:
        mesh = UsdGeom.Mesh(prim)
        pts = mesh.GetPointsAttr().Get(time)
        if pts is None or len(pts) == 0:
            continue
        p = check_points(pts, len(pts), str(prim.GetPath()), source)
        if prim.HasAPI(schema.FACE_MESH_API):  # a usdface face: its size says whether its units are right
            check_face_size(p, prim, source)
        if mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.loop:
            # the limit surface lies inside the control cage (for a coarse cage, well inside)
            from usdface.geometry import loop
            from usdface.usd.mesh import read_loop_mesh

            data = read_loop_mesh(mesh, time, source)
            p = loop.limit_matrix(data.faces, len(p), data.sharp_edges) @ data.points
        m = cammod.usd_matrix(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time))
        p = p @ m[:3, :3].T + m[:3, 3]
        lo, hi = np.minimum(lo, p.min(0)), np.maximum(hi, p.max(0))
    if not np.isfinite(lo).all():
        return None
    return lo, hi


def _sampled_attrs(prims) -> list:
    """The attributes whose samples place the meshes of ``prims``: their points and every xform op above them."""
    from pxr import UsdGeom

    attrs = []
    for prim in prims:
        attrs.append(UsdGeom.Mesh(prim).GetPointsAttr())
        p = prim
        while p and not p.IsPseudoRoot():
            if p.IsA(UsdGeom.Xformable):
                attrs.extend(op.GetAttr() for op in UsdGeom.Xformable(p).GetOrderedXformOps())
            p = p.GetParent()
    return attrs


def _scene_camera(stage, camera, tc, resolution, source):
    """The camera to render through (the named or found camera prim, else a framing camera with a warning) and
    the film's resolution (None: 512 wide with the camera's aperture aspect), both checked before Mitsuba sees
    them (its errors are tracebacks)."""
    from pxr import UsdGeom

    cam_prim = cammod.find_camera(stage, camera, tc, source)
    if cam_prim is None:
        bounds = stage_bounds(stage, tc, source=source)
        if bounds is None:
            raise UsdFaceError("nothing to render: the stage has no renderable meshes", source)
        warnings.warn(_NO_CAMERA.format(stage=source or "the stage"))
        view, up = cammod.stage_view(stage)
        cam = cammod.framing_camera(*bounds, meters_per_unit=UsdGeom.GetStageMetersPerUnit(stage),
                                    view_dir=view, up=up)
    else:
        cam = cammod.read_camera(cam_prim, tc)
        for note in cam.notes:
            warnings.warn(note)
    cammod.check_camera(cam, source)
    if resolution is None:  # 512 wide, the camera's aperture aspect
        resolution = (512, max(1, int(round(min(512 * cam.vertical_aperture / cam.horizontal_aperture, 2**31)))))
    cammod.check_film(*resolution, "resolution", source)
    return cam, resolution


def _add_meshes(mi, scene: dict, shape_paths: dict, shape_kinds: dict, prims, tc, reader, resolver, override_bsdf,
                source):
    """Every renderable mesh part of ``prims`` at ``tc`` into ``scene`` (one Mitsuba BSDF object per material,
    named by the prim path), with a warning for subdivision schemes rendered unrefined. Returns the meshes'
    (path, number of points, number of faces, material kind), the materials (name -> kind) and whether any
    emits."""
    meshes, materials, emissive, loaded = [], {}, False, {}
    unrefined = []
    for prim in prims:
        for part in reader.read(prim, tc):
            if part.note:
                unrefined.append(part.note)
            check_mesh(part, source)
            info = resolver.for_prim(prim, part.subset)
            materials[info.name] = info.kind
            bsdf = info.bsdf
            if override_bsdf is not None:
                bsdf = override_bsdf(info) or bsdf
            else:  # one BSDF object (and one copy of its textures) per material
                key = (info.name, info.kind)
                if key not in loaded:
                    loaded[key] = mi.load_dict(bsdf)
                bsdf = loaded[key]
            name = part.path.strip("/").replace("/", "_")
            while name in scene:
                name += "_"
            scene[name] = mitsuba_mesh(mi, part, bsdf, info.emission)
            shape_paths[name] = part.path
            shape_kinds[name] = info.kind
            emissive |= info.emission is not None
            meshes.append((part.path, len(part.points), len(part.faces), info.kind))
    if len(unrefined) == 1:
        warnings.warn(unrefined[0])
    elif unrefined:
        paths = [n.split(":")[0].replace("mesh ", "") for n in unrefined]
        warnings.warn(f"{len(unrefined)} meshes are Catmull-Clark / bilinear subdivision surfaces, which are not "
                      f"refined (rendered as triangulated cages with smooth normals): {', '.join(paths[:4])}"
                      f"{' ...' if len(paths) > 4 else ''}")
    return meshes, materials, emissive


def build_scene(stage, time=None, camera=None, resolution=(512, 512), spp=64, integrator="direct", max_depth=8,
                loop_level=DEFAULT_LOOP_LEVEL, seed=0, source=None, reader=None, override_bsdf=None,
                rfilter="gaussian") -> SceneBuild:
    """Build the Mitsuba scene of ``stage`` at ``time``.

    Parameters
    ----------
    stage : pxr.Usd.Stage
    time : float or None
        Time code (None: the stage's start time code, or its earliest sample).
    camera : str or None
        Camera prim path; default ``/Shot/Camera``, else the first camera, else
        a default framing camera (with a warning).
    resolution : (width, height) or None
        None: 512 pixels wide with the camera's aperture aspect.
    spp : int
    integrator : ``direct`` | ``path`` | ``direct-light`` | ``direct-bsdf``
    loop_level : int
        Refinement level of Loop meshes.
    seed : int
        Unused (kept for symmetry): the seed is given to :func:`render`.
    reader : MeshReader, optional
        Reuse one across frames (it caches Loop operators).
    override_bsdf : callable, optional
        ``f(MaterialInfo) -> dict or None``: replace BSDFs (benchmarks).
    rfilter : ``"gaussian"`` (Mitsuba's default) or ``"box"`` (each sample in its own pixel: what the
        denoiser needs, :mod:`usdface.render.denoise`)

    Returns
    -------
    SceneBuild
    """
    mi = mitsuba()
    built_warnings: list[str] = []
    tc = resolve_time(stage, time)
    reader = reader or MeshReader(loop_level, source)
    resolver = MaterialResolver(tc, _have_lafortune(mi), bitmaps=reader.bitmaps)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        prims, skipped = renderable_prims(stage, tc)
        if skipped:
            warnings.warn(f"{len(skipped)} non-mesh gprims are not rendered: {', '.join(skipped[:5])}"
                          f"{' ...' if len(skipped) > 5 else ''}")
        _check_time(stage, tc, _sampled_attrs(prims), source)
        cam, resolution = _scene_camera(stage, camera, tc, resolution, source)
        lights = lightmod.read_lights(stage, tc, source)
        scene = {"type": "scene", "integrator": integrator_dict(integrator, max_depth),
                 "sensor": cammod.sensor_dict(cam, resolution, spp, rfilter=rfilter)}  # the seed: mi.render
        shape_paths, shape_kinds = {}, {}
        meshes, materials, emissive = _add_meshes(mi, scene, shape_paths, shape_kinds, prims, tc, reader, resolver,
                                                  override_bsdf, source)
        if "cornea" in materials.values():
            # Mitsuba's direct and path integrators treat every surface as opaque for shadow rays and stop
            # at the cornea's transmission; volpath passes thindielectric's straight (null) transmission for
            # camera and shadow rays without counting a bounce, so max_depth 2 is direct lighting through it.
            depth = int(max_depth) if integrator == "path" else 2
            scene["integrator"] = {"type": "volpath", "max_depth": depth}
            if integrator in ("direct-light", "direct-bsdf"):
                warnings.warn(f"integrator {integrator} is not available with a cornea; using MIS (volpath)")
        for light in lights:
            for name, entry in lightmod.emitter_entries(light).items():
                while name in scene:
                    name += "_"
                scene[name] = entry
                shape_paths[name] = light.path
        if not lights and not emissive:
            warnings.warn(f"{source or 'the stage'} has no lights: the image will be black "
                          "(make a shot layer with `usdface shot` for portrait lighting)")
    for w in caught:
        built_warnings.append(str(w.message))
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    t = None if tc.IsDefault() or tc.IsEarliestTime() else float(tc.GetValue())
    return SceneBuild(scene, cam, meshes, lights, materials, t, tuple(int(x) for x in resolution), int(spp),
                      integrator, built_warnings, None if source is None else str(source), shape_paths, shape_kinds,
                      rfilter)


#: Most camera samples Mitsuba takes in one pass (its limit is 2**32 per ``mi.render``); more samples
#: per pixel than fit are rendered in several passes with their own seeds, averaged by sample count.
MAX_SAMPLES_PER_PASS = 1 << 30


def load_scene(build: SceneBuild):
    """The loaded ``mi.Scene`` of a :class:`SceneBuild`."""
    mi = mitsuba()
    # optimize=False: Mitsuba's object merging orders the scene's shapes (and so its area lights, which
    # light sampling picks by index) differently from load to load (about 1 load in 10 here), which
    # changes the picture for the same seed; without it they keep the dict's order (measured).
    return mi.load_dict(build.scene, optimize=False)


def accumulate(scene, spp: int, resolution, seed=0) -> np.ndarray:
    """``mi.render`` of a loaded scene at ``spp`` samples per pixel, in passes of at most
    :data:`MAX_SAMPLES_PER_PASS` camera samples (each with its own seed), averaged by sample count;
    returns the (H, W, C) float64 film, every channel the integrator writes."""
    mi = mitsuba()
    w, h = resolution
    per_pass = max(1, min(spp, MAX_SAMPLES_PER_PASS // max(1, w * h)))
    total, done, k = None, 0, 0
    while done < spp:
        n = min(per_pass, spp - done)
        img = np.array(mi.render(scene, spp=n, seed=seed + k), dtype=np.float64) * n
        total = img if total is None else total + img
        done, k = done + n, k + 1
    return total / spp


def render(build: SceneBuild, seed=0, scene=None) -> tuple[np.ndarray, float]:
    """Render a :class:`SceneBuild` (``scene``: its :func:`load_scene`, made here when not given); returns the
    (H, W, 3) float32 linear image and the seconds it took.

    Raises :class:`UsdFaceError` (naming the stage and the prims seen through the bad pixels) when the
    image has NaN or infinite pixels, so that no such picture is ever written.
    """
    mi = mitsuba()
    t0 = _time.perf_counter()
    scene = load_scene(build) if scene is None else scene
    out = accumulate(scene, build.spp, build.resolution, seed)[..., :3].astype(np.float32)
    bad = ~np.isfinite(out).all(axis=2)
    if bad.any():
        prims = _prims_seen(mi, scene, build, np.argwhere(bad))
        seen = f" (seen through them: {', '.join(prims[:3])}{' ...' if len(prims) > 3 else ''})" if prims else ""
        raise UsdFaceError(f"the rendered image has {int(bad.sum())} NaN or infinite pixels{seen}: a material, "
                           "light or mesh value of the stage is not finite; nothing was written", build.source)
    return out, _time.perf_counter() - t0


def _prims_seen(mi, scene, build: SceneBuild, pixels) -> list[str]:
    """Prim paths of the meshes and lights that camera rays through ``pixels`` ((N, 2) row, column) hit
    first, most hit first."""
    try:
        import drjit as dr

        w, h = build.resolution
        pos = (pixels[:, ::-1] + 0.5) / np.array([w, h], np.float64)
        sensor = scene.sensors()[0]
        ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(pos[:, 0], pos[:, 1]), mi.Point2f(0.5, 0.5))
        si = scene.ray_intersect(ray)
        hits = {}
        for shape in scene.shapes():  # a loop over the scene's few shapes, not over pixels
            n = int(dr.count(si.is_valid() & (si.shape == mi.ShapePtr(shape)))[0])
            if n:
                path = build.shape_paths.get(shape.id(), shape.id())
                hits[path] = hits.get(path, 0) + n
        return sorted(hits, key=lambda k: -hits[k])
    except Exception:  # only a better message: the stage is named anyway
        return []


def render_stage(stage, time=None, **kwargs) -> tuple[np.ndarray, SceneBuild, float]:
    """:func:`build_scene` then :func:`render`: image, build and render seconds."""
    build = build_scene(stage, time, **kwargs)
    img, seconds = render(build, seed=kwargs.get("seed", 0))
    return img, build, seconds
