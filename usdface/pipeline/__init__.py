"""The stage registry, the runner, recipes and builds.

Every stage (:mod:`usdface.contract`) runs through :func:`run_stage`, whether it is called from the
command line (``usdface fit ...``), from a recipe (``usdface build``) or from a script:

- :mod:`~usdface.pipeline.registry`: the registered stages by name, and the data usdface ships;
- :mod:`~usdface.pipeline.workspace`: the folder a run writes into (its lock, commit journals and
  one state file per output, in ``WORKSPACE/.usdface/``);
- :mod:`~usdface.pipeline.runner`: one stage through the contract (checks, lock, run, provenance,
  validation, the journalled commit, skipping);
- :mod:`~usdface.pipeline.recipe`: recipes (``pipelines/*.toml``: stages, their inputs, ``@stage``
  references, parameters, ``include``, ``--set``) and the order of their steps;
- :mod:`~usdface.pipeline.build`: a recipe run into one build folder (:func:`build`).

The names below are the package's API (``pipeline.build`` is the function; its module is
``usdface.pipeline.build`` in ``sys.modules``).
"""

from usdface.pipeline.registry import REGISTRY, RESOURCE_PREFIX, get_stage, resource_path, stages
from usdface.pipeline.workspace import (STATE_DIR, WORKSPACE_DEPTH, Workspace, find_workspace, recorded_products,
                                        remove_empty_folders)
from usdface.pipeline.runner import Run, is_current, prepare, resolve_inputs, run_stage
from usdface.pipeline.recipe import Recipe, Step, find_recipe, load_recipe, references, resolve_ref, resolve_refs
from usdface.pipeline.build import BuildResult, PlannedStep, build, plan

__all__ = ["REGISTRY", "RESOURCE_PREFIX", "STATE_DIR", "WORKSPACE_DEPTH", "BuildResult", "PlannedStep", "Recipe",
           "Run", "Step", "Workspace", "build", "find_recipe", "find_workspace", "get_stage", "is_current",
           "load_recipe", "plan", "prepare", "recorded_products", "references", "remove_empty_folders",
           "resolve_inputs", "resolve_ref", "resolve_refs", "resource_path", "run_stage", "stages"]
