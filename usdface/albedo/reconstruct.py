"""The albedo map from calibrated photographs (paper section 5.1), on arrays: the steps in order.

:func:`calibrate_photos` turns 8-bit photographs into calibrated linear ones: the inverse
response (Debevec-Malik from a bracket, :mod:`usdface.albedo.calibrate`), the flat field from the
white card (its photograph divided by the irradiance the lights predict on it) and one gain per
photograph from the reference sample (its known reflectance under the predicted irradiance: the
camera's absolute scale and the lights' drift between photographs).

:func:`albedo_map` maps every texel of the skin's chart into every photograph
(:func:`usdface.albedo.reverse.photo_reflectance`: jittered samples over the texel, visibility
classes by rays, radiance over irradiance), merges the per-photograph maps with the weight
``(cos theta_i cos theta_e - c)^p`` (:mod:`usdface.albedo.merge`), fills the texels no photograph
saw (:mod:`usdface.albedo.fill`) and derives the specular scale map (:mod:`usdface.albedo.specular`).

Every step can be switched off (:class:`Steps`), for the measurement that each one matters
(``benchmarks/albedo.py``): without visibility classes every front-facing texel inside the image
is used; with a uniform weight every usable texel counts the same; without a flat field or a
response the photographs are used as they are (codes / 255 for no response).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdface.albedo import calibrate, fill, lighting, merge, reverse, specular
from usdface.errors import UsdFaceError


#: The largest diffuse reflectance taken as a measurement (skin is below 0.7; white paper 0.9).
MAX_REFLECTANCE = 1.0


@dataclass(frozen=True)
class Steps:
    """Which of the paper's steps run (all by default)."""

    visibility: bool = True
    weights: bool = True
    flat_field: bool = True
    response: bool = True
    reference: bool = True
    fill_holes: bool = True


@dataclass
class Calibration:
    """What :func:`calibrate_photos` measured.

    response : (256, 3) inverse response (relative linear exposure per code, 1 at code 128), or None
    flat : (H, W, 3) flat field (1 at the image centre), or None
    gains : (N, 3) per-photograph gains (reflectance = gain * linear / irradiance)
    reference_linear : (N, 3) the reference sample's linear value in each photograph (None without one)
    linear : N (H, W, 3) float32 photographs linearised and flat-fielded (what the reverse mapping reads)
    notes : list of str
    grey_scale : the response's correction from the grey scale (:func:`calibrate.grey_scale_correction`),
        when the rig has one (``response`` is then the corrected curve)
    """

    response: np.ndarray | None
    flat: np.ndarray | None
    gains: np.ndarray
    reference_linear: np.ndarray | None = None
    linear: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    grey_scale: calibrate.GreyScaleCorrection | None = None


def linearise_photo(image: np.ndarray, response: np.ndarray | None) -> np.ndarray:
    """(H, W, 3) float32 relative linear exposure of a photograph: 8-bit through the inverse response
    (codes / 255 without one); float images (linear EXR/TIFF) pass unchanged."""
    if image.dtype == np.uint8:
        if response is None:
            return image.astype(np.float32) / np.float32(255.0)
        return calibrate.linearise(image, response)
    return np.asarray(image, np.float32)


def _patch_readings(photos, response, camera, patches, flat=None, lights_name=None):
    """The patches (the reference sample first, then the grey scale) in every photograph, through ``response``
    but not the flat field (the correction is of the response's codes): (N, K, 3) mean linear values, (N, K, 3)
    whether usable (under 1 % of the pixels clipped at code 250 or more, the median code at least 8: above the
    noise) and (K, 3) the flat field's mean over each patch (1 without one)."""
    readings = np.zeros((len(photos), len(patches), 3))
    valid = np.zeros(readings.shape, bool)
    flat_at = np.ones((len(patches), 3))
    for k, pt in enumerate(patches):  # a loop over the few patches
        what = "reference_sample" if k == 0 else f"grey_scale[{k - 1}]"
        try:
            mask = lighting.patch_mask(camera, pt)
        except ValueError as exc:
            raise UsdFaceError(f"{what}: {exc}", lights_name or "lights.json") from None
        if not mask.any():
            raise UsdFaceError(f"{what}: its corners project outside the photographs (or to no whole pixel): check "
                               "them (camera frame, mm)", lights_name or "lights.json")
        if flat is not None:
            flat_at[k] = np.broadcast_to(np.asarray(flat, np.float64)[mask].reshape(int(mask.sum()), -1),
                                         (int(mask.sum()), 3)).mean(axis=0)
        for j, img in enumerate(photos):
            codes = np.asarray(img)[mask]
            readings[j, k] = linearise_photo(codes[None], response)[0].mean(axis=0)
            valid[j, k] = (np.mean(codes >= 250, axis=0) <= 0.01) & (np.median(codes, axis=0) >= 8)
    return readings, valid, flat_at


def calibrate_photos(photos, camera, rig, *, bracket=None, bracket_times=None, card=None, steps: Steps = Steps(),
                     names=None, seed: int = 0, bracket_name=None, smoothness: float = 10.0, lights_name=None,
                     card_name=None) -> Calibration:
    """Response, flat field and per-photograph gains.

    Parameters
    ----------
    photos : list of N (H, W, 3) uint8 (or float32 linear) photographs
    camera : :class:`usdface.io.capture.Camera`
    rig : :class:`usdface.io.lights.Rig` (lights; reference sample and white card when present)
    bracket : list of P (h, w, 3) uint8 exposures of one scene, optional; bracket_times : (P,) seconds
    card : (H, W, 3) the white card's photograph, optional
    names : N names for messages (the photographs' files); bracket_name : the bracket's (its first file)
    smoothness : Debevec-Malik's lambda (the response's second-derivative weight)
    lights_name, card_name : the files for messages

    Returns
    -------
    :class:`Calibration`
    """
    notes = []
    response = None
    if bracket is not None and steps.response:
        try:
            response = calibrate.recover_response(bracket, bracket_times, seed=seed, lam=smoothness)
        except ValueError as exc:  # not one scene, too few usable pixels, ...: the user's bracket
            raise UsdFaceError(f"the bracket cannot calibrate the camera's response: {exc}",
                               bracket_name or "the bracket") from None
        response = np.repeat(response, 3, axis=1)[:, :3] if response.shape[1] == 1 else response
    eight_bit = bool(photos) and all(np.asarray(img).dtype == np.uint8 for img in photos)
    # the grey scale and the reference sample: known reflectances at several codes, which correct the response
    # between them (a bracket's curve is a few per cent off there, measured: issue 27)
    use_grey = bool(rig.grey_scale) and rig.reference is not None and steps.reference and steps.response and eight_bit
    if bracket is None and steps.response and photos and np.asarray(photos[0]).dtype == np.uint8 and not use_grey:
        notes.append("no bracket: the photographs' codes are used as linear (give --bracket to measure the "
                     "camera's response)")

    def flat_and_linear(response):
        flat = None
        if card is not None and steps.flat_field and rig.card is not None:
            card_lin = linearise_photo(np.asarray(card), response)
            try:
                predicted, mask = lighting.plane_irradiance(camera, rig.card, rig.lights)
                flat = calibrate.flat_field(card_lin, predicted, mask=mask)
            except ValueError as exc:  # the card behind the camera, out of the frame, ...
                raise UsdFaceError(f"the white card's photograph cannot give the flat field ({exc}); check "
                                   "white_card in lights.json", card_name or "the card photograph") from None
        linear = []
        for img in photos:  # a loop over photographs: each linearised and flat-fielded once, here
            lin = linearise_photo(np.asarray(img), response)
            linear.append(calibrate.apply_flat_field(lin, flat) if flat is not None else lin)
        return flat, linear

    if card is not None and rig.card is None:
        notes.append("a white-card photograph but no white_card in lights.json: no flat field")
    n = len(photos)
    flat, linear = flat_and_linear(response)
    grey = None
    if use_grey:
        table = response if response is not None else np.repeat(np.arange(256.0)[:, None] / 255.0, 3, axis=1)
        patches = (rig.reference,) + tuple(rig.grey_scale)
        readings, valid, flat_at = _patch_readings(photos, table, camera, patches, flat, lights_name)
        rho = np.stack([np.asarray(pt.reflectance, np.float64).reshape(3) for pt in patches])
        e = np.stack([np.asarray(lighting.patch_irradiance(pt, rig.lights), np.float64).reshape(3) for pt in patches])
        e = e * flat_at  # what the camera records before the flat field: the vignetting is the patches' too
        try:
            grey = calibrate.grey_scale_correction(readings, valid, rho, e)
            response = calibrate.corrected_response(table, grey)
        except ValueError as exc:
            raise UsdFaceError(f"grey_scale: {exc}; check the patches' names and corners", lights_name
                               or "lights.json") from None
        flat, linear = flat_and_linear(response)
        what = "the response" if bracket is not None else "the codes taken as linear (no bracket)"
        notes.append(f"grey scale: {grey.patches} patches corrected {what} by up to "
                     f"{' / '.join(f'{100 * w:.1f}' for w in grey.worst)} % (R / G / B) between their codes")
    gains = np.ones((n, 3))
    ref_lin = None
    if rig.reference is not None and steps.reference:
        try:
            mask = lighting.patch_mask(camera, rig.reference)
        except ValueError as exc:
            raise UsdFaceError(f"reference_sample: {exc}", lights_name or "lights.json") from None
        if not mask.any():
            raise UsdFaceError("reference_sample: its corners project outside the photographs (or to no whole "
                               "pixel): check them (camera frame, mm)", lights_name or "lights.json")
        # per channel: the lights may be tinted, and the reverse mapping divides each channel by its own
        e_ref = np.asarray(lighting.patch_irradiance(rig.reference, rig.lights), np.float64).reshape(3)
        measured, clipped = [], []
        for img, lin in zip(photos, linear):
            img = np.asarray(img)
            measured.append(lin[mask].mean(axis=0))
            clipped.append(float(np.mean(np.any(img[mask] >= 250, axis=-1))) if img.dtype == np.uint8 else 0.0)
        ref_lin = np.asarray(measured, np.float64)
        gains = calibrate.reference_scale(ref_lin, rig.reference.reflectance, np.tile(e_ref, (n, 1)),
                                          clipped_fraction=np.asarray(clipped), names=names)
    elif rig.reference is None:
        notes.append("no reference_sample in lights.json: the albedo is relative (one unknown scale)")
    return Calibration(response, flat, gains, ref_lin, linear, notes, grey)


@dataclass
class AlbedoResult:
    """The maps (each ``size x size``; row 0 is v = 1) and what went into them.

    albedo : (S, S, 3) float32 linear reflectance (holes filled, a gutter outside the chart)
    specular : (S, S) float32 specular scale in [0, 1]
    confidence : (S, S) float32 the merge's sum of weights (0 where filled)
    count : (S, S) int32 photographs with a positive weight
    filled : (S, S) bool texels of the chart no photograph saw (filled from their surroundings)
    chart : (S, S) bool texels inside the UV chart
    per_photo : list of N (S, S, 3) float32 per-photograph reflectance maps (NaN where unusable), kept
        only with ``keep_photo_maps``; weights likewise (S, S)
    rays : int, rays traced; samples : int, texel samples mapped
    texel_mm : float, what a texel measures on the face (:func:`usdface.albedo.specular.texel_spacing`)
    """

    albedo: np.ndarray
    specular: np.ndarray
    confidence: np.ndarray
    count: np.ndarray
    filled: np.ndarray
    chart: np.ndarray
    per_photo: list
    weights: list
    rays: int
    samples: int
    texel_mm: float = 0.0


def albedo_map(photos_linear, face_to_cam, camera, rig, skin, occluders, *, size: int, gains=None,
               n_samples: int = 4, light_rays: int = 4, c: float = 0.2, p: float = 4.0, seed: int = 0,
               steps: Steps = Steps(), keep_photo_maps: bool = False, progress=None,
               shadow_occluders=None) -> AlbedoResult:
    """The merged albedo and specular maps of the skin's chart.

    Parameters
    ----------
    photos_linear : list of N (H, W, 3) float32 calibrated linear photographs (flat-fielded)
    face_to_cam : (N, 4, 4) face frame -> camera frame of each photograph
    camera : Camera; rig : Rig (its lights)
    skin : dict with ``points`` (V, 3), ``faces`` (F, 3), ``uv`` (K, 2), ``uv_indices`` (F, 3) or None,
        ``features`` (name -> vertex)
    occluders : (points (P, 3), faces (Q, 3)) everything that casts shadows or hides the skin, in the face
        frame (the skin itself, the eyeballs, the hat, grown to err on the large side)
    shadow_occluders : the same with the hat shrunk (what certainly shadows), or None: a light ``occluders``
        hides counts as dark only where these hide it too (:func:`usdface.albedo.reverse.photo_reflectance`)
    size : texels per side; gains : (N, 3) from :func:`calibrate_photos` (default 1)
    n_samples : jittered samples per texel; light_rays : points per light each texel's shadow rays test
        (shared among its samples; at least ``n_samples``, rounded up to a multiple of 4)
    c, p : the merge weight ``max(cos_i cos_e - c, 0)^p``
    progress : optional callable(k, n) after each photograph
    """
    from usdface.geometry.query import RayCaster

    n = len(photos_linear)
    gains = np.ones((n, 3)) if gains is None else np.asarray(gains, np.float64)
    samples = reverse.texel_samples(skin.uv, skin.uv_indices, skin.points, skin.faces, size,
                                    n_samples=n_samples, seed=seed)
    scene = RayCaster(*occluders)
    shadow_scene = RayCaster(*shadow_occluders) if shadow_occluders is not None else None
    m = len(samples.index)
    acc = merge.Accumulator(m)
    per_photo, weight_maps, rays = [], [], 0
    for k in range(n):
        pm = reverse.photo_reflectance(samples, photos_linear[k], gains[k], face_to_cam[k], camera, rig.lights,
                                       scene, light_rays=light_rays, visibility=steps.visibility,
                                       shadow_scene=shadow_scene, skin_faces=len(skin.faces))
        rays += int(pm.rays)
        # a diffuse reflectance outside [0, 1] is a measurement that failed (a sliver of a white plate, a
        # specular glint the polarisers let through, a misregistered edge): not used
        bad = ~np.all((pm.reflectance >= 0.0) & (pm.reflectance <= MAX_REFLECTANCE), axis=1)
        pm = pm._replace(reflectance=np.where(bad[:, None], np.nan, pm.reflectance), usable=pm.usable & ~bad)
        w = merge.merge_weights(pm.cos_i, pm.cos_e, pm.usable, c=c, p=p) if steps.weights else \
            pm.usable.astype(np.float64)
        acc.add(pm.reflectance, w)
        if keep_photo_maps:
            per_photo.append(_to_image(samples, pm.reflectance, size, np.nan))
            weight_maps.append(_to_image(samples, w, size, 0.0))
        if progress is not None:
            progress(k + 1, n)
    albedo_m, conf_m, count_m = acc.result()
    chart = np.zeros(size * size, bool)
    chart[samples.index] = True
    chart = chart.reshape(size, size)
    albedo = _to_image(samples, albedo_m, size, 0.0)
    confidence = _to_image(samples, conf_m, size, 0.0).astype(np.float32)
    count = _to_image(samples, count_m, size, 0).astype(np.int32)
    known = count > 0
    positions = _positions(samples, size)
    texel_mm = specular.texel_spacing(positions, chart)
    if steps.fill_holes:
        albedo, filled = fill.fill_holes(albedo, known, chart, texel_mm=texel_mm, seed=seed)
        albedo = np.clip(albedo, 0.0, MAX_REFLECTANCE)  # the thin plate may overshoot near dark brows
        filled &= chart  # the texels of the chart the fill made (the gutter outside is not flagged)
    else:
        filled = chart & ~known
    reverse.release_cache()
    spec = specular.specular_map(positions, chart, skin.points, skin.features,
                                 albedo=albedo, confidence=confidence)
    return AlbedoResult(albedo.astype(np.float32), spec.astype(np.float32), confidence, count, filled, chart,
                        per_photo, weight_maps, rays, int(samples.valid.sum()), texel_mm)


def _to_image(samples, values, size, fill_value):
    """Per-texel values (M, ...) -> a (size, size, ...) image (:func:`usdface.albedo.merge.scatter`)."""
    return merge.scatter(samples.index, values, size, fill=fill_value)


def _positions(samples, size):
    """(size, size, 3) mean sample position of each texel (0 outside the chart)."""
    valid = samples.valid[..., None]
    pos = (samples.positions * valid).sum(axis=0) / np.maximum(valid.sum(axis=0), 1)
    return _to_image(samples, pos, size, 0.0)
