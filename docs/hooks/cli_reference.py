"""MkDocs hook: the command pages, generated from the ``mrba-tune`` argparse parsers.

The commands page holds two markers that this hook replaces when the site is built: the
command table (name and one-line help of every command, in ``--help`` order) and the
reference (each command's ``--help`` output). Generated, so the docs cannot drift from the
parser.
"""

from __future__ import annotations

import argparse
import functools
from typing import Any

TABLE_MARKER = "<!-- mrba-tune: command table -->"
REFERENCE_MARKER = "<!-- mrba-tune: command reference -->"

#: Width of the generated --help text [characters], fixed so the page does not depend on
#: the terminal the site was built in.
HELP_WIDTH = 96


def commands() -> list[tuple[str, str, argparse.ArgumentParser]]:
    """(name, one-line help, parser) of every ``mrba-tune`` command, in ``--help`` order."""
    from mrba_tune.cli import build_parser

    parser = build_parser()
    found = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {choice.dest: choice.help or "" for choice in action._choices_actions}
            for name, sub in action.choices.items():
                found.append((name, helps.get(name, ""), sub))
    return found


def _anchor(name: str) -> str:
    # the heading "mrba-tune NAME" as MkDocs' table of contents spells its id
    return f"mrba-tune-{name}"


def command_table() -> str:
    """A Markdown table: each command, linked to its reference, and its one-line help."""
    rows = ["| command | what it does |", "|---|---|"]
    for name, help_text, _ in commands():
        rows.append(f"| [`mrba-tune {name}`](#{_anchor(name)}) | {help_text} |")
    return "\n".join(rows)


def command_reference() -> str:
    """One section a command: its one-line help and its ``--help`` output."""
    sections = []
    for name, help_text, sub in commands():
        sub.formatter_class = functools.partial(
            argparse.RawDescriptionHelpFormatter, width=HELP_WIDTH
        )
        sections.append(
            f"### mrba-tune {name}\n\n{help_text}\n\n```text\n{sub.format_help().rstrip()}\n```\n"
        )
    return "\n".join(sections)


def on_page_markdown(markdown: str, **kwargs: Any) -> str:
    """MkDocs event: fill in the markers of the commands page."""
    if TABLE_MARKER in markdown:
        markdown = markdown.replace(TABLE_MARKER, command_table())
    if REFERENCE_MARKER in markdown:
        markdown = markdown.replace(REFERENCE_MARKER, command_reference())
    return markdown
