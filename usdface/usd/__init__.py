"""USD at the edges: layer conventions, atomic saves, provenance, schemas, meshes, validation.

Everything that touches ``pxr`` for authoring or reading usdface layers lives
here, so that the algorithms stay pure array code.
"""


def load() -> None:
    """Import USD's core modules (``pxr.Sdf``, ``pxr.Usd``) now: the command line loads them under its signal
    handler, because USD's module loader catches an interrupt raised while it loads a module and goes on."""
    import pxr.Sdf  # noqa: F401
    import pxr.Usd  # noqa: F401
