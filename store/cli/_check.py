"""Integrity commands: ``check`` and ``repair`` (docs/integrity.md)."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from ._common import echo_json, lib_option, main, note, open_library
from ._library import _Progress


def _problems(report) -> list[str]:
    lines = []
    if not report.catalog["ok"]:
        lines += [f"catalog: {p}" for p in report.catalog["problems"]]
    if not report.schema["ok"]:
        lines.append(f"schema at {report.schema['revision']}, head is {report.schema['head']}: "
                     f"run `motionlib db upgrade --lib {report.library}`")
    for d in report.damaged:
        mark = " (marked damaged)" if d["marked"] else ""
        lines.append(f"damaged: motion {d['id']} ({d['name']}){mark}: {d['problem']} "
                     f"[{d['file']}]")
    for key, i in report.indexes.items():
        if i["state"] == "damaged":
            lines.append(f"damaged {key} index: {i['detail']}")
    return lines


@main.command("check")
@lib_option
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def check_cmd(lib: Path, as_json: bool) -> None:
    """Verify the whole library: catalog, schema, every motion's frames, indexes.

    Exit code 0 when clean, 1 when anything is damaged.  Read-only.

    Example: motionlib check --lib ./library
    """
    from ..integrity import check

    bar: list[_Progress] = []

    def on_progress(done: int, total: int) -> None:
        if not bar:
            bar.append(_Progress(total, "motion"))
        bar[0](done)

    try:
        report = check(lib, on_progress=on_progress)
    finally:
        for b in bar:
            b.close()
    if as_json:
        echo_json(report.as_json())
    else:
        problems = _problems(report)
        for line in problems:
            click.echo(line)
        for name in report.orphans:
            click.echo(f"orphan frames file (not damage; the next writer removes it): {name}")
        idx = ", ".join(f"{k} {v['state']}" for k, v in report.indexes.items())
        click.echo(f"{'ok' if report.ok else 'DAMAGED'}: {report.library}: "
                   f"{report.motions_checked} motions checked, {len(report.damaged)} damaged, "
                   f"{len(report.orphans)} orphan file(s); indexes: {idx}"
                   + (f"; {len(report.unverified)} without a digest" if report.unverified else ""))
        if not report.ok and report.damaged:
            click.echo(f"run `motionlib repair --lib {report.library}` to restore damaged "
                       "motions from their source files")
    sys.exit(0 if report.ok else 1)


@main.command("repair")
@lib_option
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def repair_cmd(lib: Path, as_json: bool) -> None:
    """Restore damaged motions from their source files; mark the rest damaged.

    A motion whose source file still exists with the same content hash is re-read and
    stored again bit for bit (same id, same variants); any other damaged motion is kept
    but leaves query results.  Nothing is deleted.  Exit code 0 when nothing is left
    damaged, 1 otherwise.

    Example: motionlib repair --lib ./library
    """
    bar: list[_Progress] = []

    def on_progress(done: int, total: int) -> None:
        if not bar:
            bar.append(_Progress(total, "motion"))
        bar[0](done)

    with open_library(lib) as library:
        try:
            report = library.repair(on_progress=on_progress)
        finally:
            for b in bar:
                b.close()
    if as_json:
        echo_json(report.as_json())
    else:
        for r in report.restored:
            click.echo(f"restored motion {r['id']} ({r['name']}) bit for bit from {r['source']}")
        for d in report.damaged:
            click.echo(f"marked damaged: motion {d['id']} ({d['name']}): {d['problem']}")
        for v in report.variants:
            click.echo(f"note: {v}")
        for i in report.indexes_rebuilt:
            click.echo(f"rebuilt the {i} index")
        for q in report.quarantined:
            note(f"moved the damaged frames file to {q} (no motion uses it any more)")
        click.echo(f"{'ok' if report.ok else 'DAMAGED'}: {report.library}: "
                   f"{report.check.motions_checked} motions checked, {len(report.restored)} "
                   f"restored, {len(report.damaged)} marked damaged (kept, out of query results)")
    sys.exit(0 if report.ok else 1)
