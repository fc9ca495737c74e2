"""The Lafortune BRDF: a numpy reference for evaluation, importance sampling and pdf.

Lafortune, Foo, Torrance & Greenberg, "Non-linear approximation of reflectance
functions" (SIGGRAPH 1997), in the form the paper uses for skin::

    f(wi, wo) = rho_d / pi + sum_i max(0, Cx_i wi_x wo_x + Cy_i wi_y wo_y + Cz_i wi_z wo_z) ** n_i

with one set of ``Cx, Cy, Cz, n`` per lobe *and per colour channel*. The paper
splits the spatially varying part the same way this module does: the diffuse
reflectance ``rho_d`` comes from an albedo map and the lobes are scaled by a
scalar specular map.

Conventions (the same as Mitsuba's local shading frame):

- directions are unit (N, 3) arrays in the local frame, ``z`` is the normal;
- ``wi`` is the given direction (towards the viewer in a path tracer), ``wo``
  the sampled one (towards the light); both point away from the surface;
- with these conventions ``Cx = Cy = -1, Cz = 1`` is the mirror lobe
  (``C * wi`` is the mirror direction of ``wi``), ``Cx = Cy = +1`` retro-reflection;
- the BRDF is one-sided: it is 0 unless ``wi_z > 0`` and ``wo_z > 0``;
- ``evaluate`` returns f itself, without the cosine foreshortening factor.

Importance sampling mixes a cosine-weighted diffuse term with one cos^n lobe
per (lobe, channel) pair, each about its axis ``d = C * wi / |C * wi|`` with
density ``(n + 1) / (2 pi) cos^n(alpha)`` (alpha the angle between ``d`` and
``wo``). Mixture weights are the channel-averaged approximate albedos of the
components (:func:`mixture_weights`). Lobe samples that fall below the horizon
are rejected (``valid`` is False), so :func:`pdf` (0 below the horizon)
integrates over the hemisphere to the probability of a valid sample, as for
Mitsuba's rough BSDFs; :func:`sampling_density` is the same density without
that clamp and integrates to 1 over the sphere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdface.errors import UsdFaceError


@dataclass(frozen=True)
class LafortuneParams:
    """Parameters of a Lafortune BRDF with ``L`` lobes and three colour channels.

    Parameters
    ----------
    rho_d : (3,) float array
        Diffuse reflectance (the default when no albedo map is given).
    cx, cy, cz : (L, 3) float arrays
        Lobe coefficients, one row per lobe, one column per channel.
    n : (L, 3) float array
        Lobe exponents (> 0).
    """

    rho_d: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    cz: np.ndarray
    n: np.ndarray

    def __post_init__(self):
        rho_d = np.broadcast_to(np.asarray(self.rho_d, np.float64), (3,)).copy()
        arrays = [np.atleast_2d(np.asarray(getattr(self, k), np.float64)) for k in ("cx", "cy", "cz", "n")]
        lobes = max(a.shape[0] for a in arrays) if all(a.size for a in arrays) else 0
        try:
            cx, cy, cz, n = (np.broadcast_to(a, (lobes, 3)).copy() if lobes else np.zeros((0, 3))
                             for a in arrays)
        except ValueError:
            raise UsdFaceError("Lafortune lobe parameters cx, cy, cz, n must each be (L, 3) or (L, 1) "
                               f"arrays, got shapes {[a.shape for a in arrays]}") from None
        if np.any(n <= 0):
            raise UsdFaceError(f"Lafortune lobe exponents must be positive, got n = {n.tolist()}")
        for k, v in zip(("rho_d", "cx", "cy", "cz", "n"), (rho_d, cx, cy, cz, n)):
            v.setflags(write=False)
            object.__setattr__(self, k, v)

    @property
    def lobe_count(self) -> int:
        return self.cx.shape[0]

    @classmethod
    def single_lobe(cls, cxy, cz, n, rho_d=0.0):
        """One lobe with the same (isotropic) coefficients in all channels."""
        return cls(rho_d=rho_d, cx=[[cxy] * 3], cy=[[cxy] * 3], cz=[[cz] * 3], n=[[n] * 3])

    def scaled_lobes(self, scale) -> LafortuneParams:
        """The same BRDF with lobe ``i``'s value in channel ``c`` multiplied by ``scale[c]``.

        ``max(0, C.x)^n * s = max(0, (s^(1/n) C).x)^n``: only the coefficients change.
        """
        k = np.broadcast_to(np.asarray(scale, np.float64), (3,)) ** (1.0 / self.n)
        return LafortuneParams(self.rho_d, self.cx * k, self.cy * k, self.cz * k, self.n)


# ---------------------------------------------------------------------------------------------------
# Evaluation


def _inputs(params, wi, albedo, specular):
    wi = np.atleast_2d(np.asarray(wi, np.float64))
    n = wi.shape[0]
    rho = np.broadcast_to(params.rho_d if albedo is None else np.asarray(albedo, np.float64), (n, 3))
    spec = np.broadcast_to(np.asarray(specular, np.float64), (n,))
    return wi, rho, spec


def lobe_bases(params: LafortuneParams, wi) -> np.ndarray:
    """``C_i * wi`` per lobe and channel: (N, L, 3 channels, 3 xyz) array.

    A lobe's value at ``wo`` is ``max(0, dot(C_i * wi, wo)) ** n_i``.
    """
    wi = np.atleast_2d(np.asarray(wi, np.float64))
    c = np.stack([params.cx, params.cy, params.cz], axis=-1)  # (L, 3ch, 3xyz)
    return c[None] * wi[:, None, None, :]


def evaluate(params: LafortuneParams, wi, wo, albedo=None, specular=1.0) -> np.ndarray:
    """The BRDF value f(wi, wo) (no cosine factor).

    ``f = albedo / pi + specular * sum_i max(0, Cx_i wi_x wo_x + Cy_i wi_y wo_y + Cz_i wi_z wo_z) ** n_i``

    Parameters
    ----------
    params : LafortuneParams
    wi, wo : (N, 3) float arrays
        Unit directions in the local frame, both pointing away from the surface.
    albedo : (N, 3) or (3,) float array, optional
        Diffuse reflectance from the albedo map; replaces ``params.rho_d``.
    specular : (N,) float array or float
        Specular map value; scales every lobe.

    Returns
    -------
    (N, 3) float array
        Zero where either direction is below the horizon (one-sided).
    """
    wi, rho, spec = _inputs(params, wi, albedo, specular)
    wo = np.atleast_2d(np.asarray(wo, np.float64))
    base = np.einsum("nlcj,nj->nlc", lobe_bases(params, wi), wo)
    lobes = np.sum(np.maximum(base, 0.0) ** params.n[None], axis=1)
    f = rho / np.pi + spec[:, None] * lobes
    front = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    return np.where(front[:, None], f, 0.0)


# ---------------------------------------------------------------------------------------------------
# Importance sampling


def mixture_weights(params: LafortuneParams, wi, albedo=None, specular=1.0) -> np.ndarray:
    """Selection probabilities of the sampling components for the given ``wi``.

    Components: 0 is the cosine-weighted diffuse term, ``1 + 3 i + c`` the cos^n
    lobe of lobe ``i`` in channel ``c``. The weight of a component is its
    approximate directional albedo averaged over the three channels (a lobe
    only counts in its own channel, so it gets a third of it):

    - diffuse: ``mean_c rho_d[c]``;
    - lobe: ``specular * |C * wi| ** n * 2 pi / (n + 2) * h / 3`` where
      ``2 pi / (n + 2)`` is the cosine-weighted integral of a cos^n lobe about
      the normal and ``h = clip((d_z + s) / (1 + s), 0, 1)``, ``s = 1 / sqrt(n + 1)``
      (roughly the lobe's angular width), accounts for the lobe axis ``d`` tilting
      towards and below the horizon.

    If all weights are 0 (no diffuse term and no lobe above the horizon) the
    diffuse component gets weight 1 so that sampling stays defined.

    Returns
    -------
    (N, 1 + 3 L) float array, rows sum to 1
    """
    wi, rho, spec = _inputs(params, wi, albedo, specular)
    b = lobe_bases(params, wi)
    norm = np.linalg.norm(b, axis=-1)  # (N, L, 3)
    dz = b[..., 2] / np.where(norm > 0, norm, 1.0)
    s = 1.0 / np.sqrt(params.n + 1.0)
    h = np.clip((dz + s) / (1.0 + s), 0.0, 1.0)
    lobe = spec[:, None, None] * norm ** params.n * (2 * np.pi / (params.n + 2.0)) * h / 3.0
    w = np.concatenate([np.mean(rho, axis=1, keepdims=True), lobe.reshape(len(wi), -1)], axis=1)
    w = np.where((wi[:, 2] > 0)[:, None], w, 0.0)
    total = w.sum(axis=1, keepdims=True)
    w[:, 0] = np.where(total[:, 0] > 0, w[:, 0], 1.0)
    return w / w.sum(axis=1, keepdims=True)


def coordinate_system(d) -> tuple[np.ndarray, np.ndarray]:
    """Two tangents ``s, t`` completing unit vectors ``d`` (N, 3) to an orthonormal frame.

    Duff et al., "Building an orthonormal basis, revisited" (JCGT 2017): the
    construction Mitsuba's ``Frame3f`` uses, so that the plugin's samples match.
    """
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    sign = np.where(z >= 0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    s = np.stack([x * x * a * sign + 1.0, b * sign, -x * sign], axis=1)
    t = np.stack([b, sign + y * y * a, -y], axis=1)
    return s, t


def square_to_cosine_hemisphere(u) -> np.ndarray:
    """Shirley-Chiu concentric map of (N, 2) uniforms to cosine-weighted directions (as Mitsuba's warp)."""
    x, y = 2 * u[:, 0] - 1, 2 * u[:, 1] - 1
    q13 = np.abs(x) < np.abs(y)
    r = np.where(q13, y, x)
    rp = np.where(q13, x, y)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = np.where(r != 0, 0.25 * np.pi * rp / np.where(r != 0, r, 1.0), 0.0)
    phi = np.where(q13, 0.5 * np.pi - phi, phi)
    px, py = r * np.cos(phi), r * np.sin(phi)
    return np.stack([px, py, np.sqrt(np.maximum(0.0, 1 - px * px - py * py))], axis=1)


def sample(params: LafortuneParams, wi, sample1, sample2, albedo=None, specular=1.0):
    """Importance-sample ``wo`` for the given ``wi``.

    Parameters
    ----------
    wi : (N, 3) float array
    sample1 : (N,) float array in [0, 1)
        Chooses the component (:func:`mixture_weights`).
    sample2 : (N, 2) float array in [0, 1)
        Places the direction within the component.

    Returns
    -------
    wo : (N, 3) float array
    pdf : (N,) float array
        :func:`pdf` of ``wo`` (0 where not valid).
    valid : (N,) bool array
        False for rejected samples: below the horizon, or ``wi`` below it.
    """
    wi, rho, spec = _inputs(params, wi, albedo, specular)
    sample1 = np.asarray(sample1, np.float64)
    sample2 = np.atleast_2d(np.asarray(sample2, np.float64))
    w = mixture_weights(params, wi, rho, spec)
    k = np.minimum(np.sum(np.cumsum(w, axis=1)[:, :-1] <= sample1[:, None], axis=1), w.shape[1] - 1)

    wo = square_to_cosine_hemisphere(sample2)
    is_lobe = k > 0
    if np.any(is_lobe):
        lobe, ch = (k - 1) // 3, (k - 1) % 3
        rows = np.arange(len(wi))
        b = lobe_bases(params, wi)[rows, np.maximum(lobe, 0), ch]
        d = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-300)
        n = params.n[np.maximum(lobe, 0), ch]
        cos_a = sample2[:, 0] ** (1.0 / (n + 1.0))
        sin_a = np.sqrt(np.maximum(0.0, 1.0 - cos_a * cos_a))
        phi = 2 * np.pi * sample2[:, 1]
        s, t = coordinate_system(d)
        lobe_wo = (s * (sin_a * np.cos(phi))[:, None] + t * (sin_a * np.sin(phi))[:, None]
                   + d * cos_a[:, None])
        wo = np.where(is_lobe[:, None], lobe_wo, wo)
    valid = (wi[:, 2] > 0) & (wo[:, 2] > 0)
    return wo, np.where(valid, pdf(params, wi, wo, rho, spec), 0.0), valid


def sampling_density(params: LafortuneParams, wi, wo, albedo=None, specular=1.0) -> np.ndarray:
    """Density of :func:`sample`'s directions over the whole sphere, rejected ones included.

    ``p(wo) = w_0 max(0, wo_z) / pi + sum_k w_k (n_k + 1) / (2 pi) max(0, d_k . wo) ** n_k``

    with the weights ``w`` of :func:`mixture_weights`. Integrates to 1 over the sphere.

    Returns
    -------
    (N,) float array
    """
    wi, rho, spec = _inputs(params, wi, albedo, specular)
    wo = np.atleast_2d(np.asarray(wo, np.float64))
    w = mixture_weights(params, wi, rho, spec)
    b = lobe_bases(params, wi)
    d = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-300)
    cos_a = np.maximum(np.einsum("nlcj,nj->nlc", d, wo), 0.0)
    lobes = (params.n + 1.0) / (2 * np.pi) * cos_a ** params.n  # (N, L, 3)
    p = w[:, 0] * np.maximum(wo[:, 2], 0.0) / np.pi + np.sum(w[:, 1:] * lobes.reshape(len(wi), -1), axis=1)
    return np.where(wi[:, 2] > 0, p, 0.0)


def pdf(params: LafortuneParams, wi, wo, albedo=None, specular=1.0) -> np.ndarray:
    """Solid-angle density of :func:`sample` returning a valid ``wo``: :func:`sampling_density`, 0 below the horizon."""
    wo = np.atleast_2d(np.asarray(wo, np.float64))
    return np.where(wo[:, 2] > 0, sampling_density(params, wi, wo, albedo, specular), 0.0)


# ---------------------------------------------------------------------------------------------------
# Energy


def hemisphere_quadrature(n_theta=192, n_phi=384):
    """Directions and solid-angle weights for integrating over the upper hemisphere.

    Gauss-Legendre in ``cos(theta)`` on (0, 1), midpoint in ``phi``.

    Returns
    -------
    dirs : (n_theta * n_phi, 3) float array
    weights : (n_theta * n_phi,) float array, summing to 2 pi
    """
    x, wx = np.polynomial.legendre.leggauss(n_theta)
    mu, wmu = (x + 1) / 2, wx / 2
    phi = (np.arange(n_phi) + 0.5) * (2 * np.pi / n_phi)
    mu_g, phi_g = np.meshgrid(mu, phi, indexing="ij")
    sin = np.sqrt(1 - mu_g ** 2)
    dirs = np.stack([sin * np.cos(phi_g), sin * np.sin(phi_g), mu_g], axis=-1).reshape(-1, 3)
    weights = (wmu[:, None] * np.full(n_phi, 2 * np.pi / n_phi)[None]).ravel()
    return dirs, weights


def directional_albedo(params: LafortuneParams, wi, albedo=None, specular=1.0, quadrature=None) -> np.ndarray:
    """Directional albedo ``a(wi) = integral over the hemisphere of f(wi, wo) cos(theta_o) dwo``.

    The white-furnace quantity: an energy-conserving BRDF has ``a <= 1``.

    Parameters
    ----------
    wi : (N, 3) float array
    quadrature : (dirs, weights), optional
        Default :func:`hemisphere_quadrature`: for the skin fit and for single
        lobes up to n = 64 it agrees with a 4x finer grid to 1e-8.

    Returns
    -------
    (N, 3) float array
    """
    dirs, weights = quadrature if quadrature is not None else hemisphere_quadrature()
    wi, rho, spec = _inputs(params, wi, albedo, specular)
    out = np.empty((len(wi), 3))
    for j in range(len(wi)):  # one direction at a time keeps memory at (Q, 3)
        f = evaluate(params, np.broadcast_to(wi[j], dirs.shape), dirs, rho[j], spec[j])
        out[j] = (f * (weights * dirs[:, 2])[:, None]).sum(axis=0)
    return out


def energy_clamped(params: LafortuneParams, max_albedo=1.0, n_theta=91) -> LafortuneParams:
    """The same BRDF with each channel's lobes scaled down so that no directional albedo exceeds ``max_albedo``.

    One scale per channel, ``s_c = min(1, (max_albedo - rho_d,c) / max_wi A_c(wi))``
    with ``A`` the lobes' directional albedo, taken over ``n_theta`` incidence
    angles from normal to grazing (at azimuth 0 for isotropic lobes, ``Cx = Cy``,
    whose albedo does not depend on azimuth; at 0 and 45 degrees otherwise, a
    sampling, not a bound). Scaling the lobe value keeps reciprocity and the lobe
    shapes (:meth:`LafortuneParams.scaled_lobes`); it dims the highlight at all
    angles, not only where energy would be created. An albedo map brighter than
    ``params.rho_d`` can still exceed ``max_albedo``.
    """
    theta = np.linspace(0.0, np.pi / 2, n_theta)
    theta[-1] = np.pi / 2 - 1e-9
    azimuths = (0.0,) if np.array_equal(params.cx, params.cy) else (0.0, np.pi / 4)
    wis = np.concatenate([np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
                          for phi in azimuths])
    lobes_only = LafortuneParams(np.zeros(3), params.cx, params.cy, params.cz, params.n)
    a = directional_albedo(lobes_only, wis).max(axis=0)
    room = np.maximum(max_albedo - params.rho_d, 0.0)
    scale = np.where(a > room, room / np.where(a > 0, a, 1.0), 1.0)
    return params.scaled_lobes(scale)


def phong_lobe(rho_s, alpha: float) -> dict:
    """One Lafortune lobe equal to a normalised Phong lobe about the mirror direction (Lafortune et al. 1997: a
    lobe with Cx = Cy = -C, Cz = C is C^n cos^n of the angle to the mirror direction): its exponent from a
    microfacet roughness, n = 2 / alpha^2 - 2 (the Beckmann-Phong correspondence, Walter et al. 2007), and
    C^n = rho_s (n + 2) / (2 pi), so that the lobe reflects about ``rho_s`` at normal incidence. Returns
    ``{"cxy", "cz", "n"}``, each (1, 3) (``rho_s`` a float or (3,) per channel), as
    :func:`usdface.usd.material.write_skin_material` takes lobes."""
    rho = np.broadcast_to(np.asarray(rho_s, np.float64), (3,))
    if not 0.0 < alpha < 1.0:
        raise UsdFaceError(f"a Phong lobe's roughness must lie in (0, 1), got {alpha}")
    n = 2.0 / alpha ** 2 - 2.0
    c = (rho * (n + 2.0) / (2.0 * np.pi)) ** (1.0 / n)
    return {"cxy": -c[None, :], "cz": c[None, :], "n": np.full((1, 3), n)}
