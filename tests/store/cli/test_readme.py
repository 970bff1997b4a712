"""The README starts with the two commands and documents every CLI command."""

from __future__ import annotations

import re

import click
from conftest import REPO

from store.cli import main


def _commands(group: click.Group, prefix: str = "") -> list[str]:
    out = []
    for name, cmd in group.commands.items():
        full = f"{prefix}{name}"
        out.append(full)
        if isinstance(cmd, click.Group):
            out += _commands(cmd, full + " ")
    return out


def test_readme_opens_with_the_two_commands():
    head = "\n".join((REPO / "README.md").read_text().splitlines()[:12])
    assert "motionlib demo" in head
    assert re.search(r"pip install -e '\.\[test\]'.*pytest tests", head)
    ci = (REPO / ".ci" / "run").read_text()
    assert "pip install" in ci and "-e '.[test]'" in ci and "pytest tests" in ci


def test_readme_documents_every_command():
    text = (REPO / "README.md").read_text()
    missing = [c for c in _commands(main) if f"motionlib {c}" not in text]
    assert not missing, f"README does not document: {missing}"


def test_every_command_help_has_an_example():
    def walk(group, path):
        for name, cmd in group.commands.items():
            if isinstance(cmd, click.Group):
                yield from walk(cmd, path + [name])
            else:
                yield path + [name], cmd
    for path, cmd in walk(main, []):
        assert "Example:" in (cmd.help or ""), " ".join(path)


def test_public_api_names_resolve():
    import analysis
    import retarget
    import store

    for pkg in (analysis, retarget, store):
        for name in pkg.__all__:
            assert getattr(pkg, name) is not None, f"{pkg.__name__}.{name}"
