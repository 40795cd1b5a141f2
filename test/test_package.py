"""Package metadata: a team as maintainer, a placeholder address, honest dependencies."""

import ast
import xml.etree.ElementTree as ET

import pytest

TEAM = "stl_pi2_ros maintainers"


def _setup_keywords(root):
    tree = ast.parse((root / "setup.py").read_text())
    call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call)
                and getattr(n.func, "id", "") == "setup")
    return {k.arg: k.value for k in call.keywords}


def test_maintainer_is_the_team_with_an_example_com_address(config_dir):
    root = config_dir.parent
    m = ET.parse(root / "package.xml").getroot().find("maintainer")
    assert m.text == TEAM and m.get("email").endswith("@example.com")
    kw = _setup_keywords(root)
    assert kw["maintainer"].value == TEAM
    assert kw["maintainer_email"].value == m.get("email")
    assert "example.com" in (root / "README.md").read_text()


def test_catkin_pkg_accepts_the_manifest(config_dir):
    package = pytest.importorskip("catkin_pkg.package")
    p = package.parse_package(str(config_dir.parent / "package.xml"))
    p.validate()
    assert [m.name for m in p.maintainers] == [TEAM]
    assert "python3-ruamel.yaml" in [d.name for d in p.exec_depends]


def test_decision_citations_exist(config_dir):
    """Every ``docs/decisions.md §n`` cited in code, configs and tests is an entry there."""
    import re

    root = config_dir.parent
    text = (root / "docs" / "decisions.md").read_text()
    entries = set(re.findall(r"^## §(\d+) ", text, flags=re.M))
    assert entries == {str(i) for i in range(1, len(entries) + 1)}
    cited = set()
    for folder in ("stl_pi2_ros", "config", "test", "launch"):
        for f in (root / folder).rglob("*"):
            if f.suffix in (".py", ".yaml"):
                body = f.read_text()
                assert f.name == "test_package.py" or "NOTES " not in body, f
                for m in re.finditer(r"decisions\.md((?:,? ?(?:and )?§\d+)+)", body):
                    cited |= set(re.findall(r"§(\d+)", m.group(1)))
                cited |= set(re.findall(r"^\* \w[\w ]* \(§(\d+)\)", body, flags=re.M))
    assert cited and cited <= entries, sorted(cited - entries)


def test_test_domains_are_exclusive_between_processes(monkeypatch):
    """Two processes never hold the same DDS domain (test/ros_domain.py)."""
    monkeypatch.delenv("STL_PI2_TEST_DOMAIN", raising=False)
    import os
    import subprocess
    import sys
    from pathlib import Path

    from ros_domain import domain_id

    env = dict(os.environ)
    env["PYTHONPATH"] = str(Path(__file__).parent)
    mine = domain_id()
    other = subprocess.run([sys.executable, "-c",
                            "import ros_domain; print(ros_domain.domain_id())"],
                           env=env, capture_output=True, text=True, check=True)
    assert mine == domain_id() and int(other.stdout) != mine


def test_pyyaml_is_no_dependency(config_dir):
    """Every YAML goes through ``scenario/yaml12.py`` (YAML 1.2): no module, launch file, test
    or benchmark imports PyYAML, and neither setup.py nor package.xml asks for it.
    """
    root = config_dir.parent
    files = [p for d in ("stl_pi2_ros", "launch", "test", "benchmarks", "tools")
             for p in sorted((root / d).rglob("*.py"))]
    assert len(files) > 50
    importers = []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n == "yaml" or n.startswith("yaml.") for n in names):
                importers.append(str(path.relative_to(root)))
    assert importers == []
    assert "pyyaml" not in (root / "setup.py").read_text().lower()
    assert "python3-yaml<" not in (root / "package.xml").read_text()


def test_nodes_use_no_private_rclpy_attributes(config_dir):
    """The nodes read rclpy's public API only (``_parameter_overrides`` was read once)."""
    import re

    root = config_dir.parent
    private = re.compile(r"\b_(parameter_overrides|parameters|descriptors|"
                         r"on_set_parameters_callbacks|context|executor)\b")
    nodes = sorted((root / "stl_pi2_ros" / "nodes").glob("*.py"))
    found = [f"{p.name}: {m.group(0)}" for p in nodes for m in private.finditer(p.read_text())]
    assert found == []
