"""MkDocs hook: the command-line reference page, generated from pbctune's argparse parsers.

``docs/reference/cli.md`` holds the marker ``<!-- pbctune-cli-reference -->``; on every build this
hook replaces it with the ``--help`` text of ``pbctune`` and of each sub-command (recursively), so
the reference cannot drift from the parsers (`pbctune.cli.build_parser`).
"""

from __future__ import annotations

import argparse
import os

MARKER = "<!-- pbctune-cli-reference -->"


def _subparsers(parser: argparse.ArgumentParser):
    for action in parser._actions:  # argparse keeps sub-commands in a private action; no public accessor
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return {}


def _render(parser: argparse.ArgumentParser, name: str, level: int) -> list:
    os.environ.setdefault("COLUMNS", "100")
    out = [f"{'#' * level} `{name}`", "", "```text", parser.format_help().rstrip(), "```", ""]
    for sub, p in _subparsers(parser).items():
        out += _render(p, f"{name} {sub}", min(level + 1, 4))
    return out


def cli_reference_markdown() -> str:
    """The reference as Markdown: one section per command, its ``--help`` verbatim."""
    os.environ["COLUMNS"] = "100"  # argparse wraps help at $COLUMNS: a stable width for the page
    from pbctune.cli import build_parser

    return "\n".join(_render(build_parser(), "pbctune", 2))


def on_page_markdown(markdown, page, config, files):
    if MARKER in markdown:
        return markdown.replace(MARKER, cli_reference_markdown())
    return markdown
