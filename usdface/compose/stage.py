"""``usdface compose`` as a stage: the root layer that composes stage layers (strongest first) on one
time base, the heavy ones behind a payload (:func:`usdface.usd.stage.root_layers`)."""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

from usdface import contract
from usdface.contract import Stage, StageResult
from usdface.errors import UsdFaceError
from usdface.files import USD_SUFFIXES
from usdface.usd import depends


@dataclass
class ComposeParams:
    """Parameters of the root layer.

    >>> from usdface.contract import make_params
    >>> make_params(ComposeParams, {"offsets": "motion.usdc=1.5, gaze.usdc=0"}).offset_map()
    {'motion.usdc': 1.5, 'gaze.usdc': 0.0}
    >>> make_params(ComposeParams, {"offsets": "motion.usdc"})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: ...motion.usdc...
    """

    fps: float = contract.param(0.0, "time codes per second of the asset (0: the fastest take's rate, else 24)",
                                units="1/s", min=0.0, max=1000.0)
    offsets: str = contract.param("", "start of takes in seconds, as LAYER=SECONDS[,LAYER=SECONDS...] "
                                  "(LAYER is the file name of a sublayer)", metavar="NAME=S,...")
    name: str = contract.param("", "asset name for /Face's assetInfo (default: the root layer's file stem)")
    version: str = contract.param("", "asset version for /Face's assetInfo (default: usdface's version)")
    no_payload: bool = contract.param(False, "sublayer every layer in the root (by default the heavy layers, meshes "
                                      "and animated points, and every weaker one are behind a payload on /Face, in "
                                      "the layer <root stem>.payload.usda beside the root)", flag="--no-payload")

    def offset_map(self) -> dict[str, float]:
        out = {}
        for item in filter(None, (s.strip() for s in self.offsets.split(","))):
            name, sep, value = item.partition("=")
            try:
                seconds = float(value)
            except ValueError:
                seconds = float("nan")
            if not sep or not name.strip() or seconds != seconds or abs(seconds) > 1e6:
                raise UsdFaceError(f"offsets: {contract.shown(item)!r} is not LAYER=SECONDS")
            if name.strip() in out:
                raise UsdFaceError(f"offsets: {contract.shown(name.strip())!r} is given twice")
            out[name.strip()] = seconds
        return out

    def check(self):
        self.offset_map()


def _run_compose(inputs, output, params: ComposeParams) -> StageResult:
    from usdface.usd import stage as usdstage

    seen: dict[pathlib.Path, pathlib.Path] = {}
    for layer in inputs["layers"]:
        first = seen.setdefault(depends.real(layer), layer)
        if first is not layer:
            also = "" if str(first) == str(layer) else f" (as {first} and {layer})"
            raise UsdFaceError(f"is given twice{also}: name each layer once", layer)

    layer, payload, metrics = usdstage.root_layers(output.path, inputs["layers"], fps=params.fps or None,
                                                   offsets=params.offset_map(), asset_name=params.name or None,
                                                   version=params.version or None, payload=not params.no_payload)
    if payload is not None:
        final = output.add_product("payload", output.path.with_name(usdstage.payload_name(output.path)))
        usdstage.export_layer(payload, output.temp("payload"), final)
    return StageResult(layer=layer, metrics=metrics)


STAGE = Stage(
    name="compose", help="write a root layer that composes stage layers (strongest first) on one time base",
    params=ComposeParams,
    inputs={"layers": contract.Input("stage layers, strongest first", USD_SUFFIXES, many=True,
                                     positional=True)},
    output="face.usda", suffixes=USD_SUFFIXES, run=_run_compose)
