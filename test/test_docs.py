"""The documentation's own checks, without Sphinx: links resolve, the README stays short, and
CI runs the README's test command.

Every relative link of ``README.md``, ``CHANGELOG.md`` and ``docs/*.md`` must name a file that
exists; a ``#anchor`` must be a heading of the target file, by GitHub's rule for heading
anchors (the rule ``docs/conf.py`` gives myst-parser, so the site and GitHub agree). The Sphinx
build (``sphinx-build -W``) checks the links between pages again, with the API reference.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README_MAX_LINES = 250

#: ``[text](target)`` and ``![alt](target)``, target without spaces; an optional "title"
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^\s*(```|~~~)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
_GITHUB_CLEAN = re.compile(r"[^\w\u4e00-\u9fff\- ]")


def pages() -> list[Path]:
    return [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]


def prose_lines(text: str):
    """``(line number, line)`` outside fenced code blocks, with inline code removed."""
    fenced = False
    for i, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            yield i, re.sub(r"`[^`]*`", "", line)


def heading_text(raw: str) -> str:
    """The text GitHub slugs: inline code as its content, link text without its target,
    emphasis marks (``*``) outside code dropped.
    """
    parts = re.split(r"`([^`]*)`", raw)               # odd items are inline code
    parts = [p if i % 2 else re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", p).replace("*", "")
             for i, p in enumerate(parts)]
    return "".join(parts)


def slug(title: str) -> str:
    """GitHub's heading anchor (myst-parser's ``github`` preset)."""
    return _GITHUB_CLEAN.sub("", title.lower().replace(" ", "-"))


def anchors(path: Path) -> set[str]:
    """Every heading anchor of a Markdown file; repeated headings get ``-1``, ``-2``, ..."""
    seen: dict[str, int] = {}
    out = set()
    fenced = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        m = None if fenced else HEADING.match(line)
        if m:
            s = slug(heading_text(m.group(2)))
            n = seen.get(s, 0)
            seen[s] = n + 1
            out.add(s if n == 0 else f"{s}-{n}")
    return out


def included(path: Path) -> Path | None:
    """The file a page only includes (``docs/CHANGELOG.md`` shows ``../CHANGELOG.md``)."""
    m = re.search(r"```\{include\}\s+(\S+)", path.read_text(encoding="utf-8"))
    return (path.parent / m.group(1)).resolve() if m else None


def broken_links(page: Path) -> list[str]:
    bad = []
    for i, line in prose_lines(page.read_text(encoding="utf-8")):
        for target in LINK.findall(line):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):       # http:, mailto:, ...
                continue
            file_part, _, anchor = target.partition("#")
            dest = (page.parent / file_part).resolve() if file_part else page
            where = f"{page.relative_to(ROOT)}:{i}: {target}"
            if not dest.exists():
                shown = dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest
                bad.append(f"{where}: no file {shown}")
                continue
            if anchor and dest.suffix == ".md":
                source = included(dest) or dest
                if anchor not in anchors(source):
                    bad.append(f"{where}: no heading with the anchor #{anchor} in "
                               f"{source.relative_to(ROOT)}")
    return bad


@pytest.mark.parametrize("page", pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page):
    assert page.exists(), page
    bad = broken_links(page)
    assert not bad, "\n".join(bad)


def test_the_readme_is_at_most_250_lines():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines; at most {README_MAX_LINES}"


def test_ci_runs_the_readmes_test_command_verbatim():
    """The README's second command, after its venv line, is a line of ``.ci/run``."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme[readme.index("## Two commands"):]
    blocks = re.findall(r"```bash\n(.*?)\n```", section, flags=re.S)
    test_cmd = next(b for b in blocks if "pytest" in b)
    venv = "python3 -m venv .venv && . .venv/bin/activate && "
    assert test_cmd.startswith(venv), test_cmd
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    assert test_cmd[len(venv):] in ci


def test_every_docs_page_is_in_the_site():
    """A page of ``docs/`` is in the Sphinx toctree of ``docs/index.md`` (Sphinx warns of a
    page outside it too, but only when the site is built).
    """
    index = (ROOT / "docs" / "index.md").read_text(encoding="utf-8")
    tree = set(re.findall(r"^([\w-]+)$", index, flags=re.M))
    for page in (ROOT / "docs").glob("*.md"):
        if page.stem != "index":
            assert page.stem in tree, f"docs/{page.name} is not in the toctree of docs/index.md"


# ----- the checker itself finds what it must find ---------------------------------------------
def test_the_checker_finds_a_missing_file_and_a_missing_anchor(tmp_path, monkeypatch):
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text("# A page\n\n## Several hosts\n\n## `x` and *y*\n")
    page = tmp_path / "README.md"
    page.write_text(
        "[ok](docs/a.md) [ok](docs/a.md#several-hosts) [ok](docs/a.md#x-and-y) [ok](#top)\n"
        "# Top\n"
        "[web](https://example.com/x.md) `[code](nowhere.md)`\n"
        "```\n[fenced](nowhere.md)\n```\n"
        "[gone](docs/b.md) [bad anchor](docs/a.md#one-host) ![img](docs/img/none.png)\n")
    bad = broken_links(page)
    assert [b.split(": ")[1] for b in bad] == ["docs/b.md", "docs/a.md#one-host",
                                               "docs/img/none.png"], bad


def test_github_slugs():
    assert slug(heading_text("§6 Feedforward")) == "6-feedforward"
    assert slug(heading_text("§4 The transform S, and S outside [0, 1]")) == \
        "4-the-transform-s-and-s-outside-0-1"
    assert slug(heading_text("§11 `t_c` for the three-robot scenario")) == \
        "11-t_c-for-the-three-robot-scenario"
    assert slug(heading_text("Topics, services and QoS")) == "topics-services-and-qos"


#: a path of this repository named in the text: ``stl_pi2_ros/...``, ``test/...``, ...
REPO_PATH = re.compile(r"(?<![\w./-])((?:stl_pi2_ros|test|benchmarks|tools|config|launch)/"
                       r"[\w./-]*[\w/])")


def stale_paths(page: Path) -> list[str]:
    """Repository paths named in a page (code spans included) that do not exist; a path with
    a ``<placeholder>`` or a wildcard is skipped.
    """
    bad = []
    for i, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1):
        for m in REPO_PATH.finditer(line):
            path = m.group(1)
            after = line[m.end():m.end() + 2]
            if "<" in after or "*" in after:         # numba-<hash>, test_deploy_*.py
                continue
            if not (ROOT / path).exists():
                bad.append(f"{page.relative_to(ROOT)}:{i}: {path}")
    return bad


@pytest.mark.parametrize("page", [p for p in pages() if p.name != "CHANGELOG.md"],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_named_repository_paths_exist(page):
    """The pages describe today's layout: every file or folder they name exists (the
    CHANGELOG may name what is gone).
    """
    bad = stale_paths(page)
    assert not bad, "\n".join(bad)


def test_the_path_checker_finds_a_stale_path(tmp_path, monkeypatch):
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    (tmp_path / "stl_pi2_ros" / "core").mkdir(parents=True)
    (tmp_path / "stl_pi2_ros" / "core" / "pi2.py").write_text("")
    page = tmp_path / "README.md"
    page.write_text("`stl_pi2_ros/core/pi2.py` and `stl_pi2_ros/pi2.py`; test/test_<x>.py\n")
    assert stale_paths(page) == ["README.md:1: stl_pi2_ros/pi2.py"]
