"""The documentation: a README under 200 lines that shows only commands and flags that exist,
and a documentation site that builds strictly, offline, with every page and public name.

The site test runs ``mkdocs build --strict`` (a warning, a broken link or anchor, or an API
name that does not resolve fails the build) with HTTP proxies pointing at a closed port, so a
build that needs the network fails here too. It is skipped only where the docs tools are not
installed; ``make test`` installs them (the dev extra includes the docs extra).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

import mrba_tune
from mrba_tune.cli import build_parser

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = REPO / "docs"

#: Names of files users do not have, or of the shared design folder, that no page may cite.
NOT_CITED = (
    "/work/shared",
    "../shared",
    "shared/datasets",
    "INTERFACES.md",
    "DESIGN.md",
    "STYLE.md",
)

#: Pages the site must have: (built path, what must be on it).
KEY_PAGES = {
    "index.html": "Getting started",
    "getting-started/index.html": "Quick start",
    "your-data/index.html": "Bring your own data",
    "commands/index.html": "usage: mrba-tune identify",
    "formats/drive-log/index.html": "Drive log",
    "formats/motor-model/index.html": "mrba-tune/motor-model/1",
    "formats/trajectory/index.html": "Human trajectory",
    "formats/settings/index.html": "Settings file",
    "formats/gain-file/index.html": "mrba-tune/gains/2",
    "formats/metrics/index.html": "mrba-tune/metrics/1",
    "formats/study/index.html": "Study file",
    "results/index.html": "Results on the shipped data",
    "errors/index.html": "Error contract",
    "reports/index.html": "Reports",
    "api/index.html": "Python API",
    "developer/index.html": "Adding a variant",
}


def _commands() -> dict[str, argparse.ArgumentParser]:
    for action in build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError("mrba-tune has no sub-commands")


COMMANDS = _commands()


def _options(command: str) -> set[str]:
    return {flag for action in COMMANDS[command]._actions for flag in action.option_strings}


def readme_command_lines(text: str) -> tuple[list[str], list[str]]:
    """The ``mrba-tune`` commands the README shows: (code-block commands, inline commands).

    A code-block command is an indented line starting with ``mrba-tune`` and its continuation
    lines (after a trailing backslash, or starting with ``[`` or ``--`` as in the command
    list); comments after ``#`` are dropped. An inline command is a code span that starts with
    ``mrba-tune `` (it may wrap onto the next line).
    """
    blocks: list[str] = []
    current: list[str] | None = None
    for line in text.splitlines():
        stripped = line.strip()
        indented = line.startswith("    ")
        continues = current is not None and (
            current[-1].endswith("\\") or stripped.startswith(("[", "--"))
        )
        if indented and stripped.startswith("mrba-tune "):
            if current:
                blocks.append(" ".join(current))
            current = [stripped]
        elif indented and continues and current is not None:
            current.append(stripped)
        else:
            if current:
                blocks.append(" ".join(current))
            current = None
    if current:
        blocks.append(" ".join(current))
    blocks = [re.sub(r"\s+#.*$", "", block).replace("\\", " ") for block in blocks]
    inline = [
        " ".join(span.split()) for span in re.findall(r"`(mrba-tune [a-z][^`]*)`", text, re.DOTALL)
    ]
    return blocks, inline


def test_readme_is_under_200_lines() -> None:
    assert len(README.read_text(encoding="utf-8").splitlines()) < 200


def test_every_command_the_readme_names_exists() -> None:
    text = README.read_text(encoding="utf-8")
    named = set(re.findall(r"mrba-tune ([a-z][a-z0-9-]*)", text))
    assert named, "the README names no mrba-tune command"
    assert named <= set(COMMANDS), sorted(named - set(COMMANDS))
    # the command list shows every command (a new command gets a line)
    blocks, _ = readme_command_lines(text)
    listed = {block.split()[1] for block in blocks}
    assert listed == set(COMMANDS), sorted(set(COMMANDS) ^ listed)


def test_every_flag_the_readme_shows_belongs_to_its_command() -> None:
    blocks, inline = readme_command_lines(README.read_text(encoding="utf-8"))
    assert len(blocks) >= 12 and inline
    for command_line in blocks + inline:
        command = command_line.split()[1]
        flags = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", command_line))
        unknown = flags - _options(command)
        assert not unknown, f"{command_line!r}: {sorted(unknown)} not flags of {command}"


def test_the_readme_examples_parse() -> None:
    """Each complete example (no placeholder like [--out DIR], N or FILE...) parses as is."""
    blocks, _ = readme_command_lines(README.read_text(encoding="utf-8"))
    complete = [
        block
        for block in blocks
        if not re.search(r"\[|\.\.\.|\|", block)
        and not any(re.fullmatch(r"[A-Z_]+", token) for token in block.split())
    ]
    assert len(complete) >= 5, complete  # the hand-run chain at least
    for block in complete:
        try:
            build_parser().parse_args(shlex.split(block)[1:])
        except SystemExit as stop:  # argparse: exit 2 on a usage error
            raise AssertionError(f"{block!r} does not parse (exit {stop.code})") from None


def test_readme_links_point_at_files_that_exist() -> None:
    text = README.read_text(encoding="utf-8")
    targets = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text)
    local = [target for target in targets if "://" not in target]
    assert any(target.startswith("docs/") for target in local)
    for target in local:
        assert (REPO / target).exists(), target


def test_readme_docs_and_help_cite_no_file_users_do_not_have() -> None:
    sources = [README, *sorted(DOCS.rglob("*.md")), REPO / "mkdocs.yml"]
    for path in sources:
        text = path.read_text(encoding="utf-8")
        for name in NOT_CITED:
            assert name not in text, f"{path.relative_to(REPO)} cites {name}"
    pages = [build_parser().format_help()] + [sub.format_help() for sub in COMMANDS.values()]
    for page in pages:
        for name in (*NOT_CITED, "README"):
            assert name not in page, f"--help cites {name}: {page[:80]!r}"


def _docs_tools_missing() -> list[str]:
    modules = {
        "mkdocs": "mkdocs",
        "material": "mkdocs-material",
        "mkdocstrings": "mkdocstrings",
        "mkdocstrings_handlers.python": "mkdocstrings-python",
    }
    missing = []
    for module, package in modules.items():
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            missing.append(package)
    return missing


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The site, built strictly and without the network into a temporary folder."""
    missing = _docs_tools_missing()
    if missing:
        pytest.skip(
            f"documentation site not built: {', '.join(missing)} not installed "
            "(pip install -e '.[docs]'; make test installs them)"
        )
    out = tmp_path_factory.mktemp("docs") / "site"
    closed = "http://127.0.0.1:9"  # the discard port: nothing listens, a fetch fails at once
    env = {
        **os.environ,
        "NO_MKDOCS_2_WARNING": "1",
        "http_proxy": closed,
        "https_proxy": closed,
        "HTTP_PROXY": closed,
        "HTTPS_PROXY": closed,
        "no_proxy": "",
        "NO_PROXY": "",
    }
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(out)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return out


def test_the_site_has_every_key_page(site: Path) -> None:
    for page, content in KEY_PAGES.items():
        path = site / page
        assert path.is_file(), page
        assert content in path.read_text(encoding="utf-8"), (page, content)


def test_the_command_reference_is_every_commands_help(site: Path) -> None:
    page = (site / "commands" / "index.html").read_text(encoding="utf-8")
    for name in COMMANDS:
        assert f'id="mrba-tune-{name}"' in page, name
        assert f"usage: mrba-tune {name}" in page, name
        for flag in _options(name):
            assert flag in page, (name, flag)


def test_the_api_reference_documents_every_public_name(site: Path) -> None:
    page = (site / "api" / "index.html").read_text(encoding="utf-8")
    public = [name for name in mrba_tune.__all__ if name != "__version__"]
    assert len(public) >= 13
    for name in public:
        assert f'id="mrba_tune.{name}"' in page, name
    # the docstrings are rendered, not just the names, and Sphinx roles read as plain code
    assert "Parameters" in page and "Returns" in page
    assert (
        "<code>read_drive_log</code>" in page or "<code>mrba_tune.data.logs.read_drive_log" in page
    )
    assert not re.search(r":(?:class|func|meth|mod|attr|data):<code>", page)
    assert "<code>~" not in page


def test_the_built_site_cites_no_file_users_do_not_have(site: Path) -> None:
    for path in site.rglob("*.html"):
        text = path.read_text(encoding="utf-8")
        for name in NOT_CITED:
            assert name not in text, f"{path.relative_to(site)} cites {name}"
