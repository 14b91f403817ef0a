"""Bad input everywhere (issue 14, items 10, 11 and 13): each case is one line on stderr, exit code 2, and
nothing written, before any work starts."""

import time

import pytest
import yaml

from insertkit.board.config import load_trials, parse_trials
from insertkit.board.exceptions import ConfigSyntaxError, InsertkitConfigError, OutOfRangeError
from insertkit.errors import quoted
from insertkit.lastmile.learned import STATE_DIM
from insertkit.tools.cli import main
from tests.conftest import SAMPLE_CONFIG, install_plugin_dist

SAMPLE = SAMPLE_CONFIG.read_text()


def _refused(argv: list[str], capsys, *needles: str) -> str:
    """Run the CLI; assert exit 2 and one line on stderr holding every needle; return that line."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert e.value.code == 2, err
    assert len(lines) == 1 and lines[0].startswith("insertkit: error: "), err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def _episode_config(tmp_path, text: str | bytes, capsys, *needles: str) -> str:
    config = tmp_path / "trials.yaml"
    config.write_bytes(text if isinstance(text, bytes) else text.encode())
    out = tmp_path / "r.json"
    line = _refused(["episode", "--config", str(config), "--json", str(out)], capsys, *needles)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trials.yaml"]  # no journal, no json
    return line


def test_binary_garbage_as_a_config(tmp_path, capsys):
    garbage = bytes(range(256))[::-1] * 4  # starts with 0xff: never UTF-8
    _episode_config(tmp_path, garbage, capsys, "not UTF-8 text", "byte 0xff at offset 0")


def test_a_400_digit_number(tmp_path, capsys):
    text = SAMPLE.replace("x: 0.15", "x: " + "9" * 400, 1)
    assert text != SAMPLE
    line = _episode_config(tmp_path, text, capsys, "pose.x", "an integer of 400 digits", "finite number")
    assert len(line) < 300


def test_trial_keys_1_and_quoted_1(tmp_path, capsys):
    text = SAMPLE.replace("  trial_2:", "  1:", 1).replace("  trial_3:", "  '1':", 1)
    _episode_config(tmp_path, text, capsys, "trials.1", "keys 1 and '1' name the same trial")


def test_a_board_far_off_the_table(tmp_path, capsys):
    text = SAMPLE.replace("x: 0.15", "x: 50.0", 1)
    _episode_config(tmp_path, text, capsys, "task_board.pose.x", "value 50.0 m is outside", "on the table")


def _alias_bomb(levels: int = 9) -> str:
    """The sample config with a board pose x that aliases 9**levels numbers (about 4e8 at 9 levels)."""
    anchors = ["bomb:", "  l0: &l0 [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for k in range(1, levels + 1):
        anchors.append(f"  l{k}: &l{k} [" + ", ".join([f"*l{k - 1}"] * 9) + "]")
    return "\n".join(anchors) + "\n" + SAMPLE.replace("x: 0.15", f"x: *l{levels}", 1)


def test_a_yaml_alias_bomb_is_refused_at_once_with_a_short_message(tmp_path, capsys):
    t0 = time.perf_counter()
    line = _episode_config(tmp_path, _alias_bomb(), capsys, "expands to more than 200000 nodes", "alias bomb")
    assert time.perf_counter() - t0 < 5 and len(line) < 300  # was 52 s and a 1.26 GB line


def test_a_small_alias_and_a_self_reference():
    # Two levels (81 numbers) are within the budget: refused for the type, quoted in under 100 chars.
    with pytest.raises(InsertkitConfigError) as e:
        parse_trials(_alias_bomb(2))
    assert "expected a finite number in m" in str(e.value) and len(str(e.value)) < 250
    with pytest.raises(ConfigSyntaxError, match="refers to a node that contains it"):
        parse_trials("a: &a [1, *a]\n")


def test_error_messages_cap_what_they_quote():
    huge = "y" * 1_000_000
    text = SAMPLE.replace("x: 0.15", f"x: {huge}", 1)
    with pytest.raises(InsertkitConfigError) as e:
        parse_trials(text)
    assert len(str(e.value)) < 250 and "yyy..." in str(e.value)
    assert quoted(10**5000).startswith("<an integer of about 5001 digits")  # repr() would refuse it
    assert len(quoted(list(range(10**5)))) <= 80


def test_deep_nesting_is_refused():
    with pytest.raises(ConfigSyntaxError, match="nested"):
        parse_trials("[" * 5000 + "]" * 5000)


def test_a_config_that_is_a_folder(tmp_path):
    with pytest.raises(ConfigSyntaxError, match="cannot read the file"):
        load_trials(tmp_path)


def test_the_sample_still_loads_and_yaml_anchors_within_the_budget_work():
    doc = yaml.safe_load(SAMPLE)
    assert len(load_trials(SAMPLE_CONFIG).trials) == len(doc["trials"])
    with_anchor = SAMPLE.replace("x: 0.15", "x: &bx 0.15", 1).replace("x: 0.17", "x: *bx", 1)
    assert [t.board.pose.x for t in parse_trials(with_anchor).trials] == [0.15, 0.15, 0.15]


def test_the_board_pose_range():
    text = SAMPLE.replace("roll: 0.0", "roll: 0.5", 1)
    with pytest.raises(OutOfRangeError, match=r"pose\.roll"):
        parse_trials(text)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--policy", "teacher", "--handoff", "0.01"], "--handoff applies to last-mile policies"),
        (["--policy", "teacher", "--estimator", "truth"], "(drop --estimator)"),
        (["--config", "aic_sample", "--trials", "5"], "--trials shapes random trials"),
        (["--config", "aic_sample", "--plug", "sc"], "(drop --plug)"),
        (["--trials", "1", "--trial-timeout", "0"], "--trial-timeout 0.0: use a finite time > 0 s"),
        (["--trials", "1", "--trial-timeout", "inf"], "--trial-timeout inf"),
        # typer parses with its own copy of click: its parse errors were tracebacks (exit 1).
        (["--handoff", "abc"], "Invalid value for '--handoff'"),
        (["--bogus"], "No such option: --bogus"),
        (["--trials", "9" * 23], "use 1 to 100000 trials"),  # was: generating 1e23 trials
        (["--trials", "1", "--seed", "-1"], "--seed -1: use a seed >= 0"),
        (["--trials", "1", "--workers", "100000"], "--workers 100000: use 1 to"),
    ],
)
def test_options_that_would_be_ignored_or_are_out_of_range(args, needle, tmp_path, capsys):
    out = tmp_path / "r.json"
    _refused(["episode", *args, "--json", str(out)], capsys, needle)
    assert not any(tmp_path.iterdir())


# --- last-mile plugins that cannot be built ----------------------------------------------------------
RAISING = """
class RaisingPolicy:
    name = "raiser"

    def __init__(self):
        raise RuntimeError("no calibration for this cell\\nsecond line")
"""


def test_a_plugin_raising_in_init_is_one_line_before_any_trial(tmp_path, monkeypatch, capsys):
    install_plugin_dist(
        tmp_path, monkeypatch, "raise_policies", RAISING, "raiser = raise_policies:RaisingPolicy\n"
    )
    out = tmp_path / "runs" / "r.json"
    argv = ["episode", "--policy", "raiser", "--estimator", "truth", "--trials", "2", "--json", str(out)]
    _refused(argv, capsys, "--policy raiser: the plugin cannot be built: RuntimeError", "cell second line")
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    "meta, actor, needle",
    [
        (bytes(range(128, 256)), b"", "UnicodeDecodeError"),
        (b'{"format": "insertkit.lastmile-actor/1", "kind": "rlpd"', b"", "JSONDecodeError"),
        (
            b'{"format": "insertkit.lastmile-actor/1", "kind": "rlpd", "state_dim": %d}' % STATE_DIM,
            b"",
            "cannot be built",
        ),
    ],
    ids=["garbage policy.json", "truncated policy.json", "empty actor.pt"],
)
def test_a_broken_deploy_folder(meta, actor, needle, tmp_path, capsys):
    deploy = tmp_path / "deploy"
    deploy.mkdir()
    (deploy / "policy.json").write_bytes(meta)
    (deploy / "actor.pt").write_bytes(actor)
    out = tmp_path / "r.json"
    argv = ["episode", "--policy", "rlpd", "--policy-path", str(deploy), "--estimator", "truth"]
    _refused([*argv, "--trials", "1", "--json", str(out)], capsys, "--policy rlpd", needle)
    assert not out.exists()


# --- calibrate: outputs checked before the work, garbage calibration files ---------------------------
def test_calibrate_outputs_that_cannot_be_written(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    capture = ["calibrate", "capture", "--sim", "--views", "3", "--scale", "0.1"]
    _refused([*capture, "--out", str(blocker / "set")], capsys, "--out", "is not a folder")
    _refused([*capture, "--out", str(blocker)], capsys, "--out", "is a file; pass a folder")
    _refused(["calibrate", "run", str(tmp_path), "--out", str(blocker / "cell.yaml")], capsys, "not a folder")
    _refused(["calibrate", "run", str(tmp_path), "--out", str(tmp_path)], capsys, "is a folder; pass a file")
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


@pytest.mark.parametrize(
    "text, needle",
    [
        (bytes(range(255, 0, -1)), "not UTF-8 text"),
        (b"format: x\ncameras:\n  left: {fx: [1,", "not valid YAML"),
    ],
    ids=["garbage", "truncated"],
)
def test_calibrate_check_with_a_garbage_calibration(text, needle, tmp_path, capsys):
    cell = tmp_path / "cell.yaml"
    cell.write_bytes(text)
    out = tmp_path / "check.json"
    _refused(["calibrate", "check", str(cell), str(tmp_path), "--json", str(out)], capsys, needle)
    assert not out.exists()
