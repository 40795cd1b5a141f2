"""An SROS2 keystore for a scenario's robots: the policy XML and sros2's artifacts.

``stl-pi2 keystore DIR SCENARIO`` writes ``DIR/policy.xml`` (sros2's policy format, one
enclave per grant of ``permissions.scenario_grants``) and runs
``ros2 security generate_artifacts -k DIR -p DIR/policy.xml``: sros2 creates the keystore if
``DIR`` is not one yet (its CAs and governance, as ``ros2 security create_keystore``), an
enclave per policy enclave (``create_enclave``: key and certificate) and each enclave's
``permissions.xml`` signed (``create_permission``). sros2 maps the ROS names to DDS topics
(``rt/``, ``rq/...Request``, ``rr/...Reply``); the policy names ROS names only.

The permissions are for one DDS domain, ``ROS_DOMAIN_ID`` at creation (``--domain-id``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path
from xml.sax.saxutils import escape

from ..errors import ConfigError
from .permissions import Grant, enclaves, scenario_grants

#: The policy file written into the keystore directory.
POLICY_FILE = "policy.xml"
#: What a user installs (binary Jazzy) for ``security:=true``.
INSTALL_HINT = ("install ros-jazzy-sros2 and ros-jazzy-rmw-cyclonedds-cpp and source "
                "/opt/ros/jazzy/setup.bash")


def policy_xml(grants: list[Grant]) -> str:
    """Return the sros2 policy (version 0.2.0) of ``grants``: a profile each, in its enclave.

    The grants of one enclave (``permissions.enclaves``: the nodes of a shared process) are
    the profiles of that enclave; sros2 makes one DDS grant of them, their union. Every name
    is absolute, so a profile's ``ns`` and ``node`` only document whose it is.
    """
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<policy version="0.2.0">',
             "  <enclaves>"]
    for enclave, members in enclaves(grants).items():
        lines += [f'    <enclave path="{escape(enclave)}">', "      <profiles>"]
        for g in members:
            lines.append(f'        <profile ns="{escape(g.namespace)}" node="{escape(g.name)}">')
            for tag, item, rule, names in (("topics", "topic", "publish", g.publish),
                                           ("topics", "topic", "subscribe", g.subscribe),
                                           ("services", "service", "reply", g.serve),
                                           ("services", "service", "request", g.call)):
                if names:
                    lines.append(f'          <{tag} {rule}="ALLOW">')
                    lines += [f"            <{item}>{escape(n)}</{item}>" for n in names]
                    lines.append(f"          </{tag}>")
            lines.append("        </profile>")
        lines += ["      </profiles>", "    </enclave>"]
    lines += ["  </enclaves>", "</policy>", ""]
    return "\n".join(lines)


def write_policy(directory, grants: list[Grant]) -> Path:
    """Write ``directory/policy.xml`` atomically; return its path."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    path = d / POLICY_FILE
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(policy_xml(grants))
    os.replace(tmp, path)
    return path


def sros2_missing() -> str | None:
    """Say why sros2's ``ros2 security`` cannot be run here, or return None."""
    try:
        import sros2  # noqa: F401
    except ImportError:
        return f"the Python package sros2 is not importable: {INSTALL_HINT}"
    if shutil.which("ros2") is None:
        return f"no ros2 command on PATH: {INSTALL_HINT}"
    return None


def make_keystore(directory, robots, *, shards: int = 1, per_process=(1,),
                  domain_id: int | None = None, extra: tuple[Grant, ...] = (),
                  timeout: float = 600.0) -> list[Grant]:
    """Make (or complete) the keystore ``directory`` for ``robots``; return the grants.

    ``per_process``: the ``robots_per_process`` values to make the shared processes'
    enclaves for (``permissions.process_grants``; every node's own enclave is always made);
    ``domain_id``: the DDS domain the permissions allow (default ``ROS_DOMAIN_ID``, else 0);
    ``extra``: more grants (a benchmark's own nodes). Raises ``ConfigError`` (one line) if
    sros2 is missing or ``ros2 security`` fails.
    """
    grants = scenario_grants(robots, shards, per_process) + list(extra)
    if domain_id is None:
        text = os.environ.get("ROS_DOMAIN_ID", "") or "0"
        try:
            domain_id = int(text)
        except ValueError:
            raise ConfigError(f"ROS_DOMAIN_ID = {text!r}: expected an integer 0..232") from None
    if not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
        raise ConfigError(f"domain id {domain_id!r}: expected an integer 0..232")
    why = sros2_missing()
    if why:
        raise ConfigError(f"cannot make the keystore {directory}: {why}")
    policy = write_policy(directory, grants)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    cmd = ["ros2", "security", "generate_artifacts", "-k", str(Path(directory).resolve()),
           "-p", str(policy.resolve())]
    try:
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise ConfigError(f"{' '.join(cmd)}: no answer within {timeout:.0f} s") from None
    if done.returncode != 0:
        last = (done.stderr.strip() or done.stdout.strip()).splitlines()[-1:] or ["no output"]
        raise ConfigError(f"{' '.join(cmd)} failed (exit {done.returncode}): {last[0]}")
    missing = [g.enclave for g in grants if not enclave_ready(directory, g.enclave)]
    if missing:
        raise ConfigError(f"ros2 security generate_artifacts left no permissions for "
                          f"{missing[0]} in {directory}")
    return grants


def enclave_dir(keystore, enclave: str) -> Path:
    """Return the directory of ``enclave`` in ``keystore`` (``enclaves/<path>``, sros2's)."""
    return Path(keystore) / "enclaves" / enclave.lstrip("/")


#: The files rcl needs in an enclave's directory.
ENCLAVE_FILES = ("cert.pem", "key.pem", "permissions.p7s", "governance.p7s",
                 "identity_ca.cert.pem", "permissions_ca.cert.pem")


def enclave_ready(keystore, enclave: str) -> bool:
    """Tell whether ``keystore`` holds every file rcl needs for ``enclave``."""
    d = enclave_dir(keystore, enclave)
    return all((d / f).exists() for f in ENCLAVE_FILES)


def missing_enclave(keystore, enclaves, make: str = "SCENARIO") -> str | None:
    """Return a one-line refusal naming the first of ``enclaves`` ``keystore`` lacks, or None.

    ``make``: the arguments of ``stl-pi2 keystore`` after the directory that make them.
    """
    if not keystore:
        return ("security:=true needs a keystore: keystore:=DIR or ROS_SECURITY_KEYSTORE "
                f"(make one with: stl-pi2 keystore DIR {make})")
    if not (Path(keystore) / "enclaves").is_dir():
        return (f"keystore {keystore} is not an SROS2 keystore (make one with: stl-pi2 "
                f"keystore {keystore} {make})")
    for e in enclaves:
        if not enclave_ready(keystore, e):
            return (f"keystore {keystore} has no enclave {e} (made for other robots? make it "
                    f"with: stl-pi2 keystore {keystore} {make})")
    return None


#: The environment of every node with ``security:=true`` (with ``ROS_SECURITY_KEYSTORE``).
SECURITY_ENV = {"ROS_SECURITY_ENABLE": "true", "ROS_SECURITY_STRATEGY": "Enforce"}


def enclave_security(keystore: str, enclave: str, make: str = "SCENARIO") -> dict:
    """Return what a launch file gives a process to run in ``enclave`` of ``keystore``.

    ``{"additional_env": {...}, "ros_arguments": ["--enclave", enclave]}``. ``keystore``: the
    ``keystore:=`` argument, empty for ``ROS_SECURITY_KEYSTORE``. Raises ``ValueError`` (one
    line, ``missing_enclave``) if the keystore lacks the enclave. The enclave is passed as
    ``--enclave`` (Jazzy's rcl reads ``ROS_SECURITY_ENCLAVE_OVERRIDE`` or that argument, not
    ``ROS_SECURITY_ENCLAVE``); it is the process's (its rclpy context's), so every node of
    the process runs in it.
    """
    keystore = keystore or os.environ.get("ROS_SECURITY_KEYSTORE", "")
    keystore = os.path.abspath(keystore) if keystore else ""
    why = missing_enclave(keystore, [enclave], make)
    if why:
        raise ValueError(why)
    return {"additional_env": {**SECURITY_ENV, "ROS_SECURITY_KEYSTORE": keystore},
            "ros_arguments": ["--enclave", enclave]}


def launch_security(keystore: str, nodes) -> dict[str, dict]:
    """Return ``enclave_security`` of each node of ``nodes`` in its own enclave.

    ``nodes``: fully qualified names; the result is ``{node: {"additional_env": {...},
    "ros_arguments": [...]}}``.
    """
    from .permissions import enclave_of

    return {n: enclave_security(keystore, enclave_of(n)) for n in nodes}


def process_security(keystore: str, executable: str, robots, per_process: int,
                     prefix: str = "") -> dict:
    """Return ``enclave_security`` of a process of several robots' controllers.

    ``executable``: ``controllers`` or ``deploy_controllers``, ``robots``: its robots (one
    group of ``robots_per_process:=per_process``), ``prefix``: its shard's. Its enclave is
    ``permissions.process_enclave``, made by ``stl-pi2 keystore DIR SCENARIO
    --robots-per-process per_process``.
    """
    from .permissions import process_enclave

    return enclave_security(keystore, process_enclave(executable, robots, prefix),
                            f"SCENARIO --robots-per-process {per_process}")
