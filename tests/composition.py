"""Compare a root whose heavy layers are behind a payload with the all-sublayer root of the same layers."""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd

from usdface.usd import stage as S


def composed_values(stage):
    """Every prim (type, specifier) and every attribute's default and time samples, relationship targets."""
    out = {}
    for prim in stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)):
        out[str(prim.GetPath())] = (str(prim.GetTypeName()), str(prim.GetSpecifier()))
        for attr in prim.GetAttributes():
            times = attr.GetTimeSamples()
            samples = [(t, attr.Get(t)) for t in times] or [(None, attr.Get())]
            out[str(attr.GetPath())] = [(t, np.asarray(v).tolist() if hasattr(v, "__len__") and
                                         not isinstance(v, str) else v) for t, v in samples]
        for rel in prim.GetRelationships():
            out[str(rel.GetPath())] = [str(t) for t in rel.GetTargets()]
    return out


def _all_sublayers(root_path, out_path):
    """The old root: the root's and the payload layer's sublayers, in order and with their offsets, all sublayers."""
    root = Sdf.Layer.FindOrOpen(str(root_path))
    payload = Sdf.Layer.FindOrOpen(str(root_path.with_name(S.payload_name(root_path))))
    old = Sdf.Layer.CreateNew(str(out_path))
    subs = [layer.ComputeAbsolutePath(s) for layer in (root, payload) for s in layer.subLayerPaths]
    offs = [root.subLayerOffsets[i] for i in range(len(root.subLayerPaths))] + \
        [payload.subLayerOffsets[i] for i in range(len(payload.subLayerPaths))]
    old.subLayerPaths = subs
    for i, o in enumerate(offs):
        old.subLayerOffsets[i] = o
    for key in ("timeCodesPerSecond", "startTimeCode", "endTimeCode", "metersPerUnit", "upAxis", "defaultPrim"):
        if root.pseudoRoot.HasInfo(key):
            old.pseudoRoot.SetInfo(key, root.pseudoRoot.GetInfo(key))
    old.Save()
    return out_path


def assert_same_composition(root_path, tmp_path):
    """The root with its payloads loaded composes every value as the all-sublayer root does (but /Face's
    model metadata)."""
    old = Usd.Stage.Open(str(_all_sublayers(root_path, tmp_path / "old_root.usda")))
    new = Usd.Stage.Open(str(root_path))
    a, b = composed_values(new), composed_values(old)
    assert a.keys() == b.keys()
    differ = [k for k in a if a[k] != b[k]]
    assert differ == [], differ[:5]
    assert (new.GetStartTimeCode(), new.GetEndTimeCode()) == (old.GetStartTimeCode(), old.GetEndTimeCode())
    return a
