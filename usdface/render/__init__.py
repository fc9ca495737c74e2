"""usdface.render: Mitsuba path tracing (the ``lafortune`` BSDF) and raster previews.

Importing ``usdface.render`` makes the ``lafortune`` BSDF available to every
Mitsuba scene dict, without importing mitsuba itself (so that
``usdface.render.preview`` stays light and works where mitsuba is absent):

- if mitsuba is already imported, ``lafortune`` is registered now;
- otherwise a one-shot import hook registers it right after the first
  ``import mitsuba``;
- either way it is registered for the current variant and, through
  ``mitsuba.detail.add_variant_callback``, for every variant set afterwards.

Importing ``usdface.render`` never chooses a variant; :func:`select_variant`
does (``llvm_ad_rgb`` where it works, else ``scalar_rgb``).
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys

__all__ = ["register", "select_variant"]


def register() -> bool:
    """Register the ``lafortune`` BSDF with Mitsuba now (imports mitsuba); True if a variant is set."""
    from usdface.render.mitsuba_setup import set_llvm_path

    set_llvm_path()
    from usdface.render import lafortune

    return lafortune.register()


def select_variant(*args, **kwargs) -> str:
    """See :func:`usdface.render.mitsuba_setup.select_variant`."""
    from usdface.render.mitsuba_setup import select_variant as _select

    return _select(*args, **kwargs)


class _RegisterAfterImport(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds ``mitsuba`` with the normal path finder and calls :func:`register` once it has executed."""

    def __init__(self):
        self._loader = None

    def find_spec(self, name, path=None, target=None):
        if name != "mitsuba":
            return None
        self._remove()
        from usdface.render.mitsuba_setup import set_llvm_path

        set_llvm_path()  # before drjit loads
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return None
        self._loader, spec.loader = spec.loader, self
        return spec

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        self._loader.exec_module(module)
        try:
            register()
        except Exception as exc:  # never break the user's ``import mitsuba``
            import warnings

            warnings.warn(f"usdface: could not register the lafortune BSDF ({exc})", RuntimeWarning, stacklevel=2)

    def _remove(self):
        if self in sys.meta_path:
            sys.meta_path.remove(self)


def _arrange_registration():
    if "mitsuba" in sys.modules:
        try:
            register()
        except Exception as exc:
            import warnings

            warnings.warn(f"usdface: could not register the lafortune BSDF ({exc})", RuntimeWarning, stacklevel=2)
    elif not any(isinstance(f, _RegisterAfterImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterAfterImport())


_arrange_registration()
