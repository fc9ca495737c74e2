"""usdface: measured faces to layered USD assets.

Importing the package registers usdface's codeless USD schemas with the USD
plugin registry, which must happen before any stage is created or opened.
"""

from usdface.version import __version__  # noqa: E402,F401

from usdface.usd import schema as _schema

_schema.register()


def build(recipe, out_dir, overrides=None, **options):
    """Run a pipeline recipe into ``out_dir``, skipping stages that are current (:func:`usdface.pipeline.build`).

    ``recipe`` is a TOML file or a shipped recipe's name (``"sample"``, ``"scan"``); ``overrides`` are
    ``--set`` strings (``"fit.level=2"``); ``options`` go to :func:`usdface.pipeline.build` (``only``, ``force``,
    ``log``). Returns a :class:`usdface.pipeline.BuildResult`: each step's :class:`usdface.contract.StageResult`
    by step id, and which steps ran.

    >>> import usdface
    >>> recipe = tmp_path / "looks.toml"
    >>> _ = recipe.write_text('[stages.basemesh]\\noutput = "base.usda"\\n\\n'
    ...                       '[stages.material]\\noutput = "material.usda"\\n')
    >>> result = usdface.build(recipe, tmp_path / "build", log=lambda message: None)
    >>> result.ran
    ['basemesh', 'material']
    >>> result.results["basemesh"].metrics["vertices"]
    227
    >>> usdface.build(recipe, tmp_path / "build", log=lambda message: None).skipped  # nothing changed
    ['basemesh', 'material']
    >>> usdface.build(recipe, tmp_path / "build", ["material.nope=1"], log=lambda message: None)
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: looks.toml: stages.material: unknown parameter 'nope' (known: albedo, specular)
    """
    from usdface import pipeline

    return pipeline.build(recipe, out_dir, overrides, **options)


def run_stage(stage, inputs, output, params=None, **options):
    """Run one registered stage through the runner (:func:`usdface.pipeline.run_stage`): checks, commit,
    provenance; ``params`` is the stage's ``Params``, a mapping of name to value, or None for the defaults.

    ``stage`` is a registered stage's name (``usdface --help`` lists them) or a
    :class:`usdface.contract.Stage`; ``inputs`` maps its input names to paths. Returns the
    :class:`usdface.contract.StageResult` (``path``, ``products``, ``metrics``); bad input raises
    :class:`usdface.errors.UsdFaceError`, one line naming the file, and writes nothing.

    >>> import usdface
    >>> result = usdface.run_stage("basemesh", {}, tmp_path / "base.usda", log=lambda message: None)
    >>> result.path.name, result.metrics["vertices"], result.metrics["triangles"]
    ('base.usda', 227, 416)
    >>> looks = usdface.run_stage("material", {}, tmp_path / "material.usda", {"specular": 0.5},
    ...                           log=lambda message: None)
    >>> sorted(looks.products)
    ['main', 'shader']
    >>> usdface.run_stage("material", {}, tmp_path / "m.usda", {"specular": -1})
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: ...specular must be >= 0, got -1...
    >>> usdface.run_stage("fit", {"scan": tmp_path / "missing.ply", "landmarks": tmp_path / "l.json"},
    ...                   tmp_path / "geometry.usda")
    Traceback (most recent call last):
    ...
    usdface.errors.UsdFaceError: ...missing.ply...
    >>> (tmp_path / "geometry.usda").exists(), (tmp_path / "m.usda").exists()
    (False, False)
    """
    from usdface import pipeline

    return pipeline.run_stage(stage, inputs, output, params, **options)
