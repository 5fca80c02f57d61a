"""README.md and docs/*.md stay true to the tree: every relative link resolves (file and anchor),
every `ciddp ...` command they quote names a real subcommand whose flags parse (by the CLI's own
argparse parser, nothing run), every file path they quote (runs/, mjcf/, docs/) exists, and the
README's test command is the one .ci/run runs."""

from __future__ import annotations

import re
import shlex
import unicodedata
from pathlib import Path

import pytest

from ciddp.controller.cli import build_parser

REPO = Path(__file__).resolve().parent.parent
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", flags=re.S | re.M)
SHELL_FENCE = re.compile(r"^```(?:sh|bash|shell|console)\n(.*?)^```", flags=re.S | re.M)  # commands, not a tree
INLINE = re.compile(r"(?<!`)`([^`\n]+(?:\n[^`\n]+)*?)`(?!`)")
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(([^)\s]+)\)")
PLACEHOLDER_PATH = re.compile(r"/[A-Z_]+\.\w+$")       # runs/X.toml, runs/NAME.toml: a name to fill in
QUOTED_PATH = re.compile(r"(?<![\w./~-])((?:runs|mjcf|docs)/[\w./-]*\w)")
COMMAND_END = re.compile(r"\s(?:&&|\|\||;|\||>|<)\s|\s#|$", flags=re.M)


def ids(pages):
    return [str(p.relative_to(REPO)) for p in pages]


def without_code(text: str) -> str:
    """The prose: fenced blocks and inline code blanked out (links in them are not links)."""
    text = FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    return INLINE.sub(lambda m: " " * len(m.group(0)), text)


def code_spans(text: str) -> list[str]:
    """Every shell block's lines and every inline code span, whitespace joined."""
    fenced = [line for block in SHELL_FENCE.findall(text) for line in block.splitlines()]
    inline = [" ".join(span.split()) for span in INLINE.findall(FENCE.sub("", text))]
    return fenced + inline


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    heading = unicodedata.normalize("NFKC", heading.strip()).lower()
    heading = re.sub(r"[^\w\- ]", "", heading)
    return heading.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    found, seen = set(), {}
    for line in FENCE.sub(lambda m: "\n" * m.group(0).count("\n"), page.read_text()).splitlines():
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            base = slug(m.group(1).replace("`", ""))
            n = seen.get(base, 0)
            seen[base] = n + 1
            found.add(base if n == 0 else f"{base}-{n}")
    return found


def relative_links(page: Path) -> list[str]:
    # inline code was blanked before this reads the links, so `[x](y)` in code is not one
    prose = FENCE.sub("", page.read_text())
    prose = INLINE.sub(lambda m: " " * len(m.group(0)), prose)
    return [target for target in LINK.findall(prose) if not re.match(r"[a-z][a-z0-9+.-]*:", target)]


def broken_links(page: Path) -> list[str]:
    broken = []
    for target in relative_links(page):
        path, _, anchor = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        if not file.exists():
            broken.append(f"{target}: no file {file}")
        elif anchor and file.suffix == ".md" and anchor not in anchors(file):
            broken.append(f"{target}: no heading with the anchor #{anchor} in {file.name}")
    return broken


def ciddp_commands(page: Path) -> list[str]:
    """Each `ciddp ...` quoted in code, cut at a shell operator or a comment."""
    commands = []
    for span in code_spans(page.read_text()):
        for m in re.finditer(r"(?:^|(?<=[\s(]))ciddp(?= |$)", span):
            rest = span[m.start():]
            end = COMMAND_END.search(rest, len("ciddp"))
            commands.append(rest[:end.start()].strip() if end else rest.strip())
    return commands


def parse_error(words: list[str]) -> str | None:
    """None if argparse takes the words; else its message. A quoted fragment that only leaves out a
    required argument (`ciddp run --json FILE`) is fine; an unknown subcommand or flag, a bad choice
    or a value of the wrong type is not."""
    import contextlib
    import io
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            build_parser().parse_args(words)
    except SystemExit as exit_:
        message = err.getvalue().strip()
        if exit_.code in (0, None) or "the following arguments are required" in message:
            return None
        if words[-1].startswith("--") and f"argument {words[-1]}: expected one argument" in message:
            return None  # a flag named in passing (`ciddp run --json` writes ...)
        return message or f"exit {exit_.code}"
    return None


def subcommands() -> dict:
    parser = build_parser()
    return next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction").choices


def option_strings(words: list[str]) -> set[str]:
    """The flags of the subcommand words[0] names (the top level's, for `ciddp --version`)."""
    chosen = subcommands().get(words[0]) if words else None
    return {s for a in (chosen or build_parser())._actions for s in a.option_strings}


def command_problem(command: str) -> str | None:
    words = shlex.split(command.replace("\\\n", " "))[1:]
    if not words:
        return None
    flags = [w.strip("[]").split("=")[0] for w in words if w.strip("[]").startswith("--")]
    synopsis = any(w.startswith("[") or w.endswith("...") or re.fullmatch(r"[A-Z][A-Z_|]*", w) for w in words)
    if synopsis:  # a usage line (`ciddp check-robot NAME|FILE [--json] ...`), `--seed S`: the flags alone
        if not words[0].startswith("-") and words[0] not in subcommands():
            return f"no subcommand {words[0]!r}"
        known = option_strings(words)
        unknown = [f for f in flags if f.rstrip(".]") not in known]
        return f"unknown flags {unknown}" if unknown else None
    if words[0] == "run" and len(words) > 1 and re.fullmatch(r"[a-z0-9_]+", words[1]) \
            and not (REPO / "runs" / f"{words[1]}.toml").exists():
        return f"no scenario runs/{words[1]}.toml"
    return parse_error(words)


def quoted_paths(page: Path) -> list[str]:
    paths = []
    for span in code_spans(page.read_text()):
        for path in QUOTED_PATH.findall(span):
            path = path.rstrip(".")
            if path.startswith("runs/out") or "..." in path or PLACEHOLDER_PATH.search(path):
                continue  # outputs, and names to fill in
            paths.append(path)
    return paths


@pytest.mark.parametrize("page", PAGES, ids=ids(PAGES))
def test_every_relative_link_resolves(page):
    assert broken_links(page) == []


def test_the_link_check_catches_a_broken_link(tmp_path):
    (tmp_path / "there.md").write_text("# A heading\n")
    page = tmp_path / "page.md"
    page.write_text("[ok](there.md) [ok](there.md#a-heading) [ok](#mine) `[code](not-a-link.md)`\n"
                    "[gone](missing.md) [wrong anchor](there.md#no-such-heading) ![img](nope.png)\n\n## Mine\n")
    assert [b.split(":")[0] for b in broken_links(page)] == ["missing.md", "there.md#no-such-heading", "nope.png"]


@pytest.mark.parametrize("page", PAGES, ids=ids(PAGES))
def test_every_quoted_ciddp_command_parses(page):
    problems = {c: p for c in ciddp_commands(page) if (p := command_problem(c))}
    assert problems == {}


def test_the_command_check_catches_a_stale_command():
    assert command_problem("ciddp run hop_in_place --set model.rho=0 --no-log") is None
    assert command_problem("ciddp sweep report DIR --plots plots/ --heatmap 'mass scale,latency ms'") is None
    assert command_problem("ciddp run --json FILE") is None   # a fragment: the scenario left out
    assert command_problem("ciddp runn hop_in_place")          # no such subcommand
    assert command_problem("ciddp run hop_in_place --no-such-flag")
    assert command_problem("ciddp run hop_in_place --plant real")   # not a choice
    assert command_problem("ciddp run hop_in_place --seed ... --frobnicate ...")
    assert command_problem("ciddp runs NAME")
    assert command_problem("ciddp run hop_in_the_air")   # no such scenario
    assert command_problem("ciddp check-robot NAME|FILE [--json] [--sample N]")
    assert command_problem("ciddp check-robot NAME|FILE [--json] [--samples N] [--allow ITEM]...") is None


def test_the_pages_quote_commands_and_paths():
    """The extraction finds what is there (else the two tests above would pass on nothing)."""
    readme = REPO / "README.md"
    assert "ciddp run hop_in_place" in ciddp_commands(readme)
    assert "runs/sweeps/rho_ablation.toml" in quoted_paths(readme)
    assert len([c for p in PAGES for c in ciddp_commands(p)]) > 40


@pytest.mark.parametrize("page", PAGES, ids=ids(PAGES))
def test_every_quoted_file_exists(page):
    missing = sorted({p for p in quoted_paths(page) if not any((REPO / p).parent.glob((REPO / p).name))})
    assert missing == []


def test_the_readme_test_command_is_the_one_ci_runs():
    quick_start = (REPO / "README.md").read_text().split("\n## Quick start\n")[1].split("\n## ")[0]
    lines = [line for block in FENCE.findall(quick_start) for line in block.splitlines()]
    commands = [line for line in lines if line.strip() and not line.startswith("#")]
    test_command = next(line for line in commands if "pytest" in line)
    main_job = next(line for line in commands if "ciddp run" in line)
    assert test_command.endswith("python -m pytest -q -n auto")
    assert main_job.endswith("&& ciddp run hop_in_place")
    ci = (REPO / ".ci" / "run").read_text().splitlines()
    assert any(line == test_command or line.startswith(test_command + " ||") for line in ci), \
        ".ci/run does not run README.md's test command"


def test_the_speed_tables_are_the_scripts_output():
    """docs/speed.md's tables between the markers are docs/speed_tables.py's output on the JSON kept beside it."""
    import importlib.util
    import json
    spec = importlib.util.spec_from_file_location("speed_tables", REPO / "docs" / "speed_tables.py")
    speed_tables = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(speed_tables)
    page = (REPO / "docs" / "speed.md").read_text()
    bench = json.loads((REPO / "docs" / "speed_bench.json").read_text())
    tables = speed_tables.markdown(bench)
    assert speed_tables.replace_between_markers(page, tables) == page, \
        "run: python docs/speed_tables.py docs/speed_bench.json --write docs/speed.md"
    assert f"**{bench['machine']['cpu']}**" in tables   # the machine is named
