"""The shipped config/: one source of truth between scenario files and node params files."""

import importlib.util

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


def test_launch_arguments_override_only_when_given(config_dir):
    pytest.importorskip("launch")
    pytest.importorskip("launch_ros")
    path = config_dir.parent / "launch" / "consensus.launch.py"
    spec = importlib.util.spec_from_file_location("graph_launch", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert {"iterations", "samples", "base_law", "record_every", "seed"} <= set(mod.LEARNER_ARGS)
    assert mod.robots_of(str(config_dir / "consensus.yaml")) == ["robot1", "robot2", "robot3"]
    ld = mod.generate_launch_description()
    defaults = {a.name: a.default_value for a in ld.entities if hasattr(a, "default_value")}
    assert all(defaults[n] == [] or defaults[n][0].text == "" for n in mod.LEARNER_ARGS)
