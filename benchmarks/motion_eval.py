"""Marker-driven deformation against ground truth (issue 11, "Show: against ground truth", retargeting).

At the array level (no motion stage): the simulator's take (usdface.simulators.motion.simulate_motion, an
unseen seed) is stabilised on its stabilisers (usdface.motion.register.stabilise), its rest frame aligned
to the rest face by the similarity from the mapped features (align_to_face), the markers projected onto
the face (project_to_surface): sample points p_j and displacements P_t. The rest face is the sample
subject's fitted, stitched skin (``usdface build sample -o DIR --only eyes``: DIR/eyes.usdc's
/Face/Skin/Mesh with its features, lip pairs and taper).

Ground truth per vertex: the face is registered rigidly to the rest truth surface (ICP from the features'
similarity); each evaluated vertex's closest point on the truth (triangle + barycentrics) is carried to
the frame's true surface (head frame: the head motion is not in it). Error = |deformed vertex - true
point|, over the simulator's face region (``in_region``) less the vertices within ``--margin`` mm of the
lid margins (taper 0) and of the lip line (cheilion - stomion - cheilion).

Compared on one take, for r in --radii: the paper's clamped inverse (M = 1.5), no inverse (q = p), the
unclamped inverse (M = inf), and scipy's RBFInterpolator (thin-plate spline) on the sample points'
displacements (no r). Measures: per-frame vertex RMS (its RMS and p95 over frames), p95 of the per-vertex
errors, the markers' residual |A q_t - p_t| (how far the surface is from the markers), triangle flips
against rest, the largest change of the angle between neighbouring faces' normals against rest.

Retargeting: a take on subject A (the demo face) played on subject B (``--face-b``, built with
``--set subject.seed=B --set capture.seed=B``) against B's true expression (simulate_motion with the same
take seed, so the same expression weights, and ``subject_seed=B``): displacements carried in local
surface frames through the fitted meshes' common topology (usdface.motion.retarget.retarget) vs plain
similarity scaling (retarget_similarity).

    usdface build sample -o /tmp/eval_demo --only eyes
    usdface build sample -o /tmp/eval_b --only eyes --set subject.seed=11 --set capture.seed=11
    PYTHONPATH=. python benchmarks/motion_eval.py --face /tmp/eval_demo --face-b /tmp/eval_b --subject-b 11
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial import cKDTree

from usdface.motion import deform, register, retarget as rt

METHODS = ("clamped", "none", "unclamped", "rbf")


# --------------------------------------------------------------------------- inputs

def read_face(directory):
    """The rest face of ``DIR/eyes.usdc`` (stitched skin) and ``DIR/geometry.usdc`` (fitted mesh, for the
    correspondence between faces): dict points (V,3), faces (T,3), features {name: vertex}, pairs (P,2),
    taper (V,), from_face (V,) fitted-mesh vertex or -1, fit_points (N,3), fit_faces."""
    from pxr import Usd, UsdGeom

    from usdface.usd import mesh as um

    stage = Usd.Stage.Open(f"{directory}/eyes.usdc")  # held: a prim needs its stage alive
    prim = stage.GetPrimAtPath("/Face/Skin/Mesh")
    points, faces, _, _ = um.read_mesh_arrays(UsdGeom.Mesh(prim))
    features, pairs = um.read_face_structure(prim)
    api = UsdGeom.PrimvarsAPI(prim)
    taper = np.asarray(api.GetPrimvar("taper").Get(), np.float64)
    fit_stage = Usd.Stage.Open(f"{directory}/geometry.usdc")
    fit = fit_stage.GetPrimAtPath("/Face/Skin/Mesh")
    fp, ff, _, _ = um.read_mesh_arrays(UsdGeom.Mesh(fit))
    return dict(points=points, faces=faces, features=features, pairs=pairs, taper=taper, fit_points=fp,
                fit_faces=ff)


def truth_face(sim):
    """The truth subject's own face-region surface as a rest face (the fast test's stand-in): the face is
    the truth, so the correspondence is the identity. Features: the nearest truth vertex of each."""
    subj = sim["subject"]
    pts = sim["truth_points"][0].astype(np.float64)   # frame 0 is the neutral rest frame
    tree = cKDTree(pts)
    feats = {k: int(tree.query(v)[1]) for k, v in subj.features.items()}
    return dict(points=pts, faces=np.asarray(sim["face_triangles"]), features=feats,
                pairs=np.zeros((0, 2), np.int64), taper=None)


def _segment_distance(p, a, b):
    ab = b - a
    s = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def rigid_icp(src, dst_points, dst_faces, init, iterations=20, trim=0.9):
    """Rigid T (4,4) with T src ~ the surface (dst_points, dst_faces): trimmed point-to-closest-point ICP
    from ``init`` (4,4)."""
    from usdface.geometry.query import closest_points

    T = np.array(init, float)
    for _ in range(iterations):
        x = src @ T[:3, :3].T + T[:3, 3]
        d, _, _, near = closest_points(x, dst_points, dst_faces)
        keep = d <= np.quantile(d, trim)
        R, t = register._weighted_kabsch(src[keep], near[keep][None], np.ones((1, keep.sum())))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R[0], t[0]
    return T


def prepare(face, sim, margin=3.0, stride_frames=None):
    """Registration of the take to the face and the ground truth on it.

    Returns dict: samples (S,3) p_j, P (G,S,3) sample displacements (face frame, NaN gaps) at the truth
    frames, sides (S,), vertex_sides (V,), eval (E,) evaluated vertices, truth (G,E,3) their true
    positions (face frame), truth_rest (E,3), proj_mm (S,), stab_rms (F,), face_from_head (4,4),
    align (s, R, t)."""
    from usdface.geometry.query import closest_points

    subj = sim["subject"]
    names = sim["names"]
    idx = {n: i for i, n in enumerate(names)}
    stab_i = [idx[n] for n in sim["map"]["stabilise"]]
    face_i = np.array([i for i, n in enumerate(names) if n not in set(sim["map"]["stabilise"])])
    obs = sim["markers"].astype(np.float64)
    rest_frame = int(sim["map"]["rest_frame"])
    # 1. remove the rigid head motion (rest: the rest frame's stabilisers)
    T, stab_rms = register.stabilise(obs[:, stab_i], obs[rest_frame, stab_i])
    Tinv = np.linalg.inv(T)
    m = np.einsum("fij,fmj->fmi", Tinv[:, :3, :3], obs[:, face_i]) + Tinv[:, None, :3, 3]
    # 2. the rest markers to the face: the similarity from the mapped features
    feat_m = sim["map"]["features"]
    local = {n: k for k, n in enumerate(np.asarray(names)[face_i])}
    fk = [k for k in feat_m if k in face["features"]]
    s, R, t = register.align_to_face(m[rest_frame], (np.array([local[feat_m[k]] for k in fk]),
                                                      face["points"][[face["features"][k] for k in fk]]))
    rest_on_face = s * m[rest_frame] @ R.T + t
    samples, proj, _, _ = register.project_to_surface(rest_on_face, face["points"], face["faces"])
    P = s * (m - m[rest_frame]) @ R.T                         # (F, S, 3) displacements in the face frame
    # 3. the face to the truth (head frame): features' similarity, then rigid ICP on the face region
    V = face["points"]
    tp = sim["truth_points"][0].astype(np.float64)     # the rest truth (frame 0: neutral)
    tf = np.asarray(sim["face_triangles"])
    if face.get("taper") is None:
        head_from_face = np.eye(4)
    else:
        tk = [k for k in face["features"] if k in subj.features]
        s0, R0, t0 = register.align_to_face(V[[face["features"][k] for k in tk]],
                                            (np.arange(len(tk)), np.array([subj.features[k] for k in tk])))
        init = np.eye(4)
        init[:3, :3], init[:3, 3] = R0, t0
        d0, *_ = closest_points(V @ R0.T + t0, tp, tf)
        head_from_face = rigid_icp(V[d0 < 5.0], tp, tf, init)
    face_from_head = np.linalg.inv(head_from_face)
    Vh = V @ head_from_face[:3, :3].T + head_from_face[:3, 3]
    d, tri, bary, _ = closest_points(Vh, tp, tf)
    ok = (d < 2.0) & sim["in_region"][tf[tri]].all(axis=1)
    ok &= np.bincount(np.asarray(face["faces"]).ravel(), minlength=len(V)) > 0   # on the surface (a triangle's)
    # away from the lid margins (taper 0; for the truth face: the eyeballs' lids) and the lip line
    f = subj.features
    lip = np.minimum(_segment_distance(Vh, f["cheilion_r"], f["stomion"]),
                     _segment_distance(Vh, f["stomion"], f["cheilion_l"]))
    ok &= lip > margin
    if face.get("taper") is not None:
        margins = V[face["taper"] <= 0.0]
        ok &= cKDTree(margins).query(V)[0] > margin
    lids = np.zeros(len(V), bool)
    for e in subj.eyes.values():
        lids |= np.linalg.norm(Vh - e["center"], axis=1) < e["radius"] + 5.0
    if face.get("taper") is None:                # no taper map: the lids over the eyeballs out (blinks fold them)
        ok &= ~lids
    ev = np.flatnonzero(ok)
    rows, w = tf[tri[ev]], bary[ev]
    frames = sim["truth_frames"]
    truth_h = np.einsum("ek,gekj->gej", w, sim["truth_points"][:, rows].astype(np.float64))
    truth = truth_h @ face_from_head[:3, :3].T + face_from_head[:3, 3]
    # the stage's rule: codes with strengths (the exclusion fades out at the regions' edges)
    sides = deform.side_tags(V, face["features"], face["pairs"], query=samples, faces=face["faces"], strength=True)
    vsides = deform.side_tags(V, face["features"], face["pairs"], faces=face["faces"], strength=True)
    return dict(samples=samples, P=P[frames], P_all=P, sides=sides, vertex_sides=vsides, eval=ev,
                truth=truth, truth_rest=truth[0], proj_mm=proj, stab_rms=stab_rms, align=(s, R, t),
                face_from_head=face_from_head, lids=lids[ev], frames=frames)


# --------------------------------------------------------------------------- methods

def deform_paper(face, prep, radius, M):
    """Vertex displacements (G,V,3) by the paper's weights and A^-1 clamped at M (0: no inverse, q = p),
    and the marker residual (G,S) |A q_t - p_t| (NaN at gaps)."""
    S = len(prep["samples"])
    W = deform.control_weights(face["points"], prep["samples"], radius, prep["vertex_sides"], prep["sides"],
                               face.get("taper"))
    A = deform.sample_matrix(prep["samples"], radius, prep["sides"])
    Ainv = np.eye(S) if M == 0 else deform.clamped_inverse(A, M)
    # q = p (M = 0) still fills gaps by the clamped fill of the present samples, as the stage would
    d = deform.Deformer(W, Ainv, A=A, M=M if M else 1.5)
    P = prep["P"].astype(np.float32)
    D = d.displace(P)
    Q = d.controls(P).reshape(S, len(P), 3).transpose(1, 0, 2)
    surf = np.einsum("kj,gjc->gkc", A, Q)
    resid = np.linalg.norm(surf - P, axis=2)
    return D, resid, np.linalg.svd(A, compute_uv=False)


def deform_rbf(face, prep, vertices=None):
    """Vertex displacements (G,V',3) of scipy's thin-plate RBFInterpolator through the present samples'
    displacements, one interpolator per gap pattern (frames batched as (S, 3G) values)."""
    from scipy.interpolate import RBFInterpolator

    V = face["points"] if vertices is None else face["points"][vertices]
    P = prep["P"]
    G, S, _ = P.shape
    present = np.isfinite(P).all(axis=2)
    out = np.empty((G, len(V), 3), np.float32)
    keys, inv = np.unique(present, axis=0, return_inverse=True)
    for k, pat in enumerate(keys):                # a loop over gap patterns
        fr = np.flatnonzero(inv.ravel() == k)
        vals = P[fr][:, pat].transpose(1, 0, 2).reshape(pat.sum(), -1)
        f = RBFInterpolator(prep["samples"][pat], vals, kernel="thin_plate_spline")
        out[fr] = f(V).reshape(len(V), len(fr), 3).transpose(1, 0, 2)
    return out


# --------------------------------------------------------------------------- measures

def _face_normals(X, F):
    n = np.cross(X[..., F[:, 1], :] - X[..., F[:, 0], :], X[..., F[:, 2], :] - X[..., F[:, 0], :])
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300)


def _adjacent_faces(F):
    """(E, 2) pairs of triangles sharing an edge (interior edges)."""
    e = np.sort(np.r_[F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], axis=1)
    tri = np.tile(np.arange(len(F)), 3)
    key = e[:, 0] * (F.max() + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    k, t = key[order], tri[order]
    same = np.flatnonzero(k[1:] == k[:-1])
    return np.stack([t[same], t[same + 1]], axis=1)


def measure(face, prep, D, chunk=32):
    """Errors and smoothness of vertex displacements D (G,V,3) (or (G,E,3) on the evaluated vertices).

    Returns dict: rms (G,) per-frame vertex RMS (mm), vertex_p95 (p95 of all vertex-frame errors),
    nolid_rms (G,) the same without the lids over the eyeballs, flips (G,) triangles (among those of
    evaluated vertices) whose normal turned over against rest, dihedral (G,) the largest change (degrees)
    of the angle between neighbouring faces' normals against rest."""
    ev = prep["eval"]
    V = face["points"]
    full = D.shape[1] == len(V)
    De = D[:, ev] if full else D
    err = np.linalg.norm(V[ev] + De - prep["truth"], axis=2)             # (G, E)
    out = dict(rms=np.sqrt((err ** 2).mean(1)), vertex_p95=float(np.percentile(err, 95)),
               nolid_rms=np.sqrt((err[:, ~prep["lids"]] ** 2).mean(1)),
               disp_rms=np.sqrt((np.linalg.norm(De - (prep["truth"] - prep["truth_rest"]), axis=2) ** 2).mean(1)))
    F = face["faces"]
    inside = np.zeros(len(V), bool)
    inside[ev] = True
    tris = F[inside[F].all(1)]
    adj = _adjacent_faces(tris)
    n0 = _face_normals(V, tris)
    a0 = np.arccos(np.clip((n0[adj[:, 0]] * n0[adj[:, 1]]).sum(1), -1, 1))
    flips, dih = [], []
    if not full:                                 # scatter the evaluated vertices' displacements
        X = np.zeros((chunk, len(V), 3))
    for g0 in range(0, len(D), chunk):           # chunks of frames
        if full:
            X = V + D[g0:g0 + chunk]
        else:
            X = np.broadcast_to(V, (min(chunk, len(D) - g0),) + V.shape).copy()
            X[:, ev] += D[g0:g0 + chunk]
        n = _face_normals(X, tris)
        flips.append(((n * n0).sum(-1) < 0).sum(1))
        a = np.arccos(np.clip((n[:, adj[:, 0]] * n[:, adj[:, 1]]).sum(-1), -1, 1))
        dih.append(np.degrees(np.abs(a - a0)).max(1))
    out["flips"] = np.concatenate(flips)
    out["dihedral"] = np.concatenate(dih)
    return out


def summary(m, resid=None):
    """One row of figures: frame-RMS RMS / p95 over frames, vertex p95, no-lid RMS, displacement RMS,
    residual RMS / max, flips total, largest dihedral change (max over frames, and p95)."""
    row = dict(rms=float(np.sqrt((m["rms"] ** 2).mean())), p95=float(np.percentile(m["rms"], 95)),
               vp95=m["vertex_p95"], nolid=float(np.sqrt((m["nolid_rms"] ** 2).mean())),
               disp=float(np.sqrt((m["disp_rms"] ** 2).mean())), flips=int(m["flips"].sum()),
               dih_max=float(m["dihedral"].max()), dih_p95=float(np.percentile(m["dihedral"], 95)))
    if resid is not None:
        r = resid[np.isfinite(resid)]
        row.update(res_rms=float(np.sqrt((r ** 2).mean())), res_max=float(r.max()))
    return row


def compare(face, prep, radii=(15.0, 20.0, 25.0, 30.0, 40.0), M=1.5, log=print):
    """Every method on one take: {(method, r): row}; rbf under r = None."""
    rows = {}
    for r in radii:
        for name, m in (("clamped", M), ("none", 0), ("unclamped", np.inf)):
            t = time.perf_counter()
            D, resid, sv = deform_paper(face, prep, r, m)
            rows[(name, r)] = summary(measure(face, prep, D), resid)
            rows[(name, r)]["sv_min"] = float(sv.min())
            log(f"r {r:4.0f} {name:9s} {fmt(rows[(name, r)])} ({time.perf_counter() - t:.1f} s)")
    D = deform_rbf(face, prep, prep["eval"])
    rows[("rbf", None)] = summary(measure(face, prep, D), np.zeros(1))
    log(f"rbf            {fmt(rows[('rbf', None)])}")
    return rows


def fmt(row):
    s = (f"rms {row['rms']:.3f} p95 {row['p95']:.3f} vp95 {row['vp95']:.3f} nolid {row['nolid']:.3f} "
         f"disp {row['disp']:.3f} flips {row['flips']} dih {row['dih_max']:.1f}/{row['dih_p95']:.1f}")
    if "res_rms" in row:
        s += f" res {row['res_rms']:.3f}/{row['res_max']:.3f}"
    return s


# --------------------------------------------------------------------------- retargeting

def retarget_eval(face_a, face_b, sim_a, sim_b, radius, M=1.5, margin=3.0):
    """Error on B of A's take played on B: frames in local surface frames vs similarity scaling.

    Correspondence A -> B: each sample point's closest point on A's fitted mesh (triangle, barycentrics),
    the same triangle and barycentrics on B's fitted mesh (the same topology), then onto B's skin."""
    pa = prepare(face_a, sim_a, margin)
    pb = prepare(face_b, sim_b, margin)           # B's truth and registration (its own markers unused)
    from usdface.geometry.query import closest_points

    _, tri, bary, _ = closest_points(pa["samples"], face_a["fit_points"], face_a["fit_faces"])
    pts_b = np.einsum("sk,skj->sj", bary, face_b["fit_points"][face_b["fit_faces"][tri]])
    samples_b, _, _, _ = register.project_to_surface(pts_b, face_b["points"], face_b["faces"])
    Fa = rt.surface_frames(face_a["fit_points"], face_a["fit_faces"], tri)
    Fb = rt.surface_frames(face_b["fit_points"], face_b["fit_faces"], tri)
    ka = [k for k in face_a["features"] if k in face_b["features"]]
    s, R, _ = register.align_to_face(face_a["points"][[face_a["features"][k] for k in ka]],
                                     (np.arange(len(ka)), face_b["points"][[face_b["features"][k] for k in ka]]))
    out = {}
    base = dict(pb, samples=samples_b,
                sides=deform.side_tags(face_b["points"], face_b["features"], face_b["pairs"], query=samples_b,
                                       faces=face_b["faces"], strength=True))
    for name, P in (("frames", rt.retarget(pa["P"], Fa, Fb)), ("similarity", rt.retarget_similarity(pa["P"], s, R)),
                    ("B's own markers", None)):
        prep = pb if P is None else dict(base, P=P)
        D, resid, _ = deform_paper(face_b, prep, radius, M)
        out[name] = summary(measure(face_b, prep, D), resid)
    return out, s


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--face", default="/tmp/eval_demo")
    ap.add_argument("--face-b", default="/tmp/eval_b")
    ap.add_argument("--subject-a", type=int, default=0, help="the subject seed of --face (the sample's: 0)")
    ap.add_argument("--subject-b", type=int, default=11)
    ap.add_argument("--seed", type=int, default=7, help="take seed (unseen)")
    ap.add_argument("--frames", type=int, default=900)
    ap.add_argument("--stride", type=int, default=3, help="evaluate every this many frames")
    ap.add_argument("--radii", default="15,20,25,30,40")
    ap.add_argument("--radius-b", type=float, default=None, help="r for retargeting (default: the chosen r)")
    ap.add_argument("--margin", type=float, default=3.0)
    args = ap.parse_args()
    from usdface.simulators.motion import simulate_motion

    t0 = time.perf_counter()
    face = read_face(args.face)
    sim = simulate_motion(args.seed, args.frames, 60.0, subject_seed=args.subject_a, truth_stride=args.stride)
    prep = prepare(face, sim, args.margin)
    g = np.isfinite(sim["markers"]).all(2)
    print(f"take seed {args.seed}: {sim['markers'].shape[1]} markers ({len(prep['samples'])} face), "
          f"{args.frames} frames, {len(prep['frames'])} evaluated, gaps {100 * (1 - g.mean()):.1f} % of samples; "
          f"face {len(face['points'])} vertices, {len(prep['eval'])} evaluated; projection "
          f"{np.median(prep['proj_mm']):.2f}/{prep['proj_mm'].max():.2f} mm median/max; stabiliser RMS "
          f"{np.median(prep['stab_rms']):.3f} mm; rest floor "
          f"{np.sqrt((np.linalg.norm(face['points'][prep['eval']] - prep['truth_rest'], axis=1) ** 2).mean()):.3f} mm; "
          f"truth displacement RMS {np.sqrt((np.linalg.norm(prep['truth'] - prep['truth_rest'], axis=2) ** 2).mean()):.3f} mm")
    radii = [float(x) for x in args.radii.split(",")]
    rows = compare(face, prep, radii)
    best = min(radii, key=lambda r: rows[("clamped", r)]["rms"])
    print(f"lowest clamped error at r = {best:g} mm")
    # diagnostic: the same without the above/below rule (where its region ends, a hard cut)
    D, resid, _ = deform_paper(face, dict(prep, vertex_sides=None, sides=None), best, 1.5)
    print(f"r {best:4.0f} clamped, no side rule {fmt(summary(measure(face, prep, D), resid))}")
    # and with the paper's hard rule (no fading at the tagged regions' edges)
    D, resid, _ = deform_paper(face, dict(prep, vertex_sides=prep["vertex_sides"][0], sides=prep["sides"][0]),
                               best, 1.5)
    print(f"r {best:4.0f} clamped, hard side rule {fmt(summary(measure(face, prep, D), resid))}")
    rb = args.radius_b or best
    face_b = read_face(args.face_b)
    sim_a = sim
    sim_b = simulate_motion(args.seed, args.frames, 60.0, subject_seed=args.subject_b, truth_stride=args.stride)
    assert np.array_equal(sim_a["weights"], sim_b["weights"])
    res, s = retarget_eval(face, face_b, sim_a, sim_b, rb, margin=args.margin)
    print(f"retargeting subject {args.subject_a} -> {args.subject_b} (r {rb:g}, similarity scale {s:.4f}):")
    for k, v in res.items():
        print(f"  {k:16s} {fmt(v)}")
    print(f"total {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
