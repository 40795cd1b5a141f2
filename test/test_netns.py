"""tools/netns_graph.sh: the node graph with every node in a network namespace of its own.

The dry-run tests need neither root nor ROS. The others run the script for real: they need
root, ``ip`` (iproute2), rclpy and ``ros2 run stl_pi2_ros`` (a built, sourced package with
rmw_cyclonedds_cpp), and skip otherwise, naming what is missing. A training across the
namespaces (K = 2, N = 8) takes 18 to 38 s on the loaded 2-core development machine, so it and the
Ctrl-C test are ``slow`` (``pytest -m slow test/test_netns.py``), as are the strangers beside
the training and the deployment (``--deploy``, with and without ``--security``, about 50 s
each).
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "tools" / "netns_graph.sh"
#: ROS_DOMAIN_ID inside the namespaces (they are isolated; any id would do)
DOMAIN = 63


def script_env():
    """This interpreter's ``python3`` first on PATH: the one the script and the nodes use."""
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    return env


def run_script(*args, timeout=60):
    return subprocess.run(["bash", str(SCRIPT), *map(str, args)], capture_output=True,
                          text=True, env=script_env(), timeout=timeout)


# ----- without root: the node list --------------------------------------------------------------
def test_dry_run_starts_one_controller_per_robot_of_the_scenario(config_dir, tmp_path):
    r = run_script("--dry-run", "--scenario", config_dir / "consensus.yaml", "--out",
                   tmp_path / "run", "--iterations", 2, "--samples", 8, "--seed", 4,
                   "--param", "learning:=robots", "--", "-p", "record_every:=-1")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()[1:]
    roles = [line.split()[0] for line in lines]
    assert roles == ["simulator", "robot1", "robot2", "robot3", "learner"]
    addresses = [line.split()[1].rstrip(":") for line in lines]
    assert len(set(addresses)) == 5 and all(a.startswith("10.231.7.") for a in addresses)
    for line in lines:                      # every node: the same scenario, the shared param
        assert f"scenario:={config_dir / 'consensus.yaml'}" in line
        assert "-p learning:=robots" in line
        assert ("record_every:=-1" in line) == line.startswith("learner")
    assert "-r __ns:=/robot2 -p robot:=robot2" in lines[2]
    learner = lines[-1]
    for p in ("run_id:=1", f"out_dir:={tmp_path / 'run'}", "seed:=4", "iterations:=2",
              "samples:=8"):
        assert f"-p {p}" in learner
    assert not (tmp_path / "run").exists()          # a dry run creates nothing


def test_dry_run_follows_the_robots_and_the_shards(config_dir):
    r = run_script("--dry-run", "--scenario", config_dir / "navigation.yaml", "--shards", 2)
    assert r.returncode == 0, r.stderr
    roles = [line.split()[0] for line in r.stdout.splitlines()[1:]]
    assert roles == ["shard_0-simulator", "shard_0-robot1", "shard_1-simulator",
                     "shard_1-robot1", "learner"]
    assert "-p shards:=2" in r.stdout.splitlines()[-1]


def test_a_node_list_from_a_file(config_dir, tmp_path):
    nodes = tmp_path / "nodes.txt"
    nodes.write_text("# a comment\nsim simulator\n\nr1 controller -r __ns:=/robot1\n"
                     "learner learner -p deploy:=false\n")
    r = run_script("--dry-run", "--scenario", config_dir / "consensus.yaml", "--nodes", nodes)
    assert r.returncode == 0, r.stderr
    assert [line.split()[0] for line in r.stdout.splitlines()[1:]] == ["sim", "r1", "learner"]
    nodes.write_text("sim simulator\n")
    r = run_script("--dry-run", "--scenario", config_dir / "consensus.yaml", "--nodes", nodes)
    assert r.returncode == 2 and "no role 'learner'" in r.stderr


@pytest.mark.parametrize("args, words", [
    (["--samples", "many"], "--samples = 'many'"),
    (["--subnet", "8.8.8"], "private /24"),
    (["--domain-id", "300"], "--domain-id = '300'"),
    (["--frobnicate"], "unknown option '--frobnicate'"),
    (["--loss", "101"], "--loss = '101': expected an integer percentage 0..100"),
    (["--loss", "5.5"], "--loss = '5.5'"),
    (["--scenario", "nowhere.yaml"], "nowhere.yaml"),
])
def test_bad_options_are_refused(args, words):
    r = run_script("--dry-run", *args)
    assert r.returncode == 2 and words in r.stderr, r.stderr


def test_dry_run_with_security_gives_every_node_its_enclave(config_dir, tmp_path):
    from stl_pi2_ros.security import keystore as ks
    from stl_pi2_ros.security.permissions import training_grants

    keystore = tmp_path / "ks"
    (keystore / "enclaves").mkdir(parents=True)
    r = run_script("--dry-run", "--scenario", config_dir / "consensus.yaml", "--security",
                   keystore)
    assert r.returncode == 2 and "has no enclave /stl_pi2/simulator" in r.stderr, r.stderr
    for g in training_grants(["robot1", "robot2", "robot3"], shards=2):
        d = ks.enclave_dir(keystore, g.enclave)
        d.mkdir(parents=True)
        (d / "permissions.p7s").write_text("")
    r = run_script("--dry-run", "--scenario", config_dir / "consensus.yaml", "--shards", 2,
                   "--security", keystore, "--intruder", "sleep 1")
    assert r.returncode == 0, r.stderr
    lines = {line.split()[0]: line for line in r.stdout.splitlines()[1:]}
    assert "--enclave /stl_pi2/shard_1/simulator" in lines["shard_1-simulator"]
    assert "--enclave /stl_pi2/shard_0/robot2/controller" in lines["shard_0-robot2"]
    assert "--enclave /stl_pi2/learner" in lines["learner"]
    assert "enclave" not in lines["intruder"] and lines["intruder"].endswith("sleep\\ 1")


# ----- as root, for real
# --------------------------------------------------------------------------
def _requirements() -> str | None:
    if os.geteuid() != 0:
        return "needs root (network namespaces)"
    if shutil.which("ip") is None:
        return "needs ip (iproute2)"
    try:
        import rclpy  # noqa: F401
    except ImportError:
        return "needs rclpy (source ROS 2 Jazzy)"
    if shutil.which("ros2") is None:
        return "needs ros2 on PATH"
    for pkg in ("stl_pi2_ros", "rmw_cyclonedds_cpp"):
        if subprocess.run(["ros2", "pkg", "prefix", pkg], capture_output=True).returncode:
            return f"needs the ROS package {pkg} (build and source the workspace)"
    return None


@pytest.fixture(scope="module")
def netns():
    reason = _requirements()
    if reason:
        pytest.skip(reason)


def namespaces_of(pid: int) -> list[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    return [line.split()[0] for line in out.splitlines() if line.startswith(f"stlpi2-{pid}-")]


def start(*args, domain=DOMAIN):
    return subprocess.Popen(["bash", str(SCRIPT), "--domain-id", str(domain), *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=script_env())


def without(entry: dict, *keys) -> dict:
    return {k: v for k, v in entry.items() if k not in keys}


@pytest.mark.slow
def test_training_across_namespaces_equals_one_host(netns, config_dir, tmp_path):
    import stl_pi2_ros
    from stl_pi2_ros.cli import main as cli

    scenario = config_dir / "consensus.yaml"
    t0 = time.perf_counter()
    p = start("--scenario", scenario, "--out", tmp_path / "netns", "--seed", 0,
              "--iterations", 2, "--samples", 8, "--keep-logs")
    out, _ = p.communicate(timeout=600)
    wall = time.perf_counter() - t0
    assert p.returncode == 0, out[-4000:]
    assert namespaces_of(p.pid) == [], out[-2000:]
    print(f"across namespaces: {wall:.1f} s")

    assert cli(["train", str(scenario), "--seed", "0", "--iterations", "2", "--samples", "8",
                "--out", str(tmp_path / "one"), "--quiet"]) == 0
    reference = stl_pi2_ros.train(stl_pi2_ros.load_scenario(scenario), seed=0, iterations=2,
                                  samples=8)
    got = np.load(tmp_path / "netns" / "theta.npz")
    one = np.load(tmp_path / "one" / "theta.npz")
    assert sorted(got.files) == sorted(one.files)
    for k in one.files:
        np.testing.assert_array_equal(got[k], one[k], err_msg=k)
    np.testing.assert_array_equal(got["theta_next"], reference.theta)

    summary = json.loads((tmp_path / "netns" / "summary.json").read_text())
    expected = json.loads((tmp_path / "one" / "summary.json").read_text())
    assert summary["status"] == "finished"
    assert ([without(e, "wall_s") for e in summary["history"]]
            == [without(e, "wall_s") for e in expected["history"]]
            == [without(e, "wall_s") for e in reference.history])
    # the node graph also says how it learned (the one-process runner has no such choice)
    assert (summary["learning"], summary["shards"]) == ("central", 1)
    assert (without(summary, "history", "scenario_file", "learning", "shards", "settings")
            == without(expected, "history", "scenario_file", "settings"))
    # the same settings; an explicit one is named by its channel (parameter vs --option)
    given = {"seed", "iterations", "samples"}
    assert ({k: v["value"] for k, v in summary["settings"].items()}
            == {k: v["value"] for k, v in expected["settings"].items()})
    assert {k: v["from"] for k, v in summary["settings"].items() if k in given} == {
        k: "parameter" for k in given}
    assert {k: v["from"] for k, v in expected["settings"].items() if k in given} == {
        k: f"--{k}" for k in given}
    assert ({k: v for k, v in summary["settings"].items() if k not in given}
            == {k: v for k, v in expected["settings"].items() if k not in given})
    logs = tmp_path / "netns" / "logs"
    assert {f.name for f in logs.glob("*.log")} == {
        "simulator.log", "robot1.log", "robot2.log", "robot3.log", "learner.log"}
    assert "<AllowMulticast>false</AllowMulticast>" in (
        logs / "learner.cyclonedds.xml").read_text()


@pytest.mark.slow
@pytest.mark.parametrize("learning", ["central", "robots"])
def test_training_across_a_lossy_network_equals_one_host(netns, config_dir, tmp_path, learning):
    """20 % of every host's UDP dropped (nftables): the same bits as one process."""
    import stl_pi2_ros

    scenario = config_dir / "consensus.yaml"
    t0 = time.perf_counter()
    p = start("--scenario", scenario, "--out", tmp_path / "netns", "--seed", 0,
              "--iterations", 2, "--samples", 8, "--loss", 20, "--timeout", 500,
              "--param", f"learning:={learning}", "--keep-logs",
              "--", "-p", "startup_timeout:=300.0",         # node start-up on a loaded machine
              domain=DOMAIN + 3 + (learning == "robots"))
    out, _ = p.communicate(timeout=600)
    wall = time.perf_counter() - t0
    assert p.returncode == 0, out[-4000:]
    assert namespaces_of(p.pid) == [], out[-2000:]
    loss = (tmp_path / "netns" / "logs" / "loss.txt").read_text()
    total = int(loss.splitlines()[-1].split()[2])
    print(f"{learning} at 20 % loss: {wall:.1f} s, {total} UDP packets dropped")
    assert total > 0, loss                        # the rule did drop packets
    assert "learner dropped" in loss and "robot3 dropped" in loss
    reference = stl_pi2_ros.train(stl_pi2_ros.load_scenario(scenario), seed=0, iterations=2,
                                  samples=8, **({"cov_structure": "per_robot"}
                                                if learning == "robots" else {}))
    got = np.load(tmp_path / "netns" / "theta.npz")
    np.testing.assert_array_equal(got["theta_next"], reference.theta)
    summary = json.loads((tmp_path / "netns" / "summary.json").read_text())
    assert summary["status"] == "finished" and summary["learning"] == learning
    assert ([without(e, "wall_s") for e in summary["history"]]
            == [without(e, "wall_s") for e in reference.history])


def test_a_failing_learner_fails_the_script_and_leaves_nothing(netns, config_dir, tmp_path):
    nodes = tmp_path / "nodes.txt"                 # the learner alone: quick to start and fail
    nodes.write_text("learner learner\n")
    p = start("--scenario", config_dir / "consensus.yaml", "--out", tmp_path / "run",
              "--nodes", nodes, "--", "-p", "samples:=1", domain=DOMAIN + 1)
    out, _ = p.communicate(timeout=180)
    assert p.returncode == 2, out[-3000:]                  # the learner refuses N = 1
    # refused by the parameter's range (rclpy's words) or by the learner's own check
    assert "samples = 1" in out or "samples out of range" in out, out[-3000:]
    assert namespaces_of(p.pid) == []


#: What the stranger's namespace listens to and forges (test/sros2_probe.py).
STRANGER = ["--listen", "/simulator/state=Float64MultiArray", "--listen", "/learner/run=String",
            "--listen", "/robot1/command=Float64MultiArray",
            "--publish", "/simulator/state=Float64MultiArray",
            "--publish", "/robot1/command=Float64MultiArray",
            "--publish", "/robot1/cmd_vel=TwistStamped"]


def _stranger(tmp_path, domain, security, topics):
    """``(netns_graph.sh args, report path, intruder command)`` of a stranger's namespace.

    With ``security`` the three robots' keystore is made for ``domain`` and passed on.
    """
    import shlex

    args = []
    if security:
        pytest.importorskip("sros2")
        from stl_pi2_ros.security.keystore import make_keystore
        make_keystore(tmp_path / "ks", ["robot1", "robot2", "robot3"], domain_id=domain)
        args = ["--security", tmp_path / "ks"]
    report = tmp_path / "stranger.json"
    probe = shlex.join([sys.executable, str(ROOT / "test" / "sros2_probe.py"), "--out",
                        str(report), "--duration", "600", *topics])
    return args, report, probe


@pytest.mark.slow
@pytest.mark.parametrize("security", [False, True], ids=["open", "sros2"])
def test_a_namespace_without_an_enclave_neither_hears_nor_reaches_the_graph(
        netns, config_dir, tmp_path, security):
    """A stranger's namespace without an enclave neither hears nor reaches the graph.

    The stranger is in a namespace of its own on the graph's bridge, a unicast peer of every
    node. Without security it hears the states (the control: it can);
    with ``--security`` it hears nothing, no node matches its forged ``/simulator/state``,
    command or ``cmd_vel``, and the training ends with the bits of one process.
    """
    import stl_pi2_ros
    domain = DOMAIN + 3
    args, report, probe = _stranger(tmp_path, domain, security, STRANGER)
    p = start("--scenario", config_dir / "consensus.yaml", "--out", tmp_path / "run",
              "--seed", 0, "--iterations", 2, "--samples", 8, *args, "--intruder", probe,
              "--keep-logs", domain=domain)
    out, _ = p.communicate(timeout=600)
    assert p.returncode == 0, out[-4000:]
    assert namespaces_of(p.pid) == [], out[-2000:]
    r = json.loads(report.read_text())
    assert r["sent"] > 100, r
    if not security:            # (its forgeries may have changed this run: no bits checked)
        assert r["heard"]["/simulator/state"] > 0 and r["heard"]["/learner/run"] >= 1, r
        assert r["matched_subscribers"]["/simulator/state"] >= 3, r     # the controllers
        return
    reference = stl_pi2_ros.train(stl_pi2_ros.load_scenario(config_dir / "consensus.yaml"),
                                  seed=0, iterations=2, samples=8)
    np.testing.assert_array_equal(np.load(tmp_path / "run" / "theta.npz")["theta_next"],
                                  reference.theta)
    assert all(v == 0 for v in r["heard"].values()), r
    assert all(v == 0 for v in r["matched_subscribers"].values()), r
    assert all(v == 0 for v in r["matched_publishers"].values()), r
    print(f"stranger: sent {r['sent']} forged messages, heard {r['heard']}, matched nobody")


#: What the stranger of the deployment listens to and forges: the robots' commands (the
#: plant's inputs) and a robot's pose (the monitor's and controllers' inputs).
DEPLOY_STRANGER = ["--listen", "/robot1/pose=PoseStamped", "--listen",
                   "/robot1/cmd_vel=TwistStamped", "--listen", "/monitor/verdict=String",
                   "--publish", "/robot1/cmd_vel=TwistStamped",
                   "--publish", "/robot2/cmd_vel=TwistStamped",
                   "--publish", "/robot1/pose=PoseStamped"]


def test_dry_run_of_the_deployment_gives_each_node_its_host_and_enclave(consensus_run,
                                                                        tmp_path):
    from stl_pi2_ros.security import keystore as ks
    from stl_pi2_ros.security.permissions import deploy_grants

    run_dir, _ = consensus_run
    keystore = tmp_path / "ks"
    for e in [g.enclave for g in deploy_grants(["robot1", "robot2", "robot3"])] + [
            "/stl_pi2/observer"]:
        d = ks.enclave_dir(keystore, e)
        d.mkdir(parents=True)
        (d / "permissions.p7s").write_text("")
    r = run_script("--dry-run", "--deploy", run_dir, "--security", keystore, "--out",
                   tmp_path / "out")
    assert r.returncode == 0, r.stderr
    lines = {line.split()[0]: line for line in r.stdout.splitlines()[1:]}
    assert list(lines) == ["monitor", "robot1", "robot2", "robot3", "plant", "verdict"]
    c = lines["robot2"]
    for words in ("stl_pi2_ros deploy_controller", "--enclave /stl_pi2/robot2/deploy_controller",
                  "-r __ns:=/robot2 -p robot:=robot2", f"-p run_dir:={run_dir}",
                  "-p sync:=true", "-p autostart:=true", "-p add_drift:=false",
                  r"-r \~/cmd_vel:=/robot2/cmd_vel"):
        assert words in c, (words, c)
    assert "-p lockstep:=true -p add_drift:=true -p noise:=false" in lines["plant"]
    assert r"-r \~/verdict:=/monitor/verdict" in lines["monitor"]
    assert "ros2 topic echo --once" in lines["verdict"] and "/monitor/verdict" in lines["verdict"]
    assert "scenario:=" not in r.stdout
    (ks.enclave_dir(keystore, "/stl_pi2/plant") / "permissions.p7s").unlink()
    r = run_script("--dry-run", "--deploy", run_dir, "--security", keystore)
    assert r.returncode == 2 and "has no enclave /stl_pi2/plant" in r.stderr, r.stderr
    r = run_script("--dry-run", "--deploy", tmp_path)
    assert r.returncode == 2 and "no scenario.yaml" in r.stderr, r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("security", [False, True], ids=["open", "sros2"])
def test_a_namespace_without_an_enclave_neither_hears_nor_commands_the_deployment(
        netns, consensus_run, run_copy, tmp_path, security):
    """A stranger's namespace neither hears the deployment nor moves its robots.

    ``netns_graph.sh --deploy``: the monitor, three deploy controllers and the plant in
    lockstep, each on a host of its own, and a stranger on the bridge, without an enclave,
    forging ``/robot1/cmd_vel``, ``/robot2/cmd_vel`` (the plant's inputs) and ``/robot1/pose``
    (the monitor's and the controllers') every 20 ms. The control, without security: it hears
    the poses, the commands and the verdict, the plant and the monitor match its forgeries,
    and the verdict is not ``stl-pi2 evaluate``'s (or the monitor rejected its poses). With
    ``--security``: it hears nothing, matches nobody, and the verdict is evaluate's to 1e-9.
    """
    run_dir = run_copy(consensus_run[0])
    domain = DOMAIN + 5
    args, report, probe = _stranger(tmp_path, domain, security, DEPLOY_STRANGER)
    p = start("--deploy", run_dir, "--out", tmp_path / "out", *args, "--intruder", probe,
              "--timeout", 400, "--keep-logs", domain=domain)
    out, _ = p.communicate(timeout=500)
    assert p.returncode == 0, out[-4000:]
    assert namespaces_of(p.pid) == [], out[-2000:]
    verdict = json.loads((tmp_path / "out" / "verdict.json").read_text())
    r = json.loads(report.read_text())
    from stl_pi2_ros.cli import main as cli
    assert cli(["evaluate", str(run_dir), "--runs", "1", "--quiet"]) == 0
    evaluation = json.loads((run_dir / "evaluation.json").read_text())
    assert r["sent"] > 100 and verdict["exact"] is True, (r, verdict)
    reached = (abs(verdict["robustness"] - evaluation["robustness_mean"]) > 1e-6
               or sum(verdict["rejected_poses"].values()) > 0)
    print(f"{'sros2' if security else 'open'}: verdict rho {verdict['robustness']:.6g} "
          f"(evaluate {evaluation['robustness_mean']:.6g}), rejected "
          f"{verdict['rejected_poses']}; stranger sent {r['sent']}, heard {r['heard']}, "
          f"matched {r['matched_subscribers']}")
    if not security:
        assert r["heard"]["/robot1/pose"] > 0 and r["heard"]["/monitor/verdict"] >= 1, r
        assert r["matched_subscribers"]["/robot1/cmd_vel"] >= 1, r          # the plant
        assert r["matched_subscribers"]["/robot1/pose"] >= 2, r     # monitor, controllers
        assert reached, (verdict, evaluation)
        return
    assert not reached, (verdict, evaluation)
    assert verdict["robustness"] == pytest.approx(evaluation["robustness_mean"], abs=1e-9)
    assert verdict["cost"] == pytest.approx(evaluation["cost_mean"], abs=1e-9)
    assert all(v == 0 for v in r["heard"].values()), r
    assert all(v == 0 for v in r["matched_subscribers"].values()), r
    assert all(v == 0 for v in r["matched_publishers"].values()), r


@pytest.mark.slow
def test_ctrl_c_stops_the_graph_and_leaves_nothing(netns, config_dir, tmp_path):
    p = start("--scenario", config_dir / "consensus.yaml", "--out", tmp_path / "run",
              "--iterations", 50, "--samples", 8, domain=DOMAIN + 2)
    deadline = time.monotonic() + 120
    while not (tmp_path / "run" / "summary.json").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert p.poll() is None, p.communicate()[0][-3000:]
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=60)
    assert p.returncode == 130, out[-3000:]
    assert namespaces_of(p.pid) == []
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "interrupted", out[-3000:]
