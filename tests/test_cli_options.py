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
