"""Every `insertkit ...` line in a console block of docs/*.md runs, from the repository root."""

import re
import shlex

import pytest

from insertkit.tools.cli import main
from tests.conftest import REPO

DOCS = sorted((REPO / "docs").glob("*.md"))
BLOCK = re.compile(r"```console\n(.*?)```", re.S)
# An example using an optional part carries that part's marker: it skips with the reason where the part
# cannot load (and fails under INSERTKIT_REQUIRE_OPTIONAL=1, as in CI), rather than being left out.
OPTIONAL_FLAGS = {"--icp": pytest.mark.requires_open3d}


def _examples():
    for page in DOCS:
        for block in BLOCK.findall(page.read_text()):
            for line in block.splitlines():
                if line.startswith("insertkit "):
                    marks = [m for flag, m in OPTIONAL_FLAGS.items() if flag in shlex.split(line)]
                    yield pytest.param(line, id=f"{page.stem}:{line[10:]}", marks=marks)


def test_every_cli_verb_has_a_page():
    pages = {p.stem for p in DOCS}
    assert {"episode", "sim-render", "policies", "datasets", "doctor"} <= pages


@pytest.mark.parametrize("line", list(_examples()))
def test_doc_example_runs(line, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = [a.replace("datasets/", str(REPO / "datasets") + "/") for a in shlex.split(line)[1:]]
    main(args)  # raises SystemExit on failure
    for token in args:
        if token.startswith("out/") and token.endswith(".json"):
            assert (tmp_path / token).is_file()
