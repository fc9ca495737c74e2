"""One rule for output folders: a stage command refuses an output in a folder that does not exist (and
creates nothing), whatever its inputs; ``build`` and ``demo`` create their build folder."""

from __future__ import annotations

import pytest

from usdface import cli, pipeline


def _argv(stage, out):
    argv = [stage.name]
    for role, spec in stage.inputs.items():
        if spec.positional:
            argv.append("in" + (spec.suffixes[0] if spec.suffixes else ".txt"))
        elif not (spec.optional or spec.default):
            argv += [f"--{role.replace('_', '-')}", "in" + (spec.suffixes[0] if spec.suffixes else ".txt")]
    return argv + ["-o", str(out)]


@pytest.mark.parametrize("name", sorted(pipeline.stages()))
def test_a_stage_command_refuses_a_missing_folder(tmp_path, capsys, name):
    stage = pipeline.stages()[name]
    out = tmp_path / "missing" / "deeper" / stage.output
    assert cli.main(_argv(stage, out)) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("usdface: error:")]
    assert len(err) == 1 and "does not exist" in err[0] and "missing" in err[0], err
    assert not (tmp_path / "missing").exists()


def test_build_creates_its_folder(tmp_path, capsys):
    recipe = tmp_path / "r.toml"
    recipe.write_text('[stages.material]\noutput = "material.usda"\n')
    assert cli.main(["build", str(recipe), "-o", str(tmp_path / "new" / "build")]) == 0
    assert (tmp_path / "new" / "build" / "material.usda").is_file()
