"""``usdface check``: UsdValidation with every registered validator, plus usdface's own checks.

All problems are collected (not only the first), each with a severity, the
prim it concerns and a message.
"""

from __future__ import annotations

import functools
import math
import os
import warnings
from dataclasses import dataclass

import numpy as np

from usdface.errors import UsdFaceError

ERROR, WARNING, INFO = "error", "warning", "info"


@dataclass(frozen=True)
class Problem:
    """One finding of :func:`check_stage`."""

    severity: str  # "error", "warning" or "info"
    where: str  # prim path or layer
    message: str
    source: str = "usdface"  # "usdface" or the UsdValidation validator name

    def __str__(self) -> str:
        return f"{self.severity}: {self.where}: {self.message} [{self.source}]"


def usd_validation(stage) -> list[Problem]:
    """Run every validator in USD's ``ValidationRegistry`` on ``stage``."""
    from pxr import UsdValidation

    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    problems = []
    sev = {UsdValidation.ValidationErrorType.Error: ERROR, UsdValidation.ValidationErrorType.Warn: WARNING,
           UsdValidation.ValidationErrorType.Info: INFO}
    from usdface.usd import reading

    try:
        # USD's warnings while validating (an unresolvable asset) repeat what the validators report.
        with reading.guarded(None, "UsdValidation failed") as notes:
            errors = context.Validate(stage)
    except UsdFaceError as exc:
        # Some validators raise instead of reporting (e.g. a shader whose source asset does not resolve).
        return [Problem(ERROR, "stage", exc.message, "UsdValidation")]
    problems += [Problem(INFO, "stage", f"USD: {n}", "UsdValidation") for n in dict.fromkeys(notes)]
    for err in errors:
        if err.HasNoError():
            continue
        sites = []
        for site in err.GetSites():
            if site.IsPrim() or site.IsProperty():
                sites.append(str(site.GetPrim().GetPath() if site.IsPrim() else site.GetProperty().GetPath()))
            elif site.GetLayer():
                sites.append(site.GetLayer().identifier)
        validator = err.GetValidator()
        name = validator.GetMetadata().name if validator else "UsdValidation"
        problems.append(Problem(sev.get(err.GetType(), WARNING), ", ".join(sites) or "stage",
                                f"{err.GetName()}: {err.GetMessage()}", name))
    return problems


def usdface_checks(stage) -> list[Problem]:
    """usdface's own conventions: metadata, Loop meshes, the face structure of FaceMeshAPI."""
    from pxr import UsdGeom

    from usdface.usd import stage as usdstage

    problems = []
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    if not UsdGeom.StageHasAuthoredMetersPerUnit(stage):
        problems.append(Problem(ERROR, "stage", "metersPerUnit is not set; usdface layers are in millimetres (0.001)"))
    elif not math.isclose(mpu, usdstage.METERS_PER_UNIT):
        problems.append(Problem(ERROR, "stage", f"metersPerUnit is {mpu:g}; usdface layers are in millimetres (0.001)"))
    if UsdGeom.GetStageUpAxis(stage) != UsdGeom.Tokens.y:
        problems.append(Problem(ERROR, "stage", f"upAxis is {UsdGeom.GetStageUpAxis(stage)}; usdface layers are Y up"))
    default = stage.GetDefaultPrim()
    if not default or default.GetName() != usdstage.DEFAULT_PRIM:
        problems.append(Problem(ERROR, "stage", f"defaultPrim is {default.GetName() if default else 'not set'}; "
                                               f"usdface layers use {usdstage.DEFAULT_PRIM}"))
    for path in (usdstage.CONTROL, usdstage.RENDER):
        prim = stage.GetPrimAtPath(path)
        if prim and prim.GetTypeName() and not prim.IsA(UsdGeom.Mesh):
            problems.append(Problem(ERROR, path, f"is a {prim.GetTypeName()}; usdface's {path} must be a Mesh"))
    looks = stage.GetPrimAtPath(usdstage.LOOKS)
    if looks and looks.IsDefined() and not looks.IsA(UsdGeom.Scope):  # asset structure: materials in a Scope
        problems.append(Problem(ERROR if looks.GetTypeName() else WARNING, usdstage.LOOKS,
                                f"is {'a ' + str(looks.GetTypeName()) if looks.GetTypeName() else 'typeless'}; "
                                f"{usdstage.LOOKS} must be a Scope"))
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            # What the readers warn about (semi-sharp creases, st interpolation) is a finding here.
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                problems += mesh_problems(UsdGeom.Mesh(prim))
            problems += [Problem(WARNING, str(prim.GetPath()), str(w.message).split(": ", 1)[-1]
                                 if str(w.message).startswith(str(prim.GetPath())) else str(w.message))
                         for w in caught]
    problems += face_problems(stage)
    problems += eye_problems(stage)
    problems += mouth_problems(stage)
    problems += placement_problems(stage)
    return problems


def _rim_problems(stage, m) -> list[Problem]:
    """Where the stage holds the skin too: the cavity's rim vertices are skin vertices and lie on them (at the
    default time, within 0.01 mm), so nothing can be seen through the seam."""
    from pxr import UsdGeom

    from usdface.usd import mouth as usdmouth
    from usdface.usd import stage as usdstage

    skin = stage.GetPrimAtPath(usdstage.RENDER)
    points = UsdGeom.Mesh(skin).GetPointsAttr().Get() if skin and skin.IsA(UsdGeom.Mesh) else None
    if not points:
        return []
    skin_points, rim = np.asarray(points, np.float64), m["rim"]
    if rim.max(initial=-1) >= len(skin_points):
        return [Problem(ERROR, usdmouth.CAVITY, f"its rim names skin vertex {int(rim.max())}; the skin has "
                                                 f"{len(skin_points)}: a mouth made for another face")]
    gap = np.linalg.norm(m["cavity"][0][:len(rim)] - skin_points[rim], axis=1)
    if not gap.max(initial=0.0) <= 0.01:
        return [Problem(ERROR, usdmouth.CAVITY, f"its rim lies up to {np.nanmax(gap):.3g} mm off the lips' inner rim "
                                                 "(the skin's vertices it names): a mouth made for another face")]
    return []


def mouth_problems(stage) -> list[Problem]:
    """Errors of a mouth: where a layer defines /Face/Mouth (the mouth stage's), what the motion stage reads
    from it (:func:`usdface.usd.mouth.read_mouth`: the cavity's rim, the jaw's condyles and glide, the frame and
    scale); wherever /Face/Mouth/Jaw has transform ops (the mouth layer's rest, the motion layer's samples),
    finite values at every time sample and rotations that are rotations (a unit quaternion)."""
    from pxr import Gf

    from usdface.usd import mouth as usdmouth

    problems = []
    mouth = stage.GetPrimAtPath(usdmouth.MOUTH)
    if mouth and mouth.IsDefined():
        try:
            m = usdmouth.read_mouth(stage)
        except UsdFaceError as exc:
            problems.append(Problem(ERROR, usdmouth.MOUTH, exc.message))
        else:
            problems += _rim_problems(stage, m)
    jaw = stage.GetPrimAtPath(usdmouth.JAW)
    for attr in (jaw.GetAttributes() if jaw else ()):  # a loop over the jaw's few ops
        if not attr.GetName().startswith("xformOp:"):
            continue
        times = [None, *attr.GetTimeSamples()]
        for t in times:  # a loop over the op's samples: values, not vertices
            value = attr.Get() if t is None else attr.Get(t)
            if value is None:
                continue
            rotation = isinstance(value, (Gf.Quatf, Gf.Quatd, Gf.Quath))
            if rotation:
                v = np.array([value.GetReal(), *value.GetImaginary()], np.float64)
                bad = not np.isfinite(v).all() or not abs(np.linalg.norm(v) - 1.0) < 1e-3
            else:
                v = np.asarray(value, np.float64)
                bad = not np.isfinite(v).all()
            if bad:
                when = "its default" if t is None else f"time {t:g}"
                what = "a unit quaternion" if rotation else "finite"
                problems.append(Problem(ERROR, str(attr.GetPath()), f"is not {what} at {when}"))
                break
    return problems


def eye_problems(stage) -> list[Problem]:
    """Errors for eye meshes under /Face/Eyes that reach outside the skin's bounding box (in /Face's frame at
    the default time; :func:`usdface.usd.mesh.reach_outside`): eyes in other units than the skin."""
    from pxr import Usd, UsdGeom

    from usdface.usd import mesh as usdmesh
    from usdface.usd import stage as usdstage

    skin, eyes = stage.GetPrimAtPath(usdstage.RENDER), stage.GetPrimAtPath(usdstage.EYES)
    if not (skin and skin.IsA(UsdGeom.Mesh) and eyes):
        return []
    cache = UsdGeom.XformCache(Usd.TimeCode.Default())

    def world(prim):
        pts = UsdGeom.Mesh(prim).GetPointsAttr().Get()
        if not pts:
            return np.zeros((0, 3))
        m = np.array(cache.GetLocalToWorldTransform(prim), np.float64)
        p = np.asarray(pts, np.float64)
        return p @ m[:3, :3] + m[3, :3]  # USD's row-vector matrices

    skin_points = world(skin)
    skin_points = skin_points[np.isfinite(skin_points).all(axis=1)]
    problems = []
    for prim in Usd.PrimRange(eyes):  # a loop over the eyes' few meshes
        if prim.IsA(UsdGeom.Mesh):
            pts = world(prim)
            far = usdmesh.reach_outside(pts[np.isfinite(pts).all(axis=1)], skin_points)
            if far > 0:
                problems.append(Problem(ERROR, str(prim.GetPath()), usdmesh.EYE_OUTSIDE.format(far=far)))
    return problems


def placement_problems(stage) -> list[Problem]:
    """Warnings where an assembly's placement of a face hides the face's own motion.

    usdface's ``/Face`` transform is the head's motion (the head layer time-samples its transform ops),
    so an assembly places a face through a parent prim. A prim that references the face and authors its
    own ops (``AddTranslateOp`` on the referencing prim) authors ``xformOpOrder`` in a stronger layer:
    the head's ops drop out of the order, or a stronger default hides their samples. Conservative: only
    component models with ``assetInfo`` name (usdface's root ``/Face`` and what references it), and only
    ops that have time samples in some layer but are left out of the composed order or do not resolve
    to them.
    """
    from pxr import Kind, Usd, UsdGeom

    problems = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Xformable) or Usd.ModelAPI(prim).GetKind() != Kind.Tokens.component:
            continue
        if not prim.GetAssetInfo().get("name"):
            continue
        order = [str(op).removeprefix("!invert!") for op in (UsdGeom.Xformable(prim).GetXformOpOrderAttr().Get() or [])]
        for attr in prim.GetAttributes():
            name = attr.GetName()
            if not name.startswith("xformOp:"):
                continue
            sampled = [spec for spec in attr.GetPropertyStack(Usd.TimeCode.Default())
                       if spec.layer.GetNumTimeSamplesForPath(spec.path)]
            if not sampled:
                continue
            source = attr.GetResolveInfo().GetSource()
            if name in order and source != Usd.ResolveInfoSourceDefault:
                continue
            why = ("is left out of xformOpOrder" if name not in order else
                   "is hidden by a stronger default")
            problems.append(Problem(
                WARNING, str(prim.GetPath()),
                f"{name}, time-sampled in {sampled[0].layer.GetDisplayName()} (the face's head motion), {why} "
                f"authored over the face: place a face through a parent prim (an Xform above the prim that "
                f"references it), not with ops of its own"))
    return problems


#: Mesh names usdface gives the skin's meshes, by role (a DCC re-export keeps the names, not the paths:
#: Blender writes /root/Face/Skin/Control/Control for /Face/Skin/Control).
FACE_MESH_NAMES = {"Control": "control", "Mesh": "render"}
#: The shipped base mesh's size (checked against it by _base_topology's test): a cheap first filter.
_BASE_VERTICES, _BASE_FACES = 227, 416
#: Primvars only usdface's render mesh carries.
FACE_PRIMVARS = ("primvars:fitError", "primvars:displacement")


def _value(attr):
    """An attribute's authored value, None when absent or of the wrong type (mesh_problems reports that)."""
    from usdface.usd import mesh as usdmesh

    try:
        return usdmesh.authored_value(attr)
    except UsdFaceError:
        return None


def _face_role(prim) -> str | None:
    """``"control"`` or ``"render"`` when ``prim`` (a Mesh) is recognisably one of usdface's skin meshes:
    FaceMeshAPI's role, else its name under a ``Skin`` prim (within two levels), else usdface's
    primvars, else the base mesh's topology (the control mesh of every fit); None otherwise."""
    from pxr import UsdGeom

    from usdface.usd import schema

    if prim.HasAPI(schema.FACE_MESH_API):
        role = _value(prim.GetAttribute("usdface:meshRole"))
        return "render" if role == "render" else "control"
    name = prim.GetName()
    ancestors = [prim.GetParent(), prim.GetParent().GetParent()]
    if name in FACE_MESH_NAMES and any(a and a.GetName() == "Skin" for a in ancestors):
        return FACE_MESH_NAMES[name]
    if any(prim.HasAttribute(a) for a in FACE_PRIMVARS):
        return "render"
    mesh = UsdGeom.Mesh(prim)
    indices = _value(mesh.GetFaceVertexIndicesAttr())
    if indices is not None and len(indices) % 3 == 0 and len(indices) // 3 == _BASE_FACES:
        if np.array_equal(np.asarray(indices).reshape(-1, 3), _base_topology()[0]):
            return "control"
    return None


@functools.lru_cache(maxsize=1)
def _base_topology() -> tuple[np.ndarray, int, int]:
    """The shipped base mesh's faces (F, 3), vertex count and sharp-edge count (read once, when a mesh's
    size asks for the comparison: every fitted control mesh has this topology)."""
    from usdface.usd import basemesh

    base = basemesh.load_base_mesh()
    faces = np.asarray(base.faces, np.int64)
    faces.flags.writeable = False
    return faces, len(base.points), len(base.sharp_edges)


def face_problems(stage) -> list[Problem]:
    """What a face layer has lost that makes it a usdface face (warnings): after a re-export by a DCC
    tool (Blender 5.0 drops all of it), or an edit by hand.

    A stage is a face layer when a mesh is recognisably usdface's skin (:func:`_face_role`). For
    each such mesh: ``FaceMeshAPI``; for the control mesh the ``loop`` scheme, the crease chains
    (not split into 2-vertex creases) and ``purpose = guide``; the control mesh beside a render
    mesh; for the render mesh's material (or the stage's materials) the ``usdface`` render
    context, a surface output connected to the ``LafortuneSkin`` shader.
    """
    # over 80 lines, kept whole: a checklist over one stage's skin meshes, each check reading the same roles
    from pxr import Usd, UsdGeom, UsdShade

    from usdface.usd import material, schema

    roles = {}
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            role = _face_role(prim)
            if role:
                roles[prim] = role
    problems = []

    def warn(prim, message):
        problems.append(Problem(WARNING, str(prim.GetPath()) if isinstance(prim, Usd.Prim) else prim, message))

    from usdface.geometry.query import longest_side
    from usdface.usd.basemesh import extent_problem

    mm = UsdGeom.GetStageMetersPerUnit(stage) * 1000.0
    sizes = {}
    for prim, role in roles.items():
        mesh = UsdGeom.Mesh(prim)
        if not prim.HasAPI(schema.FACE_MESH_API):
            warn(prim, f"has lost {schema.FACE_MESH_API} (the face structure: feature vertices, lip pairs, mesh "
                       f"role): not a usdface face for fit, eyes and motion; layer an edit over the usdface layers "
                       f"instead (usdface edit)")
        pts = np.asarray(_value(mesh.GetPointsAttr()) or [], np.float64).reshape(-1, 3)
        if len(pts) and np.isfinite(pts).all():  # (NaN points are mesh_problems' error)
            sizes[prim] = longest_side(pts)
        if role != "control":
            continue
        if prim in sizes:
            wrong = extent_problem(pts, mm_per_unit=mm)
            if wrong:
                warn(prim, f"{wrong} (fit and basemesh refuse it)")
        scheme = _value(mesh.GetSubdivisionSchemeAttr()) or UsdGeom.Tokens.catmullClark  # USD's fallback
        if scheme != UsdGeom.Tokens.loop and not prim.HasAPI(schema.FACE_MESH_API):  # else an error above
            warn(prim, f"subdivisionScheme is {scheme}, not loop: usdface's control mesh is a Loop surface")
        lengths = np.asarray(_value(mesh.GetCreaseLengthsAttr()) or [], np.int64)
        indices = np.asarray(_value(mesh.GetCreaseIndicesAttr()) or [], np.int64)
        if len(lengths) > 1 and (lengths == 2).all() and len(indices) == 2 * len(lengths):
            from usdface.usd.mesh import sharp_chains

            chains = len(sharp_chains(indices.reshape(-1, 2)))
            if chains < len(lengths):
                warn(prim, f"its creases are split into {len(lengths)} 2-vertex creases (usdface authors them "
                           f"as {chains} crease chains)")
        elif not len(lengths) and len(_value(mesh.GetPointsAttr()) or []) == _BASE_VERTICES and _base_topology()[2]:
            warn(prim, f"has no creases (the base mesh's {_base_topology()[2]} sharp edges are lost)")
        purpose = UsdGeom.Imageable(prim).ComputePurpose()
        if purpose != UsdGeom.Tokens.guide:
            warn(prim, f"purpose is {purpose}, not guide: viewers and renderers would show the control cage")
    renders = [p for p, r in roles.items() if r == "render"]
    # A layer may hold the render mesh alone (the eyes layer's stitched skin): lost only with the schema.
    lost = [p for p in renders if not p.HasAPI(schema.FACE_MESH_API)]
    if lost and "control" not in roles.values():
        warn(lost[0], "no Loop control mesh beside it (usdface's /Face/Skin/Control, purpose guide, is lost; "
                         "Blender imports guide meshes only with import_guide)")

    def lafortune(mat) -> bool:
        out = mat.GetSurfaceOutput(material.RENDER_CONTEXT)
        if not out or not out.HasConnectedSource():
            return False
        src = out.GetConnectedSource()[0]
        shader = UsdShade.Shader(src.GetPrim())
        return bool(shader) and shader.GetSourceAssetSubIdentifier(material.SOURCE_TYPE) == material.SUB_IDENTIFIER

    for prim in renders:
        bound = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial(material.RENDER_CONTEXT)[0]
        if bound and not lafortune(bound):
            warn(prim, f"its material {bound.GetPath()} has no {material.SUB_IDENTIFIER} shader in the "
                       f"'{material.RENDER_CONTEXT}' render context (outputs:{material.RENDER_CONTEXT}:surface): "
                       f"usdface would render the preview surface, not the measured skin")
    # one face, one unit: a render or proxy mesh far from its control mesh's size is in other units
    controls = [sizes[p] for p, r in roles.items() if r == "control" and sizes.get(p)]
    for prim, role in roles.items():
        if role != "control" and controls and sizes.get(prim):
            ratio = sizes[prim] / controls[0]
            if not 0.5 <= ratio <= 2.0:
                warn(prim, f"is {ratio:.3g} times the size of the control mesh: one of them is in other units")
    return problems


def mesh_problems(mesh) -> list[Problem]:
    """A mesh's problems: polygons (every mesh: counts of at least 3 that add up to the indices,
    indices in range, finite points at every time sample, each sample as long as the first) and,
    for Loop and FaceMeshAPI meshes, triangles, manifold topology, sharp edges and the face structure."""
    from pxr import Sdf, UsdGeom

    from usdface.geometry import loop
    from usdface.usd import mesh as usdmesh
    from usdface.usd import schema

    prim = mesh.GetPrim()
    where = str(prim.GetPath())
    try:
        points, counts, indices = usdmesh.read_polygons(mesh)
        attr = mesh.GetPointsAttr()
        for t in attr.GetTimeSamples():
            value = usdmesh.authored_value(attr, t)
            if value is not None:
                usdmesh.check_points(value, len(points), where, when=f" at time {t:g}")
    except UsdFaceError as exc:
        if "has no points or faces" in exc.message:
            # an over that authors no topology (or an empty plain mesh) has nothing to check; a control mesh
            # (Loop, FaceMeshAPI) without points or faces, or points without faces (or the reverse), is broken
            lens = {a: len(prim.GetAttribute(a).Get() or []) for a in ("points", "faceVertexCounts",
                                                                       "faceVertexIndices")
                    if prim.GetAttribute(a).HasAuthoredValue()}
            control = prim.HasAPI(schema.FACE_MESH_API) or mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.loop
            defined = prim.GetSpecifier() == Sdf.SpecifierDef  # an over may author some of a mesh, not all
            if control and defined:
                return [Problem(ERROR, where, "a control mesh (Loop subdivision or FaceMeshAPI) with no points or "
                                "faces")]
            if defined and any(lens.values()):
                return [Problem(ERROR, where, "authors " + ", ".join(f"{n} {a}" for a, n in lens.items())
                                + ": a mesh needs points, faceVertexCounts and faceVertexIndices")]
            return []
        return [Problem(ERROR, where, exc.message)]
    problems = []
    is_loop = mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.loop
    if not (is_loop or prim.HasAPI(schema.FACE_MESH_API)):
        return problems
    try:
        points, faces, _, _ = usdmesh.read_mesh_arrays(mesh)
        sharp = usdmesh.read_sharp_edges(mesh) if is_loop else np.zeros((0, 2), np.int64)
        loop.vertex_classes(faces, len(points), sharp)
        structure = usdmesh.read_face_structure(prim)
    except UsdFaceError as exc:
        return problems + [Problem(ERROR, where, exc.message)]
    if structure is None:
        return problems
    features, pairs = structure
    idx = np.array(list(features.values()), np.int64)
    if len(idx) and (idx.min() < 0 or idx.max() >= len(points)):
        problems.append(Problem(ERROR, where, f"feature indices outside 0..{len(points) - 1}"))
    if len(set(idx.tolist())) != len(idx):
        problems.append(Problem(ERROR, where, "two features share a vertex"))
    if len(pairs) and (pairs.min() < 0 or pairs.max() >= len(points)):
        problems.append(Problem(ERROR, where, f"lip pairs outside 0..{len(points) - 1}"))
    role = prim.GetAttribute("usdface:meshRole").Get()
    if role == "control" and not is_loop:
        problems.append(Problem(ERROR, where, "a FaceMeshAPI control mesh must have subdivisionScheme = loop"))
    return problems


def check_stage(stage) -> list[Problem]:
    """All problems of a stage: UsdValidation's and usdface's."""
    from usdface.usd import reading

    problems = []
    for check in (usd_validation, usdface_checks):
        try:
            with reading.guarded(None, f"{check.__name__} could not read the stage") as notes:
                problems += check(stage)
            problems += [Problem(INFO, "stage", f"USD: {n}", check.__name__) for n in dict.fromkeys(notes)]
        except UsdFaceError as exc:  # a value USD cannot convert (metadata of the wrong type)
            problems.append(Problem(ERROR, "stage", exc.message))
    return problems


def check_file(path: str | os.PathLike) -> list[Problem]:
    """Open a USD file and return all its problems: composition errors (missing, cyclic or self
    sublayers), values of the wrong type, USD's warnings, UsdValidation's and usdface's findings.

    Raises UsdFaceError if the file (or a layer it uses) cannot be read at all (a parse error, a
    truncated or corrupt crate file).
    """
    from usdface.usd import reading

    stage, findings = reading.open_checked(path)
    problems = [Problem(f.severity, f.where, f.message, "USD") for f in findings]
    kinds = {f.kind for f in findings}
    # The validators that say again what opening the file found.
    repeats = {"usdValidation:CompositionErrorTest"} if "composition" in kinds else set()
    repeats |= {"usdValidation:AttributeTypeMismatch"} if "type" in kinds else set()
    return problems + [p for p in check_stage(stage) if p.source not in repeats]
