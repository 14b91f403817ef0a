"""KEY=VALUE plugin options of the CLI (`--lastmile-option`, `--prior-option`)."""

import pytest

from insertkit.errors import UsageError
from insertkit.tools.cli import main
from insertkit.tools.options import parse_key_values


def test_values_are_json_where_they_can_be():
    got = parse_key_values(["follow_gain=0", "name=fast", "flag=true", "pair=[1, 2]", "s=a=b"], "--x")
    assert got == {"follow_gain": 0, "name": "fast", "flag": True, "pair": [1, 2], "s": "a=b"}


@pytest.mark.parametrize("item", ["follow_gain", "=3", "two words=1"])
def test_a_malformed_option_names_the_flag_and_the_form(item):
    with pytest.raises(UsageError, match=r"--x .*KEY=VALUE"):
        parse_key_values([item], "--x")


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--policy", "search", "--lastmile-option", "bogus=1"], "bogus"),
        (["--policy", "teacher", "--lastmile-option", "follow_gain=0"], "last-mile policies"),
    ],
)
def test_episode_cli_rejects_bad_lastmile_options_in_one_line(args, needle, capsys):
    with pytest.raises(SystemExit) as e:
        main(["episode", "--trials", "1", *args])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    "args,line",
    [
        (
            ["episode", "--policy", "search", "--estimator", "noisy", "--port-noise-mm", "inf"],
            "insertkit: error: --port-noise-mm inf: use a finite value >= 0",
        ),
        (
            ["episode", "--policy", "search", "--port-noise-deg", "-1"],
            "insertkit: error: --port-noise-deg -1.0: use a finite value >= 0",
        ),
        (
            ["track", "diagnose", "--detector", "oracle", "--n", "1", "--outlier-px", "80", "8"],
            "insertkit: error: --outlier-px 80 8: use MIN MAX with 0 <= MIN <= MAX (e.g. 8 80)",
        ),
        (
            ["track", "diagnose", "--detector", "oracle", "--n", "1", "--sigma-px", "-1"],
            "insertkit: error: --sigma-px -1.0: use a finite pixel noise > 0",
        ),
    ],
)
def test_out_of_range_numbers_are_one_line_and_exit_2(args, line, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        main([*args, "--json", str(tmp_path / "out.json")])
    assert e.value.code == 2
    assert capsys.readouterr().err.strip() == line
    assert not (tmp_path / "out.json").exists()
