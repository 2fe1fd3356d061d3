"""The documentation stays true to the tree: links resolve, quoted commands parse, the README
stays short."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted(
    [ROOT / "README.md", ROOT / "benchmarks" / "results" / "README.md"]
    + [p for p in (ROOT / "docs").glob("*.md") if p.name != "cli.md"]
)
README_MAX_LINES = 250

LINK = re.compile(r"\]\(([^)\s]+)\)")
FENCE = re.compile(r"```(\w*)\n(.*?)```", re.S)
SPAN = re.compile(r"`([^`\n]+)`")
# Paths quoted in the text that name files of the tree (globs allowed).
TREE_PATH = re.compile(r"^(?:benchmarks|src|docs|tests)/[\w./*{},-]+$")


def _relative_links(text: str) -> list[str]:
    return [t for t in LINK.findall(text) if not re.match(r"[a-z]+:", t) and not t.startswith("#")]


def _shell_commands(text: str) -> list[str]:
    """The ``covio ...`` command lines of the ``sh`` code blocks, continuation lines joined."""
    commands = []
    for lang, body in FENCE.findall(text):
        if lang not in ("sh", "bash", "shell"):
            continue
        joined = re.sub(r"\\\n\s*", " ", body)
        for line in joined.splitlines():
            line = line.split(" #")[0].strip()
            words = line.split()
            while words and re.match(r"^[A-Z_]+=", words[0]):  # OMP_NUM_THREADS=2 covio ...
                words.pop(0)
            if words[:1] == ["covio"]:
                commands.append(" ".join(words))
    return commands


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _options(parser: argparse.ArgumentParser) -> set[str]:
    """The options ``--help`` shows (deprecated spellings are hidden: the pages must not teach
    them)."""
    shown = [a for a in parser._actions if a.help != argparse.SUPPRESS]
    return {s for a in shown for s in a.option_strings}


@pytest.fixture(scope="module")
def parser() -> argparse.ArgumentParser:
    from covio.cli import build_parser

    return build_parser()


def _resolve(parser: argparse.ArgumentParser, words: list[str]) -> argparse.ArgumentParser:
    """The parser of ``covio a b ...``: follows subcommand words as far as they go."""
    for word in words:
        sub = _subparsers(parser)
        if word not in sub:
            break
        parser = sub[word]
    return parser


def test_readme_is_short() -> None:
    lines = (ROOT / "README.md").read_text().count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines (at most {README_MAX_LINES})"


def _anchors(markdown: str) -> set[str]:
    """GitHub's anchors of a page's headings: lower case, punctuation dropped, spaces → '-'."""
    headings = re.findall(r"^#+ (.+)$", FENCE.sub("", markdown), re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in headings}


def test_anchors_follow_github() -> None:
    text = "# covio\n## `covio data info`\n## Known limits\n```sh\n# not a heading\n```\n"
    assert _anchors(text) == {"covio", "covio-data-info", "known-limits"}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_links_resolve(page: Path) -> None:
    missing = []
    for target in _relative_links(page.read_text()):
        file, _, anchor = target.partition("#")
        path = (page.parent / file).resolve()
        if not path.exists():
            missing.append(target)
        elif anchor and path.suffix == ".md" and anchor not in _anchors(path.read_text()):
            missing.append(target)
    assert not missing, f"{page.relative_to(ROOT)}: links to nothing: {missing}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_quoted_tree_paths_exist(page: Path) -> None:
    missing = []
    for span in SPAN.findall(page.read_text()):
        if not TREE_PATH.match(span) or "…" in span:
            continue
        pattern = re.sub(r"\{[^}]*\}", "*", span).rstrip("/")
        if not list(ROOT.glob(pattern)):
            missing.append(span)
    assert not missing, f"{page.relative_to(ROOT)}: quotes paths that do not exist: {missing}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_quoted_commands_use_real_options(page: Path, parser: argparse.ArgumentParser) -> None:
    bad = []
    for command in _shell_commands(page.read_text()):
        words = shlex.split(command.replace("$(", "(").replace("<", "").replace(">", ""))[1:]
        sub = _resolve(parser, [w for w in words if not w.startswith("-")][:2])
        if sub is parser:
            bad.append(f"{command!r}: no such command")
            continue
        known = _options(sub)
        for word in words:
            flag = word.split("=")[0]
            if flag.startswith("--") and flag not in known:
                bad.append(f"{command!r}: {flag}")
    assert not bad, f"{page.relative_to(ROOT)}: commands the parser refuses: {bad}"


# Options of other programs quoted in the pages (the benchmark scripts, torchrun), and the old
# spelling the model card names as such.
OTHER_OPTIONS = {"--compare-precisions", "--kitti-excerpt", "--nproc_per_node", "--randomise"}


def _all_options(parser: argparse.ArgumentParser) -> set[str]:
    found = _options(parser)
    for sub in _subparsers(parser).values():
        found |= _all_options(sub)
    return found


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_quoted_options_exist(page: Path, parser: argparse.ArgumentParser) -> None:
    """Every option quoted in the prose (`--replay-max-size`) is one some command has."""
    known = _all_options(parser) | OTHER_OPTIONS
    quoted = {m.group(0) for s in SPAN.findall(page.read_text()) if (m := re.match(r"--[\w-]+", s))}
    assert not quoted - known, f"{page.relative_to(ROOT)}: no command has {sorted(quoted - known)}"


def test_command_check_finds_a_wrong_option(parser: argparse.ArgumentParser) -> None:
    """The check above can fail: an option no parser has is found, a real one is not."""
    text = "```sh\ncovio adapt --checkpoint shipped --no-such-option x \\\n    --out runs/a\n```\n"
    (command,) = _shell_commands(text)
    sub = _resolve(parser, ["adapt"])
    flags = [w for w in shlex.split(command) if w.startswith("--")]
    assert [f for f in flags if f not in _options(sub)] == ["--no-such-option"]


def test_cli_reference_generator_lists_every_command() -> None:
    from helpers.scripts import load_script

    text = load_script(ROOT / "docs" / "make_cli_reference.py").render()
    for heading in ("## `covio adapt`", "## `covio data info`", "## `covio export onnx`"):
        assert heading in text
    assert text.count("```text") == text.count("## `covio")
    # The reference is the parsers' word: regenerate it (docs/make_cli_reference.py) after
    # changing an option.
    assert text == (ROOT / "docs" / "cli.md").read_text(), "docs/cli.md is stale"
