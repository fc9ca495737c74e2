"""The registered stages (sub-command name -> its :class:`usdface.contract.Stage`) and the data usdface
ships (``resource:NAME`` in recipes and inputs)."""

from __future__ import annotations

import importlib
import pathlib

from usdface import contract, files
from usdface.contract import Stage
from usdface.errors import UsdFaceError


#: The registered stages: sub-command name -> "module:attribute" of its :class:`Stage`.
#: Importing a stage module is cheap (heavy imports happen inside ``run``).
REGISTRY: dict[str, str] = {
    "basemesh": "usdface.simulators.stage:BASEMESH",
    "subject": "usdface.simulators.stage:SUBJECT",
    "fit": "usdface.fit.stage:STAGE",
    "material": "usdface.material.stage:STAGE",
    "compose": "usdface.compose.stage:STAGE",
    "shot": "usdface.render.stage:SHOT",
    "render": "usdface.render.stage:RENDER",
    "preview": "usdface.render.stage:PREVIEW",
    "eyes": "usdface.eyes.stage:EYES",
    "gaze": "usdface.eyes.stage:GAZE",
    "mouth": "usdface.mouth.stage:STAGE",
    "motion": "usdface.motion.stage:STAGE",
    "capture-sample": "usdface.simulators.stage:CAPTURE_SAMPLE",
    "motion-sample": "usdface.simulators.stage:MOTION_SAMPLE",
    "albedo-sample": "usdface.simulators.stage:ALBEDO_SAMPLE",
    "hat": "usdface.capture.stage:HAT",
    "track": "usdface.capture.stage:TRACK",
    "board": "usdface.capture.stage:BOARD",
    "calibrate": "usdface.capture.stage:CALIBRATE",
    "camera": "usdface.capture.stage:CAMERA",
    "albedo": "usdface.albedo.stage:ALBEDO",
    "edit": "usdface.edit.stage:STAGE",
}


RESOURCE_PREFIX = "resource:"


def get_stage(name: str) -> Stage:
    """The registered :class:`Stage` called ``name``."""
    if name not in REGISTRY:
        raise UsdFaceError(f"unknown stage {contract.shown(name)!r} (known: {', '.join(REGISTRY)})")
    module, attr = REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), attr)


def stages() -> dict[str, Stage]:
    """Every registered stage by name."""
    return {name: get_stage(name) for name in REGISTRY}


def resource_path(name: str) -> pathlib.Path:
    """A file shipped with usdface (``resource:base.usda``)."""
    return files.resource_path(*name.split("/"))
