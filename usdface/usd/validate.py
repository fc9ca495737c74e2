"""``usdface check``: UsdValidation with every registered validator, plus usdface's own checks.

All problems are collected (not only the first), each with a severity, the
prim it concerns and a message.
"""

from __future__ import annotations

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
    return problems


def mesh_problems(mesh) -> list[Problem]:
    """A mesh's problems: polygons (every mesh: counts of at least 3 that add up to the indices,
    indices in range, finite points at every time sample, each sample as long as the first) and,
    for Loop and FaceMeshAPI meshes, triangles, manifold topology, sharp edges and the face structure."""
    from pxr import UsdGeom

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
            return []  # an empty mesh (or an over that authors no topology): nothing to check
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
