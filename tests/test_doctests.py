"""The Python API's examples (the docstrings of ``usdface.build``, ``usdface.run_stage`` and
``usdface.contract.make_params``) run as written, each in a fresh temporary folder ``tmp_path``."""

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
