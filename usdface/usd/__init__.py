"""USD at the edges: layer conventions, atomic saves, provenance, schemas, meshes, validation.

Everything that touches ``pxr`` for authoring or reading usdface layers lives
here, so that the algorithms stay pure array code.
"""
