"""The shipped config/: one source of truth between scenario files and node params files."""


import pytest

from stl_pi2_ros.core.pi2 import PI2Config
from stl_pi2_ros.scenario.yaml12 import load_file

#: Settings of the method: they belong to the scenario file, never to a params file.
METHOD = {f for f in PI2Config.__dataclass_fields__} | {
    "seed", "base_law", "record_every", "lam", "pi2", "recording", "dt", "horizon", "task"}


@pytest.mark.parametrize("name", ["consensus_params.yaml", "navigation_params.yaml"])
def test_params_files_hold_only_node_settings(config_dir, name):
    params = load_file(config_dir / name)
    for node, section in params.items():
        keys = set(section["ros__parameters"])
        assert not keys & METHOD, (node, sorted(keys & METHOD))
        assert (config_dir / section["ros__parameters"]["scenario"]).is_file()


def test_launch_arguments_override_only_when_given(config_dir, launch_module):
    mod = launch_module("consensus")
    assert {"iterations", "samples", "base_law", "record_every", "seed"} <= set(mod.LEARNER_ARGS)
    assert mod.robots_of(str(config_dir / "consensus.yaml")) == ["robot1", "robot2", "robot3"]
    ld = mod.generate_launch_description()
    defaults = {a.name: a.default_value for a in ld.entities if hasattr(a, "default_value")}
    assert all(defaults[n] == [] or defaults[n][0].text == "" for n in mod.LEARNER_ARGS)


def test_one_resolver_for_file_arguments(config_dir, tmp_path, monkeypatch):
    """``scenario/files.py`` (no rclpy) resolves the nodes' and the launch files' file
    arguments: a path, or a name in config/ with or without ``.yaml``.
    """
    import subprocess
    import sys

    from stl_pi2_ros.errors import ConfigError
    from stl_pi2_ros.scenario import files

    assert files.config_dir() == config_dir                 # the source tree's, run from here
    assert files.default_scenario() == str(config_dir / "consensus.yaml")
    for name in ("navigation.yaml", "navigation", str(config_dir / "navigation.yaml")):
        assert files.resolve_scenario(name).resolve() == (config_dir / "navigation.yaml")
    assert files.resolve_params("consensus_params") == config_dir / "consensus_params.yaml"
    mine = tmp_path / "navigation.yaml"
    mine.write_text("x: 1\n")
    monkeypatch.chdir(tmp_path)                             # a file here wins over config/'s
    assert files.resolve_scenario("navigation.yaml") == mine.relative_to(tmp_path)
    with pytest.raises(ConfigError, match=r"no such scenario file \(nor a scenario in .*"
                                          r"'consensus.yaml', .*'navigation.yaml'"):
        files.resolve_scenario("consensus_noisy")
    with pytest.raises(ConfigError, match=r"no such params file \(nor a params file in .*"
                                          r"\['consensus_params.yaml', "
                                          r"'navigation_params.yaml'\]"):
        files.resolve_params(str(tmp_path / "nope.yaml"))
    with pytest.raises(ConfigError, match="expected the path of a scenario file"):
        files.resolve_scenario("")
    # importable without rclpy (the launch process imports it)
    code = ("import sys; import stl_pi2_ros.scenario.files; "
            "sys.exit('rclpy' in sys.modules or 'launch' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code], cwd=config_dir.parent).returncode == 0

    # the launch files and the nodes resolve nothing themselves
    root = config_dir.parent
    for path in sorted((root / "launch").glob("*.launch.py")) + [
            root / "stl_pi2_ros" / "nodes" / "common.py"]:
        assert "get_package_share_directory" not in path.read_text(), path
    consensus = (root / "launch" / "consensus.launch.py").read_text()
    assert "from stl_pi2_ros.scenario.files import" in consensus


def test_navigation_launch_includes_the_graph_launch(config_dir, launch_module):
    mod = launch_module("navigation")
    from launch.actions import IncludeLaunchDescription

    ld = mod.generate_launch_description()
    include, = [e for e in ld.entities if isinstance(e, IncludeLaunchDescription)]
    assert [k for k, _ in include.launch_arguments] == ["scenario", "params_file"]
    names = [a.name for a in ld.get_launch_arguments()]      # the included file's too
    assert {"scenario", "params_file", "seed", "iterations", "shards", "learning"} <= set(names)
    defaults = {a.name: a.default_value[0].text for a in ld.entities
                if hasattr(a, "default_value")}
    assert defaults == {"scenario": "navigation.yaml", "params_file": "navigation_params.yaml"}
