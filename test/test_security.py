"""The SROS2 grants, policy and keystore command without ROS (``stl_pi2_ros.security``).

The grants are checked against names written out by hand for the consensus robots (a
reference, not the source: the module derives them from ``graph/protocol.py`` and
``deploy/names.py``), against each other (whatever a node reads, another node publishes), and
the policy XML against the grants. test/test_sros2.py checks them against what the nodes do.
"""

from __future__ import annotations

import ast
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from stl_pi2_ros import cli
from stl_pi2_ros.errors import ConfigError
from stl_pi2_ros.security import keystore as ks
from stl_pi2_ros.security.permissions import (HIDDEN_SERVICES, HIDDEN_TOPICS, LIFECYCLE_SERVICES,
                                              PARAMETER_SERVICES, deploy_grants, enclave_of,
                                              enclaves, observer_grant, operator_grant,
                                              process_enclave, process_grants,
                                              scenario_grants, training_grants)

ROBOTS = ("robot1", "robot2", "robot3")
PKG = Path(__file__).resolve().parents[1] / "stl_pi2_ros"


def by_node(grants):
    return {g.node: g for g in grants}


def own(node, names):
    return {f"{node}/{s}" for s in names}


def test_the_training_grants_of_one_shard_by_hand():
    g = by_node(training_grants(ROBOTS))
    assert sorted(g) == ["/learner", "/robot1/controller", "/robot2/controller",
                         "/robot3/controller", "/simulator"]
    sim = g["/simulator"]
    assert set(sim.publish) == {"/simulator/state", "/simulator/trajectory", "/simulator/status",
                                "/clock", *HIDDEN_TOPICS,
                                *(f"/{r}/{x}" for r in ROBOTS for x in ("pose", "path"))}
    assert set(sim.subscribe) == {"/learner/batch", "/learner/run",
                                  *(f"/{r}/command" for r in ROBOTS)}
    assert set(sim.serve) == {"/simulator/run_batch", "/simulator/reset",
                              *own("/simulator", HIDDEN_SERVICES)}
    assert sim.call == ()
    c = g["/robot2/controller"]
    assert set(c.publish) == {"/robot2/command", "/robot2/block", "/robot2/status",
                              "/robot2/cmd_vel", *HIDDEN_TOPICS}
    assert set(c.subscribe) == {"/robot2/feedforward", "/robot2/restore", "/learner/update",
                                "/simulator/state", "/learner/run", "/clock"}
    assert set(c.serve) == own("/robot2/controller", HIDDEN_SERVICES)
    learner = g["/learner"]
    assert set(learner.publish) == {
        "/learner/batch", "/learner/update", "/learner/run", "/learner/progress",
        "/learner/cost", "/learner/robustness", "/learner/lam", *HIDDEN_TOPICS,
        *(f"/{r}/{x}" for r in ROBOTS for x in ("feedforward", "restore"))}
    assert set(learner.subscribe) == {"/simulator/trajectory", "/simulator/status", "/clock",
                                      *(f"/{r}/{x}" for r in ROBOTS for x in ("block", "status"))}
    assert set(learner.call) == {"/simulator/run_batch", "/simulator/reset"}
    assert c.enclave == "/stl_pi2/robot2/controller" and learner.enclave == "/stl_pi2/learner"
    # a robot's controller may not publish another robot's command
    assert "/robot1/command" not in c.publish and "/robot1/feedforward" not in c.subscribe


def test_shards_put_each_simulator_and_its_controllers_in_its_prefix():
    g = by_node(training_grants(ROBOTS, shards=2))
    assert sorted(g) == sorted(["/learner", "/shard_0/simulator", "/shard_1/simulator"]
                               + [f"/shard_{k}/{r}/controller" for k in (0, 1) for r in ROBOTS])
    assert "/clock" in g["/shard_0/simulator"].publish
    assert "/clock" not in g["/shard_1/simulator"].publish         # shard 0 owns sim time
    assert "/shard_1/simulator/state" in g["/shard_1/robot3/controller"].subscribe
    assert "/shard_0/simulator/state" not in g["/shard_1/robot3/controller"].subscribe
    assert "/learner/run" in g["/shard_1/robot3/controller"].subscribe        # not sharded
    assert {"/shard_0/simulator/run_batch", "/shard_1/simulator/run_batch"} <= set(
        g["/learner"].call)
    assert "/shard_1/robot1/feedforward" in g["/learner"].publish


def test_the_deploy_grants_by_hand():
    g = by_node(deploy_grants(ROBOTS))
    assert sorted(g) == ["/monitor", "/plant", "/replanner", "/robot1/deploy_controller",
                         "/robot2/deploy_controller", "/robot3/deploy_controller"]
    poses = {f"/{r}/{x}" for r in ROBOTS for x in ("pose", "odom")}
    delayed = {f"/{r}/pose_delayed" for r in ROBOTS}
    c = g["/robot1/deploy_controller"]
    assert set(c.publish) == {"/robot1/cmd_vel", "/robot1/policy_input", "/robot1/plan_stats",
                              "/deploy/ready", "/robot1/deploy_controller/transition_event",
                              *HIDDEN_TOPICS}
    assert set(c.subscribe) == poses | delayed | {"/deploy/start", "/clock", "/deploy/plan"}
    assert set(c.serve) == own("/robot1/deploy_controller", HIDDEN_SERVICES + LIFECYCLE_SERVICES)
    plant = g["/plant"]
    assert set(plant.subscribe) == {*(f"/{r}/cmd_vel" for r in ROBOTS), "/deploy/ready",
                                    "/monitor/ack", "/deploy/replanner_ack"}
    assert set(plant.publish) == poses | delayed | {"/deploy/start", "/clock", *HIDDEN_TOPICS}
    mon = g["/monitor"]
    assert set(mon.publish) == {"/monitor/robustness", "/monitor/verdict", "/monitor/ack",
                                "/deploy/start", "/deploy/ready", *HIDDEN_TOPICS}
    assert set(mon.subscribe) == poses | {*(f"/{r}/policy_input" for r in ROBOTS),
                                          *(f"/{r}/plan_stats" for r in ROBOTS),
                                          "/deploy/start", "/clock"}
    rp = g["/replanner"]
    assert set(rp.publish) == {"/deploy/plan", "/deploy/ready", "/deploy/replanner_ack",
                               *HIDDEN_TOPICS}
    assert set(rp.subscribe) == poses | {*(f"/{r}/policy_input" for r in ROBOTS),
                                         "/deploy/start", "/clock"}
    assert set(mon.serve) == {"/monitor/start", *own("/monitor", HIDDEN_SERVICES)}
    # only a robot's own controller may command it
    commanders = [n for n, x in g.items() if "/robot2/cmd_vel" in x.publish]
    assert commanders == ["/robot2/deploy_controller"]


@pytest.mark.parametrize("grants", [training_grants(ROBOTS), training_grants(ROBOTS, 3),
                                    deploy_grants(ROBOTS)], ids=["training", "shards", "deploy"])
def test_what_a_node_reads_another_publishes_and_each_service_has_its_server(grants):
    published = {t for g in grants for t in g.publish}
    served = {s for g in grants for s in g.serve}
    for g in grants:
        assert set(g.subscribe) <= published, (g.node, sorted(set(g.subscribe) - published))
        assert set(g.call) <= served, g.node
    # and what is published has a reader in the graph or is an output for users
    read = {t for g in grants for t in g.subscribe}
    outputs = {t for t in published - read
               if t.startswith(("/learner/", "/monitor/")) or t.endswith(
                   ("/pose", "/path", "/odom", "/cmd_vel", "/transition_event"))}
    assert published - read - outputs <= set(HIDDEN_TOPICS), sorted(published - read - outputs)


def test_the_observer_reads_everything_and_publishes_nothing_of_the_graph():
    grants = training_grants(ROBOTS) + deploy_grants(ROBOTS)
    obs = observer_grant(grants)
    assert set(obs.subscribe) == {t for g in grants for t in g.publish}
    assert set(obs.publish) == set(HIDDEN_TOPICS) and obs.call == ()
    assert all(s.startswith("/*/") for s in obs.serve)
    names = [g.enclave for g in scenario_grants(ROBOTS)]
    assert len(names) == len(set(names)) == 5 + 6 + 2 and "/stl_pi2/observer" in names


def test_the_operator_calls_parameters_lifecycle_and_start_and_nothing_else():
    grants = training_grants(ROBOTS) + deploy_grants(ROBOTS)
    op = operator_grant(grants)
    nodes = [g.node for g in grants]
    assert set(op.call) == ({f"{n}/{s}" for n in nodes for s in PARAMETER_SERVICES}
                            | {f"/{r}/deploy_controller/{s}" for r in ROBOTS
                               for s in LIFECYCLE_SERVICES} | {"/monitor/start"})
    assert "/simulator/run_batch" not in op.call and "/learner/get_type_description" not in op.call
    assert set(op.publish) == set(HIDDEN_TOPICS) and op.subscribe == ()
    assert op.enclave == "/stl_pi2/operator" and all(s.startswith("/*/") for s in op.serve)
    # every service it calls is served by a node of the graph
    assert set(op.call) <= {s for g in grants for s in g.serve}


def test_a_shared_process_has_one_enclave_with_its_robots_grants_as_profiles():
    robots = ROBOTS + ("robot4", "robot5")
    own = by_node(training_grants(robots, shards=2) + deploy_grants(robots))
    shared = process_grants(robots, 2, shards=2)
    groups = enclaves(shared)
    assert list(groups) == [
        "/stl_pi2/shard_0/controllers/robot1/robot2", "/stl_pi2/shard_1/controllers/robot1/robot2",
        "/stl_pi2/deploy_controllers/robot1/robot2",
        "/stl_pi2/shard_0/controllers/robot3/robot4", "/stl_pi2/shard_1/controllers/robot3/robot4",
        "/stl_pi2/deploy_controllers/robot3/robot4"]       # robot5 alone: its node's enclave
    assert [g.node for g in groups["/stl_pi2/shard_1/controllers/robot3/robot4"]] == [
        "/shard_1/robot3/controller", "/shard_1/robot4/controller"]
    for g in shared:            # each profile is the node's own grant, in the shared enclave
        mine = own[g.node]
        assert (g.publish, g.subscribe, g.serve, g.call) == (
            mine.publish, mine.subscribe, mine.serve, mine.call)
        assert g.enclave != mine.enclave == enclave_of(g.node)
    assert process_grants(robots, 1) == []
    assert process_enclave("deploy_controllers", ["robot5"]) == "/stl_pi2/robot5/deploy_controller"
    assert process_enclave("controllers", ["robot5"], "/shard_1") == \
        "/stl_pi2/shard_1/robot5/controller"
    # the keystore's grants: every node's own enclave and those of each R asked for
    all_grants = enclaves(scenario_grants(ROBOTS, per_process=(1, 2, 3)))
    assert "/stl_pi2/deploy_controllers/robot1/robot2/robot3" in all_grants
    assert "/stl_pi2/controllers/robot1/robot2" in all_grants
    assert "/stl_pi2/robot3/deploy_controller" in all_grants
    assert not any("robot2/robot3" in e and "robot1" not in e for e in all_grants)


def test_bad_robots_and_shards_are_refused():
    for robots, text in (((), "no robots"), (("robot1", "robot1"), "twice"),
                         (("robot 1",), "ROS name"), (("1robot",), "ROS name")):
        with pytest.raises(ValueError, match=text):
            training_grants(robots)
    with pytest.raises(ValueError, match="shards = 0"):
        training_grants(ROBOTS, 0)
    with pytest.raises(ValueError, match="fully qualified"):
        enclave_of("learner")


def test_the_policy_names_each_enclave_and_its_names():
    grants = scenario_grants(ROBOTS)
    root = ET.fromstring(ks.policy_xml(grants))
    assert root.tag == "policy" and root.get("version") == "0.2.0"
    enclaves = root.find("enclaves")
    assert [e.get("path") for e in enclaves] == [g.enclave for g in grants]
    for e, g in zip(enclaves, grants):
        (profile,) = e.find("profiles")
        assert (profile.get("ns"), profile.get("node")) == (g.namespace, g.name)
        got = {}
        for item in profile:
            rule = next(k for k in ("publish", "subscribe", "reply", "request")
                        if k in item.attrib)
            assert item.get(rule) == "ALLOW"
            got[rule] = tuple(x.text for x in item)
        want = {"publish": g.publish, "subscribe": g.subscribe, "reply": g.serve,
                "request": g.call}
        assert got == {k: v for k, v in want.items() if v}


def test_a_shared_enclave_has_one_profile_per_node_of_its_process():
    grants = scenario_grants(ROBOTS, per_process=(3,))
    root = ET.fromstring(ks.policy_xml(grants))
    paths = [e.get("path") for e in root.find("enclaves")]
    assert paths == list(enclaves(grants)) and len(paths) == len(set(paths))
    (shared,) = [e for e in root.find("enclaves")
                 if e.get("path") == "/stl_pi2/deploy_controllers/robot1/robot2/robot3"]
    profiles = shared.find("profiles")
    assert [(x.get("ns"), x.get("node")) for x in profiles] == [
        (f"/{r}", "deploy_controller") for r in ROBOTS]
    own = by_node(deploy_grants(ROBOTS))
    for x, r in zip(profiles, ROBOTS):       # each profile: the node's own grant, whole
        published = [t.text for item in x if item.get("publish") for t in item]
        assert published == list(own[f"/{r}/deploy_controller"].publish)


def test_the_training_nodes_name_their_topics_with_the_protocol_constants():
    """The training nodes name every topic with ``protocol``'s constants.

    The grants use those constants: in a publisher's or subscription's name the only literals
    are ``/`` and a node's own ``~/<leaf>`` of a ``protocol.TOPIC_*``. A literal
    ``"command"`` would be a name the grants do not follow.
    """
    from stl_pi2_ros.graph import protocol

    own_leaves = {f"~/{v.rsplit('/', 1)[1]}" for k, v in vars(protocol).items()
                  if k.startswith("TOPIC_")}
    found = 0
    for module in ("controller", "simulator", "learner"):
        tree = ast.parse((PKG / "nodes" / f"{module}.py").read_text())
        for call in ast.walk(tree):
            if not isinstance(call, ast.Call):
                continue
            f = call.func
            name = f.id if isinstance(f, ast.Name) else getattr(f, "attr", "")
            where = {"pub": 2, "sub": 2, "create_publisher": 1, "create_subscription": 1,
                     "mine": 0}.get(name)
            if where is None or len(call.args) <= where:
                continue
            found += 1
            for node in ast.walk(call.args[where]):
                if isinstance(node, ast.Constant) and isinstance(node.value, str):
                    assert set(node.value) <= {"/"} or node.value in own_leaves, \
                        (module, call.lineno, node.value)
    assert found >= 30          # the calls were found


def test_keystore_without_sros2_fails_on_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(ks, "sros2_missing", lambda: "the Python package sros2 is not "
                        "importable: " + ks.INSTALL_HINT)
    with pytest.raises(ConfigError, match="sros2 is not importable"):
        ks.make_keystore(tmp_path / "k", ROBOTS)
    assert cli.main(["keystore", str(tmp_path / "k"), "config/consensus.yaml"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("stl-pi2: error: cannot make the keystore")
    assert "ros-jazzy-sros2" in err
    assert (tmp_path / "k").exists() is False                 # nothing written


def test_keystore_domain_and_shards_are_checked(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(ks, "sros2_missing", lambda: None)
    with pytest.raises(ConfigError, match="domain id 300"):
        ks.make_keystore(tmp_path, ROBOTS, domain_id=300)
    monkeypatch.setenv("ROS_DOMAIN_ID", "x")
    with pytest.raises(ConfigError, match="ROS_DOMAIN_ID = 'x'"):
        ks.make_keystore(tmp_path, ROBOTS)
    assert cli.main(["keystore", str(tmp_path), "config/consensus.yaml", "--shards", "0"]) == 2
    assert "shards = 0" in capsys.readouterr().err
    for bad, words in (("two", "--robots-per-process 'two': expected integers >= 1"),
                       ("0", "robots_per_process = 0: expected an integer >= 1")):
        assert cli.main(["keystore", str(tmp_path), "config/consensus.yaml",
                         "--robots-per-process", bad]) == 2
        assert words in capsys.readouterr().err


def _fake_enclave(keystore: Path, enclave: str) -> None:
    d = ks.enclave_dir(keystore, enclave)
    d.mkdir(parents=True)
    for f in ks.ENCLAVE_FILES:
        (d / f).write_text("")


def test_launch_security_gives_each_node_its_enclave_or_names_what_is_missing(
        tmp_path, monkeypatch):
    monkeypatch.delenv("ROS_SECURITY_KEYSTORE", raising=False)
    with pytest.raises(ValueError, match="needs a keystore: keystore:=DIR"):
        ks.launch_security("", ["/learner"])
    with pytest.raises(ValueError, match="is not an SROS2 keystore"):
        ks.launch_security(str(tmp_path), ["/learner"])
    _fake_enclave(tmp_path, "/stl_pi2/learner")
    with pytest.raises(ValueError, match="has no enclave /stl_pi2/robot1/controller"):
        ks.launch_security(str(tmp_path), ["/learner", "/robot1/controller"])
    with pytest.raises(ValueError, match="has no enclave /stl_pi2/shard_1/controllers/robot1/"
                                         "robot2 .*SCENARIO --robots-per-process 2"):
        ks.process_security(str(tmp_path), "controllers", ["robot1", "robot2"], 2, "/shard_1")
    _fake_enclave(tmp_path, "/stl_pi2/deploy_controllers/robot1/robot2")
    how = ks.process_security(str(tmp_path), "deploy_controllers", ["robot1", "robot2"], 2)
    assert how["ros_arguments"] == ["--enclave", "/stl_pi2/deploy_controllers/robot1/robot2"]
    monkeypatch.setenv("ROS_SECURITY_KEYSTORE", str(tmp_path))
    how = ks.launch_security("", ["/learner"])["/learner"]
    assert how["ros_arguments"] == ["--enclave", "/stl_pi2/learner"]
    assert how["additional_env"] == {"ROS_SECURITY_ENABLE": "true",
                                     "ROS_SECURITY_STRATEGY": "Enforce",
                                     "ROS_SECURITY_KEYSTORE": str(tmp_path)}


def test_the_launch_files_refuse_security_without_a_keystore(tmp_path, monkeypatch,
                                                             launch_module):
    """Without ROS: the launch files' helper, imported from the file."""
    monkeypatch.delenv("ROS_SECURITY_KEYSTORE", raising=False)
    for name in ("consensus", "deploy"):
        mod = launch_module(name)
        with pytest.raises(RuntimeError, match="security:=true: keystore .* has no enclave "
                                               "/stl_pi2/robot1/controller"):
            (tmp_path / "enclaves").mkdir(exist_ok=True)
            mod.secure_node(str(tmp_path), "/robot1", "controller")
        _fake_enclave(tmp_path, f"/stl_pi2/robot9/{name}")
        how = mod.secure_node(str(tmp_path), "robot9", name)
        assert how["ros_arguments"] == ["--enclave", f"/stl_pi2/robot9/{name}"]
