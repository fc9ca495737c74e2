"""The Python API's examples (the docstrings of ``usdface.build``, ``usdface.run_stage``,
``usdface.contract.make_params`` and each stage's ``Params``) run as written, each in a fresh temporary
folder ``tmp_path``."""

from __future__ import annotations

import doctest

import pytest

import usdface
from usdface import contract

MODULES = [usdface, contract]


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__)
def test_api_examples(module, tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))  # the runner's pdb reads ~/.pdbrc: this test's own folder
    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    tests = [t for t in finder.find(module, globs={"tmp_path": tmp_path}) if t.examples]
    assert tests, f"{module.__name__} has no examples"
    for t in tests:
        sub = tmp_path / t.name.replace(".", "_")
        sub.mkdir()
        t.globs["tmp_path"] = sub
        runner.run(t)
    result = runner.summarize(verbose=False)
    assert result.failed == 0 and result.attempted >= 5, result


def _stage_params():
    """Every registered stage's ``Params`` class, once each (the command's parameters, as a Python user builds
    them with :func:`usdface.contract.make_params`)."""
    from usdface.pipeline.registry import REGISTRY, get_stage

    out = {}
    for name in REGISTRY:
        params = get_stage(name).params
        out.setdefault(f"{params.__module__}.{params.__qualname__}", params)
    return out


@pytest.mark.parametrize("name", sorted(_stage_params()))
def test_each_stage_params_has_a_running_example(name, tmp_path, monkeypatch):
    """Each stage's Params docstring shows its use (defaults, text converted as the command line does, its
    derived values and one of its checks) and the example runs as written."""
    monkeypatch.setenv("HOME", str(tmp_path))  # doctest's pdb reads ~/.pdbrc: this test's own folder
    params = _stage_params()[name]
    tests = [t for t in doctest.DocTestFinder().find(params, globs={params.__name__: params}) if t.examples]
    assert tests and tests[0].name.endswith(params.__qualname__), f"{name}'s docstring has no example"
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for t in tests:
        runner.run(t)
    result = runner.summarize(verbose=False)
    assert result.failed == 0 and result.attempted >= 2, result
