"""Port and plug-pose estimators by name: built-ins and third-party entry points, one mechanism with the
last-mile plugins (`insertkit.plugins`); the CLI has no per-estimator code."""

import json

import pytest

from insertkit.episodes import estimators
from insertkit.lastmile import registry
from insertkit.tools.cli import main
from insertkit.tools.episode_cmd import staged_options
from tests.conftest import install_plugin_dist

# A third party's port estimator: the true port moved 0.2 mm along the port's x axis, with its own CLI
# options (none) and its own privileged label.
PLUGIN = """
import numpy as np

from insertkit.episodes.estimators import truth_of
from insertkit.episodes.privileged import PORT_TRUTH


class OffsetPort:
    name = "offset"
    privileged = (PORT_TRUTH,)

    def __init__(self, offset_m=2e-4):
        self.offset_m = offset_m

    def estimate(self, cell):
        T = truth_of(cell, "port estimator 'offset'").port().world_T_port.copy()
        T[:3, 3] += T[:3, 0] * self.offset_m
        return T, np.eye(6) * 1e-8
"""


@pytest.fixture
def offset_dist(tmp_path, monkeypatch):
    install_plugin_dist(
        tmp_path,
        monkeypatch,
        "offset_estimators",
        PLUGIN,
        "offset = offset_estimators:OffsetPort\nmissing = offset_estimators_gone:Nope\n",
        group=estimators.PORT_GROUP,
    )


def test_builtins_and_the_cli_values_each_estimator_reads():
    assert {"truth", "noisy", "tracker"} <= set(estimators.port_estimators())
    assert {"nominal", "truth", "vision"} <= set(estimators.plug_pose_estimators())
    assert estimators.port_estimators()["tracker"].source == "builtin"
    noisy = staged_options(0.04, "noisy", "vision", 0.2, 0.5, 60.0)
    assert noisy["estimator_options"] == pytest.approx(
        {"pos_sigma": 2e-4, "rot_sigma": 0.5 * 3.141592653589793 / 180}
    )
    assert staged_options(0.04, "tracker", "vision", 0.2, 0.5, 60.0, "oracle")["estimator_options"] == {
        "detector": "oracle"
    }
    assert staged_options(0.04, "truth", "truth", 0.2, 0.5, 60.0)["estimator_options"] == {}
    assert staged_options(0.04, "tracker", "vision", 0.1, 0.1, 60.0, retrack=False)["retrack"] is False
    assert "retrack" not in staged_options(0.04, "noisy", "vision", 0.1, 0.1, 60.0, retrack=False)


def test_unknown_names_list_what_is_available():
    with pytest.raises(estimators.UnknownEstimatorError, match=r"available: noisy, tracker, truth"):
        estimators.port_estimator("guess")
    with pytest.raises(estimators.UnknownEstimatorError, match=r"plug-pose estimator 'guess'.*nominal"):
        estimators.plug_pose_estimator("guess")


def test_a_third_party_estimator_runs_in_a_staged_episode_labelled_as_it_says(offset_dist, tmp_path):
    found = estimators.port_estimators()
    assert found["offset"].source == "offset-estimators"
    assert estimators.privileged_inputs("offset", "vision") == ["port truth"]
    with pytest.raises(estimators.EstimatorUnavailableError, match=r"offset-estimators.*cannot be loaded"):
        found["missing"].load(estimators.EstimatorUnavailableError)
    assert "offset" not in registry.available()  # another group: not a last-mile policy
    out = tmp_path / "run.json"
    run = "episode --policy geometric --trials 1 --plug sc --seed 5 --estimator offset --plug-pose truth"
    main([*run.split(), "--handoff", "0.01", "--json", str(out)])
    doc = json.loads(out.read_text())
    assert doc["privileged"] == ["port truth", "plug truth"]
    rec = doc["records"][0]
    assert rec["staged"]["pipeline"]["estimator"] == "offset" and rec["abort_reason"] is None
    # the plugin's estimate is the one the pipeline planned with: its 0.2 mm, lateral
    assert rec["staged"]["port_estimate"]["lateral_mm"] == pytest.approx(0.2, abs=1e-9)


def test_the_cli_refuses_an_estimator_that_cannot_load_in_one_line(offset_dist, capsys):
    with pytest.raises(SystemExit) as e:
        main(["episode", "--policy", "geometric", "--trials", "1", "--estimator", "missing"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "port estimator 'missing'" in err[0]
