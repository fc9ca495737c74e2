"""Choosing a Mitsuba variant: ``llvm_ad_rgb`` where its LLVM works, ``scalar_rgb`` otherwise.

``llvm_ad_rgb`` JIT-compiles Python BSDFs such as :mod:`usdface.render.lafortune`
(the scalar variant calls them once per sample, about 40 times slower). It needs
LLVM 17 or newer (Debian's ``libllvm19``): with bookworm's LLVM 14-16 Dr.Jit
aborts the whole process (``Cannot select ... fminimum``), which no ``try`` can
catch, so the variant is first tried in a subprocess.
"""

from __future__ import annotations

import functools
import importlib
import os
import subprocess
import sys
import warnings

from usdface.errors import UsdFaceError

#: Where Debian's libllvm19 puts the library Dr.Jit loads (``DRJIT_LIBLLVM_PATH``).
LIBLLVM_PATH = "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"

_PROBE = """
import mitsuba as mi, drjit as dr
mi.set_variant('{variant}')
import numpy as np
x = dr.minimum(mi.Float(3.0), 2.5) + 1
print(float(np.asarray(x).ravel()[0]))
"""


def set_llvm_path() -> None:
    """Point Dr.Jit at Debian's LLVM 19 unless ``DRJIT_LIBLLVM_PATH`` is set (call it before importing mitsuba)."""
    if "DRJIT_LIBLLVM_PATH" not in os.environ and os.path.exists(LIBLLVM_PATH):
        os.environ["DRJIT_LIBLLVM_PATH"] = LIBLLVM_PATH


@functools.lru_cache(maxsize=None)
def variant_works(variant: str) -> bool:
    """Whether ``variant`` can be set and run a kernel, tried in a fresh process (crashes there are harmless)."""
    set_llvm_path()
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE.format(variant=variant)], capture_output=True,
                              text=True, timeout=120, env=dict(os.environ))
    except subprocess.TimeoutExpired:
        return False
    return proc.returncode == 0 and proc.stdout.strip() == "3.5"


def mitsuba():
    """Import mitsuba (with the LLVM path set), or raise UsdFaceError saying what to install."""
    set_llvm_path()
    try:
        import mitsuba as mi
    except Exception as exc:  # ImportError, or a broken drjit/mitsuba pair
        raise UsdFaceError(f"mitsuba is not available ({exc}); install mitsuba==3.9.1 drjit==1.5.0") from None
    return mi


def select_variant(preferred: tuple[str, ...] = ("llvm_ad_rgb",), fallback: str = "scalar_rgb") -> str:
    """Set the first working variant of ``preferred``, else ``fallback`` (with a warning); return its name.

    Registers the ``lafortune`` BSDF for it (see :func:`use_lafortune`).
    """
    mi = mitsuba()
    for variant in preferred:
        if variant in mi.variants() and variant_works(variant):
            break
    else:
        warnings.warn(f"Mitsuba variants {list(preferred)} do not work here (llvm variants need LLVM >= 17, "
                      f"e.g. Debian libllvm19 at {LIBLLVM_PATH}); using {fallback}, which runs Python BSDFs "
                      "per sample and is much slower", RuntimeWarning, stacklevel=2)
        variant = fallback
    mi.set_variant(variant)
    use_lafortune()
    return variant


_follows_variant = False


def use_lafortune() -> None:
    """Make the ``lafortune`` BSDF known to the current variant, and to every variant set later.

    Imports :mod:`usdface.render.lafortune` (which registers its class for the
    current variant) or, when it was made for another variant, runs it again;
    a Mitsuba variant callback does the same after each later ``mi.set_variant``.
    """
    global _follows_variant
    mi = mitsuba()
    if mi.variant() is None:
        return
    for name in ("usdface.render.lafortune", "usdface.render.layered"):  # the Python plugins
        module = sys.modules.get(name)
        if module is None:
            importlib.import_module(name)
        elif module.VARIANT != mi.variant():
            importlib.reload(module)
    if not _follows_variant:
        mi.detail.add_variant_callback(lambda old, new: use_lafortune())
        _follows_variant = True
