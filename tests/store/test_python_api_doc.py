"""docs/python-api.md runs: its ``python`` code blocks are executed in order, in one namespace."""

from __future__ import annotations

import re

import pytest
from conftest import REPO

from analysis import QueryError
from store import Library
from store.cli import main

DOC = REPO / "docs" / "python-api.md"


def _blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```$", text, flags=re.DOTALL | re.MULTILINE)


def test_the_walk_through_runs(tmp_path, monkeypatch):
    blocks = _blocks(DOC.read_text())
    assert len(blocks) >= 8
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for i, code in enumerate(blocks):
        exec(compile(code, f"{DOC.name} block {i + 1}", "exec"), namespace)  # noqa: S102
    assert (tmp_path / "up.bvh").stat().st_size > 0
    assert (tmp_path / "report.html").read_text().startswith("<!DOCTYPE html>")


def test_readme_links_it():
    assert "docs/python-api.md" in (REPO / "README.md").read_text()


def test_block_extraction():
    text = "a\n```python\nx = 1\n```\n```sh\nls\n```\n```python\ny = 2\n```\n"
    assert _blocks(text) == ["x = 1\n", "y = 2\n"]


def test_errors_name_parameters_and_the_cli_names_flags(cmu_lib_dir):
    from click.testing import CliRunner

    with Library.open(cmu_lib_dir, read_only=True) as lib:
        with pytest.raises(QueryError, match=r"^stature must be a body height") as e:
            lib.simulate(target=(0.4, -0.2, 1.0), stature=7.0)
        assert e.value.params == ("stature",)
    out = CliRunner().invoke(main, ["simulate", "--target", "0.4", "-0.2", "1.0", "--stature", "7",
                                    "--no-store", "-o", "x.bvh", "--lib", str(cmu_lib_dir)])
    assert out.exit_code == 1
    assert "Error: --stature must be a body height in metres (0.3-3), got 7.0" in out.output


def test_validate_defaults_are_the_simulate_defaults():
    """``Library.validate`` repeats the blend and top defaults so that ``store._api`` need
    not import store.simulate (ingest and ls never load it); they must agree."""
    import inspect

    from store.simulate._blend import DEFAULT_BLEND_K
    from store.simulate._validate import DEFAULT_TOP

    params = inspect.signature(Library.validate).parameters
    assert params["blend"].default == DEFAULT_BLEND_K
    assert params["top"].default == DEFAULT_TOP
