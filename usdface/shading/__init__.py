"""Reflectance models: the Lafortune BRDF (numpy reference) and the measured skin fit."""

from usdface.shading.lafortune import (LafortuneParams, directional_albedo, energy_clamped, evaluate,
                                       mixture_weights, pdf, sample, sampling_density)
from usdface.shading.skin import SKIN, skin

__all__ = ["LafortuneParams", "SKIN", "directional_albedo", "energy_clamped", "evaluate", "mixture_weights",
           "pdf", "sample", "sampling_density", "skin"]
