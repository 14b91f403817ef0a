"""Named packaged data (insertkit/resources.py, `insertkit datasets`): the installed package's files found
through importlib.resources, names and paths resolved, an unknown name one line and exit 2."""

import json
from importlib import resources as ir

import pytest

from insertkit import resources
from insertkit.errors import UsageError
from insertkit.tools.cli import main
from tests.conftest import REPO


def test_the_index_names_every_packaged_file_and_each_name_exists():
    root = ir.files("insertkit.datasets")
    assert (root / "index.json").is_file()  # found through the installed package, not the checkout's path
    items = resources.packaged()
    assert len({r.name for r in items}) == len(items)
    for r in items:
        assert r.path.exists(), r
        assert r.description and "\n" not in r.description
    sets = {p.parent.name for p in (REPO / "datasets" / "validation").glob("*/set.yaml")}
    assert set(resources.names("validation-set")) == sets
    configs = {r.path.name for r in items if r.kind == "trial-config"}
    assert configs == {p.name for p in (REPO / "datasets").glob("*.yaml")}


def test_names_resolve_to_the_packaged_files_and_an_existing_path_wins(tmp_path, monkeypatch):
    root = resources.package_root()
    assert resources.resolve_set("standoff_2cm") == root / "validation" / "standoff_2cm"
    assert resources.resolve_config("aic_sample") == root / "aic_sample_config.yaml"
    mine = tmp_path / "standoff_2cm"
    mine.mkdir()
    monkeypatch.chdir(tmp_path)  # a folder of that name here is a path, and a path wins
    assert resources.resolve_set("standoff_2cm").resolve() == mine
    assert resources.resolve_config(str(REPO / "datasets" / "aic_sample_config.yaml")).is_file()


def test_an_unknown_name_lists_what_is_packaged_and_says_a_path_works(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(UsageError) as exc:
        resources.resolve_config("aic_smaple")
    msg = str(exc.value)
    assert msg.startswith("--config aic_smaple: no such path and no packaged trial-config of that name")
    assert "packaged: aic_sample;" in msg and "a path to an AIC trial YAML file also works" in msg
    with pytest.raises(ValueError, match="kind 'model' is not known"):
        resources.resolve("x", "model", "--x")


@pytest.mark.parametrize(
    "args, message",
    [
        (["episode", "--config", "aic_smaple"], "--config aic_smaple: no such path and no packaged"),
        (["sim", "render", "--config", "nope"], "--config nope: no such path and no packaged trial-config"),
        (["episode", "--config", "."], "--config .: not a file"),
    ],
)
def test_bad_names_at_the_cli_are_one_line_and_exit_2(args, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_datasets_lists_the_packaged_items_with_what_they_hold(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    main(["datasets", "--json", "listing.json"])
    out = capsys.readouterr().out
    doc = json.loads((tmp_path / "listing.json").read_text())
    by_name = {r["name"]: r for r in doc["resources"]}
    assert set(by_name) == {r.name for r in resources.packaged()} >= {"standoff_2cm", "aic_sample"}
    assert by_name["standoff_2cm"]["kind"] == "validation-set"
    assert by_name["standoff_2cm"]["contents"].startswith("100 configurations (seed 2026")
    assert by_name["aic_sample"]["contents"] == "3 trials (1 sc, 2 sfp)"
    assert by_name["aic_sample"]["use"] == "insertkit episode --config aic_sample"
    assert by_name["aic_sample"]["path"] == str(resources.resolve_config("aic_sample"))
    assert "insertkit track diagnose --set standoff_2cm" in out and "A path works wherever a name does" in out
