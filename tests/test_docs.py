"""Every `insertkit ...` line in a console block of docs/*.md runs, from the repository root."""

import re
import shlex

import pytest

from insertkit.tools.cli import main
from tests.conftest import REPO

DOCS = sorted((REPO / "docs").glob("*.md"))
BLOCK = re.compile(r"```console\n(.*?)```", re.S)


def _examples():
    for page in DOCS:
        for block in BLOCK.findall(page.read_text()):
            for line in block.splitlines():
                if line.startswith("insertkit "):
                    yield pytest.param(line, id=f"{page.stem}:{line[10:50]}")


def test_every_cli_verb_has_a_page():
    pages = {p.stem for p in DOCS}
    assert {"episode", "sim-render", "policies"} <= pages


@pytest.mark.parametrize("line", list(_examples()))
def test_doc_example_runs(line, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = [a.replace("datasets/", str(REPO / "datasets") + "/") for a in shlex.split(line)[1:]]
    main(args)  # raises SystemExit on failure
    for token in args:
        if token.startswith("out/") and token.endswith(".json"):
            assert (tmp_path / token).is_file()
