"""SROS2 on a real Jazzy: ``security:=true`` keeps the bits and keeps strangers out.

Both launch files run with ``security:=true`` (Enforce), every node in its own process and
enclave of a keystore made by ``stl-pi2 keystore`` (``security.keystore.make_keystore``):

* a short training (K = 2, N = 8) in each learning mode ends with the bits of one process;
* a short deployment in lockstep gives the verdict of ``stl-pi2 evaluate`` to 1e-9;
* beside each, probes (test/sros2_probe.py) listen to the graph's topics and publish forged
  ``/simulator/state``, commands and ``cmd_vel``: a node without an enclave and a node with
  an enclave of another keystore (named ``/stl_pi2/simulator``, node ``simulator``, sros2's
  default permissions that allow everything: the best forgery) hear nothing and no node of
  the graph matches their publishers; the graph's own
  ``observer`` enclave hears the data (the control: the probe can hear) and may not publish.
* what discovery shows of every node's topics and services lies within its grant, and a
  training node's grant allows nothing the node does not use in one of the learning modes
  (the rest of "exactly": ``security.permissions``);
* a secured deployment with ``replan:=true`` (the replanner in its enclave), with one
  controller per process and with the three in one process (``robots_per_process:=3``, one
  enclave the union of their grants), gives the verdict of ``stl-pi2 evaluate --replan`` to
  1e-9; a secured training with ``robots_per_process:=3`` keeps the bits;
* the ``operator`` enclave drives a secured ``autostart:=false`` deployment with
  ``ros2 param get/set`` and ``ros2 lifecycle set`` (the CLI takes its enclave from
  ``ROS_SECURITY_ENCLAVE_OVERRIDE``: it accepts no ``--ros-args``), and its verdict is
  evaluate's; the same commands without an enclave do not find the nodes, and the
  observer's enclave may not even create the service clients.

Needs rclpy, sros2, ``ros2 launch`` and the built, sourced package; slow:
``python -m pytest -m slow test/test_sros2.py``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("sros2")

import stl_pi2_ros  # noqa: E402
from stl_pi2_ros import cli  # noqa: E402
from stl_pi2_ros.security.keystore import SECURITY_ENV, make_keystore  # noqa: E402
from stl_pi2_ros.security.permissions import (ENCLAVE_ROOT, OBSERVER,  # noqa: E402
                                              OPERATOR, deploy_grants, training_grants)

pytestmark = pytest.mark.slow
HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
ROBOTS = ("robot1", "robot2", "robot3")
#: What the probes forge, and what they listen to, in each graph.
TRAINING_FORGE = ["/simulator/state=Float64MultiArray", "/robot1/command=Float64MultiArray",
                  "/robot1/cmd_vel=TwistStamped", "/learner/batch=Float64MultiArray"]
TRAINING_LISTEN = ["/simulator/state=Float64MultiArray", "/learner/run=String",
                   "/learner/batch=Float64MultiArray", "/robot1/command=Float64MultiArray",
                   "/learner/progress=String"]
DEPLOY_FORGE = [f"/{r}/cmd_vel=TwistStamped" for r in ROBOTS] + ["/deploy/start=Header"]
DEPLOY_LISTEN = ["/robot1/pose=PoseStamped", "/robot1/cmd_vel=TwistStamped",
                 "/monitor/verdict=String"]


def _requirements() -> str | None:
    if shutil.which("ros2") is None:
        return "needs ros2 on PATH"
    if subprocess.run(["ros2", "pkg", "prefix", "stl_pi2_ros"], capture_output=True).returncode:
        return "needs the ROS package stl_pi2_ros (build and source the workspace)"
    return None


@pytest.fixture(scope="module")
def keystores(tmp_path_factory):
    reason = _requirements()
    if reason:
        pytest.skip(reason)
    from ros_domain import domain_id
    base = tmp_path_factory.mktemp("sros2")
    ours, theirs = base / "keystore", base / "other_keystore"
    make_keystore(ours, ROBOTS, per_process=(1, 3), domain_id=domain_id())
    # another CA, and an enclave of the simulator's name with sros2's default permissions
    # (everything allowed): the strongest stranger, a valid certificate of the wrong keystore
    for cmd in (["create_keystore", str(theirs)],
                ["create_enclave", str(theirs), f"{ENCLAVE_ROOT}/simulator"]):
        subprocess.run(["ros2", "security", *cmd], env=_env(), check=True,
                       capture_output=True, timeout=120)
    return ours, theirs


def _env(**extra) -> dict:
    from ros_domain import domain_id
    env = {k: v for k, v in os.environ.items() if not k.startswith("ROS_SECURITY_")}
    env.update(ROS_DOMAIN_ID=str(domain_id()), PYTHONUNBUFFERED="1", **extra)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    return env


def start_probes(tmp: Path, keystores, listen, forge):
    """Start the stranger, the other keystore's node and the observer, each a process."""
    ours, theirs = keystores
    stop = tmp / "stop"
    common = ["--duration", "600", "--stop-file", str(stop)]
    for t in listen:
        common += ["--listen", t]
    for t in forge:
        common += ["--publish", t]
    probes = {}
    kinds = {"stranger": ({}, []),
             "other_keystore": ({**SECURITY_ENV, "ROS_SECURITY_KEYSTORE": str(theirs)},
                                ["--name", "simulator", "--ros-args", "--enclave",
                                 f"{ENCLAVE_ROOT}/simulator"]),
             "observer": ({**SECURITY_ENV, "ROS_SECURITY_KEYSTORE": str(ours)},
                          ["--graph", "--ros-args", "--enclave", f"{ENCLAVE_ROOT}/{OBSERVER}"])}
    for name, (env, args) in kinds.items():
        out = tmp / f"{name}.json"
        probes[name] = (subprocess.Popen(
            [sys.executable, str(HERE / "sros2_probe.py"), "--out", str(out), *common, *args],
            env=_env(**env), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True), out)
    return probes, stop


def stop_probes(probes, stop: Path) -> dict:
    stop.write_text("")
    results = {}
    for name, (p, out) in probes.items():
        try:
            p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        err = p.stderr.read()
        assert out.exists(), f"probe {name} wrote nothing: {err[-3000:]}"
        results[name] = json.loads(out.read_text())
    return results


def run_launch(args, timeout=600, until=None, during=None, until_output=None) -> str:
    """``ros2 launch`` until it exits, or until ``until()`` (then SIGINT, as Ctrl-C).

    ``during()``, if given, runs once the launch has started (a test's calls into it);
    ``until_output``: stop also once the launch's output holds this text.
    """
    log = tempfile.TemporaryFile("w+")
    launch = subprocess.Popen(["ros2", "launch", "stl_pi2_ros", *args], env=_env(),
                              stdout=log, stderr=subprocess.STDOUT, text=True,
                              start_new_session=True)
    try:
        if during is not None:
            during()
        deadline = time.monotonic() + timeout
        while launch.poll() is None and time.monotonic() < deadline:
            if until_output is not None:
                log.seek(0)
                seen = until_output in log.read()
                log.seek(0, os.SEEK_END)
            if (until is not None and until()) or (until_output is not None and seen):
                os.killpg(launch.pid, signal.SIGINT)
                launch.wait(timeout=60)
                break
            time.sleep(0.2)
        log.seek(0)
        out = log.read()
        if launch.poll() is None:
            raise AssertionError(f"the launch has not ended within {timeout} s: {out[-3000:]}")
    except BaseException:
        log.seek(0)
        print(log.read()[-5000:])               # what the nodes said, for the failure
        raise
    finally:
        if launch.poll() is None:
            os.killpg(launch.pid, signal.SIGINT)
            try:
                launch.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(launch.pid, signal.SIGKILL)
                launch.wait()
    return out


#: The monitor's log line of its verdict (then the verdict's JSON). The deployment tests stop
#: the launch at it (the monitor does not exit) and read the verdict from it, not from the
#: observer: on the loaded machine a secured participant's DDS handshake with another can
#: time out (Cyclone gives up after 100 s), and an observer that missed the monitor would make
#: the test wait for nothing.
MONITOR_VERDICT = "[monitor]: verdict: "


def logged_verdict(out: str) -> dict:
    """Return the verdict the monitor logged in a launch's output ``out``."""
    line = next(x for x in out.splitlines() if MONITOR_VERDICT in x)
    return json.loads(line.split(MONITOR_VERDICT, 1)[1])


def check_within_grants(seen, grants) -> None:
    """Check that what discovery showed of each node of ``grants`` is within its grant."""
    for node, g in {g.node: g for g in grants}.items():
        assert node in seen, sorted(seen)
        for key in ("publish", "subscribe", "serve", "call"):
            used, allowed = set(seen[node][key]), set(getattr(g, key))
            assert used <= allowed, (node, key, sorted(used - allowed))


def check_strangers(results, listen, forge) -> None:
    for name in ("stranger", "other_keystore"):
        r = results[name]
        assert r["refused"] == [], (name, r)           # it may create them: nobody listens
        assert r["sent"] > 100, (name, r)
        assert all(v == 0 for v in r["heard"].values()), (name, r["heard"])
        assert all(v == 0 for v in r["matched_subscribers"].values()), (name, r)
        assert all(v == 0 for v in r["matched_publishers"].values()), (name, r)
    obs = results["observer"]
    # the control: with the graph's keystore and the observer's enclave, the same probe hears
    # the data, and its permissions refuse every publisher it tries
    assert len(obs["refused"]) == len(forge), obs["refused"]
    assert obs["sent"] == 0
    return obs


def without(entry: dict, *keys) -> dict:
    return {k: v for k, v in entry.items() if k not in keys}


#: What a node uses in one learning mode only (the grant covers both).
MODE_ONLY = {"central": ("feedforward",), "robots": ("update", "block", "restore")}


@pytest.mark.parametrize("learning", ["central", "robots"])
def test_secured_training_keeps_the_bits_and_strangers_out(keystores, tmp_path, config_dir,
                                                           learning):
    K, N = 2, 8
    run = tmp_path / "run"
    probes, stop = start_probes(tmp_path, keystores, TRAINING_LISTEN, TRAINING_FORGE)
    try:
        out = run_launch(["consensus.launch.py", "security:=true", f"keystore:={keystores[0]}",
                          f"learning:={learning}", f"iterations:={K}", f"samples:={N}",
                          f"out_dir:={run}", "record_every:=1"])
    finally:
        results = stop_probes(probes, stop)
    assert out.count("Found security directory") >= 5, out[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "finished", out[-5000:]
    reference = stl_pi2_ros.train(
        stl_pi2_ros.load_scenario(config_dir / "consensus.yaml"), seed=0, iterations=K,
        samples=N, **({"cov_structure": "per_robot"} if learning == "robots" else {}))
    got = np.load(run / "theta.npz")
    np.testing.assert_array_equal(got["theta_next"], reference.theta)
    assert ([without(e, "wall_s") for e in summary["history"]]
            == [without(e, "wall_s") for e in reference.history])

    obs = check_strangers(results, TRAINING_LISTEN, TRAINING_FORGE)
    assert obs["heard"]["/simulator/state"] > 0 and obs["heard"]["/learner/run"] >= 1, obs
    # what the nodes use, as discovery showed it to the observer, against their grants
    grants = {g.node: g for g in training_grants(ROBOTS)}
    seen = obs["graph"]
    assert set(grants) <= set(seen), sorted(seen)
    for node, g in grants.items():
        for key in ("publish", "subscribe", "serve", "call"):
            used, allowed = set(seen[node][key]), set(getattr(g, key))
            assert used <= allowed, (node, key, sorted(used - allowed))
            unused = allowed - used - {"/parameter_events"}
            other = "robots" if learning == "central" else "central"
            assert all(t.rsplit("/", 1)[-1] in MODE_ONLY[other] for t in unused), \
                (node, key, sorted(unused))
    print(f"{learning}: finished with the bits of one process; observer heard "
          f"{obs['heard']}; strangers sent {results['stranger']['sent']} and "
          f"{results['other_keystore']['sent']} messages, none matched")


def test_secured_lockstep_deployment_is_exact_and_takes_no_stranger_command(
        keystores, tmp_path, consensus_run):
    run_dir, _ = consensus_run
    probes, stop = start_probes(tmp_path, keystores, DEPLOY_LISTEN, DEPLOY_FORGE)
    try:
        out = run_launch(["deploy.launch.py", f"run_dir:={run_dir}", "plant:=true",
                          "lockstep:=true", "noise:=false", "security:=true",
                          f"keystore:={keystores[0]}"], timeout=400,
                         until_output=MONITOR_VERDICT)
    finally:
        results = stop_probes(probes, stop)
    obs = check_strangers(results, DEPLOY_LISTEN, DEPLOY_FORGE)
    assert obs["heard"]["/robot1/pose"] > 0, (obs, out[-3000:])
    verdict = logged_verdict(out)
    assert cli.main(["evaluate", str(run_dir), "--runs", "1"]) == 0
    evaluation = json.loads((run_dir / "evaluation.json").read_text())
    assert verdict["held_samples"] == 0 and verdict["exact"] is True, verdict
    assert verdict["robustness"] == pytest.approx(evaluation["robustness_mean"], abs=1e-9)
    assert verdict["cost"] == pytest.approx(evaluation["cost_mean"], abs=1e-9)
    # what the deployment nodes use, as discovery showed it, lies within their grants (the
    # replanner's: test_secured_replanning_deployment_is_evaluate_replan)
    check_within_grants(obs["graph"], [g for g in deploy_grants(ROBOTS)
                                       if g.node != "/replanner"])


@pytest.mark.parametrize("per_process", [1, 3])
def test_secured_replanning_deployment_is_evaluate_replan(keystores, tmp_path, consensus_run,
                                                          run_copy, per_process):
    """``replan:=true`` with ``security:=true``: the verdict of ``evaluate --replan``.

    ``per_process`` 3: the three deploy controllers in one process, in the enclave
    ``/stl_pi2/deploy_controllers/robot1/robot2/robot3``. The strangers also forge plans.
    """
    from test_deploy_replan_processes import CONDITIONS, SMALL, assert_is_evaluation, \
        evaluate_replan_cli

    run_dir = run_copy(consensus_run[0])
    latency, noise, offset, seed = cond = CONDITIONS["consensus"]
    ev = evaluate_replan_cli(run_dir, cond, SMALL)
    forge = DEPLOY_FORGE + ["/deploy/plan=Float64MultiArray"]
    probes, stop = start_probes(tmp_path, keystores, DEPLOY_LISTEN, forge)
    args = [f"run_dir:={run_dir}", "plant:=true", "lockstep:=true", "replan:=true",
            "noise:=true", f"noise_std:={noise}", f"start_offset:={offset}",
            f"latency:={latency}", f"seed:={seed}", f"robots_per_process:={per_process}",
            "security:=true", f"keystore:={keystores[0]}"]
    args += [f"{k}:={v}" for k, v in SMALL.items()]
    try:
        out = run_launch(["deploy.launch.py", *args], timeout=400,
                         until_output=MONITOR_VERDICT)
    finally:
        results = stop_probes(probes, stop)
    enclaves = 3 + (3 if per_process == 1 else 1)       # monitor, plant, replanner; controllers
    assert out.count("Found security directory") >= enclaves, out[-3000:]
    if per_process == 3:
        assert "enclaves/stl_pi2/deploy_controllers/robot1/robot2/robot3" in out, out[-3000:]
    obs = check_strangers(results, DEPLOY_LISTEN, forge)
    assert obs["heard"]["/robot1/pose"] > 0, obs
    v = logged_verdict(out)
    assert_is_evaluation(v, ev)
    assert v["replans"] > 1
    check_within_grants(obs["graph"], deploy_grants(ROBOTS))
    print(f"robots_per_process {per_process}: verdict rho {v['robustness']:.6g} = evaluate "
          f"--replan's, {v['replans']} replans; strangers matched nobody")


def test_secured_training_with_robots_per_process_keeps_the_bits(keystores, tmp_path,
                                                                 config_dir):
    """``robots_per_process:=3``: one ``controllers`` process in the group's enclave."""
    K, N = 2, 8
    run = tmp_path / "run"
    out = run_launch(["consensus.launch.py", "security:=true", f"keystore:={keystores[0]}",
                      "robots_per_process:=3", f"iterations:={K}", f"samples:={N}",
                      f"out_dir:={run}", "record_every:=-1"])
    assert "enclaves/stl_pi2/controllers/robot1/robot2/robot3" in out, out[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "finished", out[-5000:]
    reference = stl_pi2_ros.train(stl_pi2_ros.load_scenario(config_dir / "consensus.yaml"),
                                  seed=0, iterations=K, samples=N)
    np.testing.assert_array_equal(np.load(run / "theta.npz")["theta_next"], reference.theta)


def ros2_cli(keystore, enclave, *args, timeout=60):
    """``ros2 ARGS --no-daemon`` in ``enclave`` of ``keystore`` (None: no security at all).

    ``--spin-time 2``: two seconds to discover the nodes (the default 0.5 s is short for
    secured participants on a loaded machine), for the operator and the stranger alike.

    ros2cli's own node is made by ``ros2cli.node.direct.DirectNode``, which calls
    ``rclpy.init(args=args.argv)``, and only ``ros2 run`` has an ``argv``: ``--ros-args
    --enclave`` is refused by the argument parser, so the enclave comes from
    ``ROS_SECURITY_ENCLAVE_OVERRIDE``, which rcl reads for every context.
    """
    extra = {} if enclave is None else {
        **SECURITY_ENV, "ROS_SECURITY_KEYSTORE": str(keystore),
        "ROS_SECURITY_ENCLAVE_OVERRIDE": enclave}
    return subprocess.run(["ros2", *args, "--no-daemon", "--spin-time", "2"], env=_env(**extra),
                          capture_output=True, text=True, timeout=timeout)


def transition(keystore, enclave, node, label, state, tries=3):
    """``ros2 lifecycle set NODE LABEL`` until ``ros2 lifecycle get`` says ``state``.

    A call whose DDS handshake timed out on the loaded machine hangs (ros2cli waits for the
    reply without a deadline): it is stopped after 60 s and tried again, at most ``tries``
    times, as an operator would.
    """
    for _ in range(tries):
        try:
            r = ros2_cli(keystore, enclave, "lifecycle", "set", node, label)
            if "Transitioning successful" in r.stdout:
                return
        except subprocess.TimeoutExpired:
            pass
        try:
            now = ros2_cli(keystore, enclave, "lifecycle", "get", node).stdout
        except subprocess.TimeoutExpired:
            continue
        if now.startswith(f"{state} "):
            return
    raise AssertionError(f"{node}: {label} not done in {tries} tries")


def test_the_operator_sets_parameters_and_drives_the_lifecycle_a_stranger_cannot(
        keystores, tmp_path, consensus_run, run_copy):
    """A secured ``autostart:=false`` deployment, configured and activated by the operator."""
    from lifecycle_msgs.srv import ChangeState

    run_dir = run_copy(consensus_run[0])
    ks = keystores[0]
    operator, observer = f"{ENCLAVE_ROOT}/{OPERATOR}", f"{ENCLAVE_ROOT}/{OBSERVER}"
    node1 = "/robot1/deploy_controller"
    # no probes: the strangers' forgeries are other tests' (and an observer whose DDS
    # handshake timed out on the loaded machine once heard nothing of a deployment that ran)
    done = {}

    def operate():
        # the nodes come up unconfigured: wait until the operator sees the first
        deadline = time.monotonic() + 120
        while True:
            r = ros2_cli(ks, operator, "lifecycle", "get", node1)
            if r.returncode == 0 and "unconfigured" in r.stdout:
                break
            assert time.monotonic() < deadline, (r.stdout, r.stderr[-2000:])
            time.sleep(1.0)
        # a stranger (no enclave) does not even find the node
        for cmd in (["lifecycle", "set", node1, "configure"],
                    ["param", "get", "/monitor", "sync"]):
            r = ros2_cli(ks, None, *cmd)
            assert r.returncode != 0 and "Node not found" in r.stdout + r.stderr, (cmd, r)
        # the CLI has no --ros-args: the reason ros2_cli uses the override
        r = subprocess.run(["ros2", "param", "get", "--no-daemon", "/monitor", "sync",
                            "--ros-args", "--enclave", operator], env=_env(),
                           capture_output=True, text=True, timeout=60)
        assert r.returncode != 0 and "unrecognized arguments: --ros-args" in r.stderr, r
        # the observer's enclave (of the graph's keystore) may not call the services
        ctx = rclpy.context.Context()
        old = {k: os.environ.get(k) for k in (*SECURITY_ENV, "ROS_SECURITY_KEYSTORE")}
        os.environ.update(SECURITY_ENV, ROS_SECURITY_KEYSTORE=str(ks))
        try:
            rclpy.init(context=ctx, domain_id=int(_env()["ROS_DOMAIN_ID"]),
                       args=["observer", "--ros-args", "--enclave", observer])
            node = rclpy.create_node("would_be_operator", context=ctx)
            with pytest.raises(Exception, match="failed to create client"):
                node.create_client(ChangeState, f"{node1}/change_state")
            node.destroy_node()
        finally:
            ctx.try_shutdown()
            for k, v in old.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        assert "unconfigured" in ros2_cli(ks, operator, "lifecycle", "get", node1).stdout
        for r_ in ROBOTS:
            transition(ks, operator, f"/{r_}/deploy_controller", "configure", "inactive")
        r = ros2_cli(ks, operator, "param", "get", node1, "pose_timeout")
        assert "Double value is: 0.5" in r.stdout, (r.stdout, r.stderr[-2000:])
        r = ros2_cli(ks, None, "param", "set", node1, "pose_timeout", "0.9")
        assert "Node not found" in r.stdout + r.stderr, r
        r = ros2_cli(ks, operator, "param", "set", node1, "pose_timeout", "0.7")
        assert "Set parameter successful" in r.stdout, (r.stdout, r.stderr[-2000:])
        done["pose_timeout"] = ros2_cli(ks, operator, "param", "get", node1,
                                        "pose_timeout").stdout
        for r_ in ROBOTS:
            transition(ks, operator, f"/{r_}/deploy_controller", "activate", "active")
        done["activated"] = True

    out = run_launch(["deploy.launch.py", f"run_dir:={run_dir}", "plant:=true",
                      "lockstep:=true", "noise:=false", "autostart:=false", "security:=true",
                      f"keystore:={ks}"], timeout=400, during=operate,
                     until_output=MONITOR_VERDICT)
    assert done.get("activated") and "Double value is: 0.7" in done["pose_timeout"], done
    verdict = logged_verdict(out)
    assert cli.main(["evaluate", str(run_dir), "--runs", "1", "--quiet"]) == 0
    evaluation = json.loads((run_dir / "evaluation.json").read_text())
    assert verdict["exact"] is True, verdict
    assert verdict["robustness"] == pytest.approx(evaluation["robustness_mean"], abs=1e-9)
