"""The plugin registry scans a group's entry points once per import path: repeated lookups by name
(last-mile policies, port estimators) do not rescan, and a distribution put on the path later is found."""

from insertkit import plugins
from insertkit.episodes import estimators
from insertkit.lastmile import registry
from tests.conftest import install_plugin_dist


def _counting(monkeypatch) -> list[str]:
    """The groups `insertkit.plugins` scans from now on, one entry per scan; the cache starts empty."""
    scans: list[str] = []
    scan = plugins.entry_points

    def counted(*, group: str):
        scans.append(group)
        return scan(group=group)

    monkeypatch.setattr(plugins, "entry_points", counted)
    plugins.declared.cache_clear()
    return scans


def test_lookups_by_name_scan_each_group_once(monkeypatch):
    scans = _counting(monkeypatch)
    for _ in range(3):
        registry.load("search")
        registry.create("geometric")
        estimators.port_estimator("truth")
        estimators.plug_pose_estimator("nominal")
    assert sorted(scans) == sorted(
        [registry.ENTRY_POINT_GROUP, estimators.PORT_GROUP, estimators.PLUG_POSE_GROUP]
    )


def test_a_distribution_put_on_the_path_later_is_found(tmp_path, monkeypatch):
    scans = _counting(monkeypatch)
    assert "late_policy" not in registry.available()
    install_plugin_dist(
        tmp_path,
        monkeypatch,
        "late_pkg",
        "class Late:\n    name = 'late_policy'\n    def reset(self, task, handoff): pass\n"
        "    def act(self, obs): return [0.0] * 6\n",
        "late_policy = late_pkg:Late",
    )
    assert registry.available()["late_policy"].source == "late-pkg"
    assert registry.load("late_policy").__name__ == "Late"
    assert scans == [registry.ENTRY_POINT_GROUP] * 2  # once before, once on the new path, then cached
