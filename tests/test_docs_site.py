"""The README and the documentation site: what a newcomer reads, and that it builds.

The README is the five-minute introduction: short, its test command exactly the one CI runs,
no dated measurements (those live in ``benchmarks/README.md``, the history in
``CHANGELOG.md``), every image it shows present and small. The site (``mkdocs.yml``) must
build with ``mkdocs build --strict`` and its API reference must have a page for every module
of ``orchestrator``, ``cranking``, ``estimation`` and ``diagnosis``, on which every public
name the module defines appears, so that a new module or name is not silently left out. CI sets
``CRANK_REQUIRE_DOCS=1`` (``.ci/run``), so a missing mkdocs fails there instead of skipping.
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
API_PACKAGES = ("orchestrator", "cranking", "estimation", "diagnosis")
MAX_README_LINES = 150
MAX_IMAGE_BYTES = 200_000


def _readme_test_command() -> str:
    text = README.read_text(encoding="utf-8")
    blocks = re.findall(r"```bash\n(.*?)\n```", text, flags=re.S)
    (command,) = [b for b in blocks if "pytest" in b]
    return command.strip()


def _ci_test_command() -> str:
    lines = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    (command,) = [line for line in lines if line.startswith("python3 -m venv")]
    return command.strip()


def test_readme_test_command_is_the_ci_command() -> None:
    assert _readme_test_command() == _ci_test_command()


def test_readme_is_short_and_undated() -> None:
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= MAX_README_LINES
    months = "Jan|Feb|Mar|Apr|May|Jun|Jul|Aug|Sep|Oct|Nov|Dec"
    dated = re.findall(rf"\b\d{{1,2}} (?:{months})[a-z]* \d{{4}}\b|\b20\d\d-\d\d-\d\d\b", text)
    assert dated == [], "dated measurements belong in benchmarks/README.md"
    assert "load average" not in text
    hashes = re.findall(r"`[0-9a-f]{7,40}`", text)
    assert hashes == [], "commit hashes belong in benchmarks/README.md or CHANGELOG.md"
    for section in ("## Set-up and the two commands", "## What you get", "## The commands"):
        assert section in text
    commands = ("crank simulate", "crank campaign", "crank estimate", "crank diagnose")
    for command in (*commands, "python -m orchestrator run"):
        assert f"| `{command}` |" in text, command


def _linked(page: Path) -> list[Path]:
    text = page.read_text(encoding="utf-8")
    return [page.parent / t for t in re.findall(r"\]\(([^)#:]+?)\)", text)]


@pytest.mark.parametrize(
    "page", [README, ROOT / "docs" / "tutorial.md", ROOT / "docs" / "index.md"], ids=str
)
def test_links_and_images_exist(page: Path) -> None:
    for target in _linked(page):
        assert target.exists(), f"{page.name} links to missing {target}"
        if target.suffix == ".png":
            assert target.stat().st_size < MAX_IMAGE_BYTES, target


def test_every_guide_page_is_in_the_nav() -> None:
    """A page of docs/ left out of mkdocs.yml's nav is built but found by no one (and mkdocs
    only says so at INFO level, which --strict lets pass)."""
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    missing = [p.name for p in sorted((ROOT / "docs").glob("*.md")) if f": {p.name}\n" not in nav]
    assert missing == [], f"add to mkdocs.yml's nav: {missing}"


def _modules(package: str) -> list[str]:
    names = [package]
    for path in sorted((ROOT / package).glob("*.py")):
        if path.stem not in ("__init__", "__main__"):
            names.append(f"{package}.{path.stem}")
    return names


def test_every_module_has_a_reference_page_in_the_nav() -> None:
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    modules = [m for p in API_PACKAGES for m in _modules(p)]
    assert len(modules) > 40
    for module in modules:
        page = ROOT / "docs" / "api" / f"{module}.md"
        assert page.exists(), f"no API page for {module}: add docs/api/{module}.md"
        assert f"::: {module}\n" in page.read_text(encoding="utf-8"), page
        assert f": api/{module}.md\n" in nav, f"docs/api/{module}.md is not in mkdocs.yml's nav"
    pages = {p.stem for p in (ROOT / "docs" / "api").glob("*.md")} - {"index"}
    assert pages == set(modules), "an API page without its module"


def _public_names(module: str) -> list[str]:
    """The names a module defines at its top level that do not start with ``_``."""
    package, _, leaf = module.partition(".")
    path = ROOT / package / f"{leaf or '__init__'}.py"
    names: list[str] = []
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.append(node.name)
        elif isinstance(node, ast.Assign):
            names += [t.id for t in node.targets if isinstance(t, ast.Name)]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.append(node.target.id)
    return [n for n in names if not n.startswith("_")]


def _exports(package: str) -> list[str]:
    """The package's ``__all__`` (a literal list in its ``__init__.py``), or none."""
    tree = ast.parse((ROOT / package / "__init__.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets
        ):
            return list(ast.literal_eval(node.value))
    return []


def test_package_pages_link_every_export() -> None:
    """Each name of a package's ``__all__`` links to its definition (a broken link fails the
    strict build)."""
    for package in API_PACKAGES:
        page = (ROOT / "docs" / "api" / f"{package}.md").read_text(encoding="utf-8")
        missing = [n for n in _exports(package) if not re.search(rf"\[`{n}`\]\[\w", page)]
        assert missing == [], f"docs/api/{package}.md does not link the exports {missing}"


def _mkdocs() -> str | None:
    exe = Path(sys.executable).with_name("mkdocs")
    return str(exe) if exe.exists() else shutil.which("mkdocs")


def test_site_builds_strict(tmp_path: Path) -> None:
    mkdocs = _mkdocs()
    if mkdocs is None:
        if os.environ.get("CRANK_REQUIRE_DOCS") == "1":
            pytest.fail("mkdocs is not installed (pip install -e '.[docs]')")
        pytest.skip("mkdocs is not installed (pip install -e '.[docs]')")
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    done = subprocess.run(
        [mkdocs, "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    master = (site / "api" / "orchestrator.master" / "index.html").read_text(encoding="utf-8")
    assert 'id="orchestrator.master.Master.run"' in master  # the docstrings were rendered
    for module in (m for p in API_PACKAGES for m in _modules(p)):
        page = (site / "api" / module / "index.html").read_text(encoding="utf-8")
        missing = [n for n in _public_names(module) if f'id="{module}.{n}"' not in page]
        assert missing == [], f"{module}: public names not in its reference page: {missing}"
    tutorial = (site / "tutorial" / "index.html").read_text(encoding="utf-8")
    assert "crank diagnose" in tutorial and "<img" in tutorial
