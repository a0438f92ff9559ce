"""The documentation: the MkDocs site builds with ``--strict`` (a broken link or anchor, a page
missing from the nav or an API module that does not exist fails it), and every relative link of
README.md names a file of the repository (and, with ``#anchor``, a heading of that page)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from markdown.extensions.toc import slugify

ROOT = Path(__file__).resolve().parents[1]


def test_mkdocs_build_strict(tmp_path):
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")  # Material's end-of-life banner, not a problem of ours
    site = tmp_path / "site"
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, f"mkdocs build --strict failed (exit {result.returncode}):\n{output}"
    assert (site / "index.html").is_file(), output
    assert (site / "api" / "policies" / "index.html").is_file(), output


def _headings(path: Path) -> set[str]:
    """The anchors MkDocs gives the headings of a Markdown page (outside code blocks)."""
    anchors, fenced = set(), False
    for line in path.read_text().splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and (match := re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)):
            anchors.add(slugify(match.group(1), "-"))
    return anchors


def _readme_links() -> list[str]:
    text = (ROOT / "README.md").read_text()
    text = re.sub(r"```.*?```", "", text, flags=re.S)  # code blocks hold no links
    return re.findall(r"\]\(([^)\s]+)\)", text)


def test_readme_links_resolve():
    links = [link for link in _readme_links() if not re.match(r"[a-z]+:", link)]  # relative ones
    assert links, "README.md has no relative links: is the link pattern still right?"
    broken = []
    for link in links:
        target, _, anchor = link.partition("#")
        path = (ROOT / target) if target else ROOT / "README.md"
        if not path.exists():
            broken.append(f"{link}: no file {path.relative_to(ROOT)}")
        elif anchor and path.suffix == ".md" and anchor not in _headings(path):
            broken.append(f"{link}: no heading with anchor #{anchor} in {path.relative_to(ROOT)}")
    assert not broken, "broken links in README.md:\n" + "\n".join(broken)


def test_readme_keeps_the_quick_start_commands():
    # .ci/run runs "the README's test command": the quick start names both commands verbatim.
    text = (ROOT / "README.md").read_text()
    assert "bash scripts/setup.sh && .venv/bin/isp quickstart" in text
    assert ".venv/bin/python -m pytest -n 2 -q" in text
