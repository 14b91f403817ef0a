"""Every `insertkit ...` line in a console block of docs/*.md runs, from the repository root; every verb the
typer app registers has a page with at least one such example.

The dated pages under docs/experiments/ are lab notebook (hour-long runs in ```sh blocks) and are not run.
"""

import re
import shlex

import pytest
import typer.main

from insertkit.tools.cli import app, main
from tests.conftest import REPO

DOCS = sorted((REPO / "docs").glob("*.md"))
BLOCK = re.compile(r"```console\n(.*?)```", re.S)
# An example using an optional part carries that part's marker: it skips with the reason where the part
# cannot load (and fails under INSERTKIT_REQUIRE_OPTIONAL=1, as in CI), rather than being left out.
OPTIONAL_FLAGS = {"--icp": pytest.mark.requires_open3d}


def _console_lines(page):
    return [
        line
        for block in BLOCK.findall(page.read_text())
        for line in block.splitlines()
        if line.startswith("insertkit ")
    ]


def _examples():
    for page in DOCS:
        for line in _console_lines(page):
            marks = [m for flag, m in OPTIONAL_FLAGS.items() if flag in shlex.split(line)]
            yield pytest.param(line, id=f"{page.stem}:{line[10:]}", marks=marks)


def _verbs(command, path=()):
    """Every leaf command of the CLI as its word path (('track', 'diagnose'), ('train',)), from the app."""
    subs = getattr(command, "commands", None)
    if not subs:
        yield path
        return
    for name, sub in subs.items():
        yield from _verbs(sub, (*path, name))


VERBS = sorted(_verbs(typer.main.get_command(app)))


def _page(verb):
    """A verb's page: docs/<verb>.md for the top-level word (a group shares one page), else the leaf's own
    docs/<group>-<leaf>.md (sim render -> sim-render.md)."""
    for stem in (verb[0], "-".join(verb)):
        if (REPO / "docs" / f"{stem}.md").is_file():
            return REPO / "docs" / f"{stem}.md"
    return None


def _words(line):
    """The command words of an example, without the root's options (`insertkit --threads 1 track ...`)."""
    tokens = shlex.split(line)[1:]
    while tokens and tokens[0].startswith("--"):
        tokens = tokens[2:] if "=" not in tokens[0] else tokens[1:]
    return tokens


def test_the_verb_list_comes_from_the_app():
    # The ones every release has; a verb added later is covered without editing this test.
    assert {("episode",), ("train",), ("track", "diagnose"), ("sim", "render"), ("doctor",)} <= set(VERBS)


@pytest.mark.parametrize("verb", VERBS, ids=" ".join)
def test_every_cli_verb_has_a_page_with_a_runnable_example(verb):
    page = _page(verb)
    assert page is not None, f"`insertkit {' '.join(verb)}` has no page: add docs/{verb[0]}.md"
    text = page.read_text()
    assert f"insertkit {' '.join(verb)}" in text, f"{page.name} never names `insertkit {' '.join(verb)}`"
    group = verb[:1] if page.stem == verb[0] else verb  # a shared page runs its group's examples
    runnable = [line for line in _console_lines(page) if tuple(_words(line)[: len(group)]) == group]
    assert runnable, (
        f"{page.name} has no ```console example of `insertkit {' '.join(group)}` (tests run them)"
    )


def test_root_options_are_not_taken_for_verbs():
    assert _words("insertkit --threads 1 track diagnose --n 2") == ["track", "diagnose", "--n", "2"]


@pytest.mark.parametrize("line", list(_examples()))
def test_doc_example_runs(line, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = [a.replace("datasets/", str(REPO / "datasets") + "/") for a in shlex.split(line)[1:]]
    main(args)  # raises SystemExit on failure
    for token in args:
        if token.startswith("out/") and token.endswith(".json"):
            assert (tmp_path / token).is_file()
