"""The documentation describes the code as it is.

README.md and every docs/**/*.md are read as text; what they name must exist:

* repository paths (``sim/minksort/...``, ``crates/...``, ``docs/...``, ``tests/...``, ``benches/...``,
  ``scenes/...``, ``minksort/...`` inside the package) and the targets of relative markdown links;
* ``from minksort... import X`` / ``import minksort.x`` in code (fenced blocks and inline code);
* dotted names ``minksort.x.y`` anywhere (a module, or an attribute of one);
* ``minksort COMMAND [SUBCOMMAND] --option`` in code: the command, its subcommand and every long
  option must be in the command line's parser (:func:`minksort.cli.build_parser`);
* ``make TARGET`` in code: a target of the Makefile;
* a section quoted after its page (``docs/results.md, "Detection"``): a heading of that page.

Nothing in the repository's text files refers outside it (an absolute path of the machine, notes
beside the checkout). Fenced ``python`` blocks run (in a temporary folder) unless the line before them is
``<!-- no-run: REASON -->``. Each check fails with one line per stale reference, ``file:line``.
"""

from __future__ import annotations

import bisect
import glob
import importlib
import importlib.util
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def doc_files() -> list:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


# --- reading markdown into pieces of text with their line numbers ---------------------------------

@dataclass
class Piece:
    """A stretch of a document: fenced code (``lang`` its info string), inline code or prose."""

    path: Path
    line: int  # line number of the piece's first character (1-based)
    text: str
    kind: str  # "fence" | "inline" | "prose"
    lang: str = ""
    no_run: str | None = None  # the reason given in a preceding <!-- no-run: ... --> comment

    def where(self, offset: int = 0) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line + self.text.count(chr(10), 0, offset)}"


FENCE = re.compile(r"^\s*(```+|~~~+)\s*([\w+-]*)")
NO_RUN = re.compile(r"<!--\s*no-run:\s*(\S.*?)\s*-->")
INLINE = re.compile(r"(`+)(.+?)\1", re.S)


def pieces(path: Path) -> list:
    """The document cut into fenced blocks, and paragraphs (prose) with their inline code spans."""
    lines = path.read_text(encoding="utf-8").split("\n")
    out: list = []
    para: list = []  # (line number, text) of the current paragraph

    def flush():
        if not para:
            return
        text = "\n".join(t for _, t in para)
        first = para[0][0]
        out.append(Piece(path, first, text, "prose"))
        starts = [0]
        for _, t in para[:-1]:
            starts.append(starts[-1] + len(t) + 1)
        for m in INLINE.finditer(text):
            line = first + bisect.bisect_right(starts, m.start(2)) - 1
            out.append(Piece(path, line, m.group(2), "inline"))
        para.clear()

    i = 0
    last_nonblank = ""
    while i < len(lines):
        m = FENCE.match(lines[i])
        if m:
            flush()
            marker, lang = m.group(1), m.group(2).lower()
            no_run = NO_RUN.search(last_nonblank)
            body = []
            j = i + 1
            while j < len(lines) and not lines[j].strip().startswith(marker):
                body.append(lines[j])
                j += 1
            out.append(Piece(path, i + 2, "\n".join(body), "fence", lang, no_run.group(1) if no_run else None))
            last_nonblank = ""
            i = j + 1
            continue
        if lines[i].strip():
            para.append((i + 1, lines[i]))
            last_nonblank = lines[i]
        else:
            flush()
        i += 1
    flush()
    return out


def all_pieces() -> list:
    return [p for f in doc_files() for p in pieces(f)]


def code_pieces() -> list:
    return [p for p in all_pieces() if p.kind in ("fence", "inline")]


def text_pieces() -> list:
    """Everything once: fenced blocks and prose (inline code is part of its prose)."""
    return [p for p in all_pieces() if p.kind in ("fence", "prose")]


def fail_if(stale: list, what: str) -> None:
    if stale:
        lines = "\n".join(f"  {where}: {message}" for where, message in sorted(set(stale)))
        pytest.fail(f"{len(set(stale))} stale {what}:\n{lines}", pytrace=False)


# --- repository paths ---------------------------------------------------------------------------

ROOTS = ("sim", "crates", "docs", "scenes", "benches", "tests", "minksort", ".ci")
PATH = re.compile(r"(?<![\w./\\-])((?:%s)/[\w./*{}-]*)" % "|".join(re.escape(r) for r in ROOTS))
LINK = re.compile(r"\]\(([^)\s]+)\)")
# files made by `make setup`, not kept in the repository
BUILT = {"sim/minksort/_native.abi3.so"}
PLACEHOLDER = re.compile(r"^[A-Z][A-Z_]+$")  # CRATE, NAME, NNNNNN: any name


def _exists(rel: str) -> bool:
    rel = "/".join("*" if PLACEHOLDER.match(part) else part for part in rel.split("/"))
    if any(c in rel for c in "*{"):
        alternatives = [rel]
        m = re.search(r"\{([^}]*)\}", rel)
        if m:
            alternatives = [rel[: m.start()] + a + rel[m.end():] for a in m.group(1).split(",")]
        return all(glob.glob(str(ROOT / a)) for a in alternatives)
    return (ROOT / rel).exists() or rel in BUILT


def path_exists(rel: str) -> bool:
    """A root-relative path; ``minksort/...`` is inside the package (sim/minksort/...); a crate's
    own ``tests/``, ``benches/`` or ``src/`` path may be named without ``crates/NAME/``."""
    rel = rel.rstrip(".")
    if rel.startswith("minksort/"):
        rel = "sim/" + rel
    if _exists(rel):
        return True
    if rel.split("/")[0] in ("tests", "benches", "src"):
        return _exists("crates/*/" + rel)
    return False


def test_paths_exist():
    stale = []
    for p in text_pieces():
        text = p.text.replace("\\.", ".")  # regular expressions in commands (cargo mutants -F)
        for m in PATH.finditer(text):
            rel = m.group(1).rstrip(".,:;")
            if not path_exists(rel):
                stale.append((p.where(m.start()), f"no such path: {rel}"))
        if p.kind != "prose":
            continue
        for m in LINK.finditer(p.text):
            target = m.group(1).split("#")[0]
            if not target or re.match(r"^[a-z]+:", target):
                continue
            if not (p.path.parent / target).exists():
                stale.append((p.where(m.start()), f"broken link: {m.group(1)}"))
    fail_if(stale, "paths")


# A section named after its file: `docs/x.md, "Section"`, `[x.md](x.md) ("Section")`, `x.md, section "Section"`
SECTION_REF = re.compile(
    r"(?:\]\((?P<link>[^)\s]+\.md)\)|(?<![\w/.-])(?P<path>[\w/.-]+\.md))\)?"
    r"(?:,\s*(?:section\s+)?|\s*\()\s*\"(?P<section>[^\"]{1,120})\"")


def _norm(text: str) -> str:
    return " ".join(text.replace("`", "").split()).lower()


def headings(path: Path) -> list:
    """The page's headings (outside fenced blocks), normalised."""
    out, fence = [], False
    for line in path.read_text(encoding="utf-8").split("\n"):
        if FENCE.match(line):
            fence = not fence
        elif not fence and line.startswith("#"):
            out.append(_norm(line.lstrip("#")))
    return out


def test_section_references_exist():
    """A quoted section of another page is a heading there (or the start of one)."""
    stale = []
    for p in all_pieces():
        if p.kind != "prose":
            continue
        for m in SECTION_REF.finditer(p.text):
            name = m.group("link") or m.group("path")
            if re.match(r"^[a-z]+:", name):
                continue
            candidates = [p.path.parent / name, ROOT / name]
            target = next((c for c in candidates if c.is_file()), None)
            if target is None:
                continue  # a missing file is test_paths_exist's finding
            wanted = re.sub(r"[,.\s]*\.\.\.$", "", _norm(m.group("section"))).rstrip(".,")
            if not any(h.startswith(wanted) for h in headings(target)):
                stale.append((p.where(m.start()), f"{name} has no section {m.group('section')!r}"))
    fail_if(stale, "section references")


# --- Python names -------------------------------------------------------------------------------

def resolve(dotted: str):
    """The module or attribute a dotted name ``minksort.a.b`` names; raises if there is none."""
    parts = dotted.split(".")
    obj = importlib.import_module(parts[0])
    name = parts[0]
    for i, part in enumerate(parts[1:], start=1):
        sub = f"{name}.{part}"
        if hasattr(obj, "__path__") and importlib.util.find_spec(sub) is not None:
            obj = importlib.import_module(sub)
            name = sub
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                raise AttributeError(f"{getattr(obj, '__name__', name)!s} has no attribute {attr!r}")
            obj = getattr(obj, attr)
        return obj
    return obj


def _optional_dependency_missing(exc: Exception) -> bool:
    """An import failed on a third-party package (an optional extra not installed here), not on ours."""
    name = getattr(exc, "name", None) or ""
    return isinstance(exc, ModuleNotFoundError) and bool(name) and name.split(".")[0] != "minksort"


DOTTED = re.compile(r"(?<![\w./-])minksort(?:\.[A-Za-z_]\w*)+")
FROM_IMPORT = re.compile(r"(?:^|(?<=[\s;\"'(]))from\s+(minksort[\w.]*)\s+import\s+(\([^)]*\)|[\w ,*]+)")
IMPORT = re.compile(r"(?:^|(?<=[\s;\"'(]))import\s+(minksort[\w.]*)")


def test_python_imports_resolve():
    stale = []
    for p in code_pieces():
        for m in FROM_IMPORT.finditer(p.text):
            module = m.group(1)
            names = [n.split(" as ")[0].strip() for n in m.group(2).strip("()").replace("\n", " ").split(",")]
            try:
                mod = importlib.import_module(module)
            except ImportError as exc:
                if not _optional_dependency_missing(exc):
                    stale.append((p.where(m.start()), f"from {module} import ...: {exc}"))
                continue
            for n in names:
                if not n or n == "*" or hasattr(mod, n):
                    continue
                if importlib.util.find_spec(f"{module}.{n}") is None:
                    stale.append((p.where(m.start()), f"from {module} import {n}: no such name"))
        for m in IMPORT.finditer(p.text):
            try:
                importlib.import_module(m.group(1))
            except ImportError as exc:
                if not _optional_dependency_missing(exc):
                    stale.append((p.where(m.start()), f"import {m.group(1)}: {exc}"))
    fail_if(stale, "imports")


def test_dotted_names_resolve():
    stale = []
    for p in text_pieces():
        for m in DOTTED.finditer(p.text):
            name = m.group(0)
            try:
                resolve(name)
            except (ImportError, AttributeError) as exc:
                if not _optional_dependency_missing(exc):
                    stale.append((p.where(m.start()), f"{name}: {exc}"))
    fail_if(stale, "module names")


# --- commands -----------------------------------------------------------------------------------

# `minksort WORDS` or `.venv/bin/minksort WORDS`; not `import minksort`, nor a crate (`-p minksort`)
COMMAND = re.compile(r"(?:^|(?<=[\s`$(;&|]))(?:[\w./-]*bin/)?(?<!import )(?<!from )(?<!-p )(?<!--package )"
                     r"minksort[ \t]+(?![\w-]*:)(.*)")
SKIP_TOKEN = re.compile(r"^(\.\.\.|<.*|[A-Z][A-Z_]*|\[.*)$")


def logical_lines(p: Piece) -> list:
    """(offset, line) of a piece, shell continuations (a trailing backslash) joined."""
    out, start, buf = [], 0, ""
    offset = 0
    for line in p.text.split("\n"):
        if not buf:
            start = offset
        offset += len(line) + 1
        if buf:
            line = line.lstrip()
        if line.rstrip().endswith("\\"):
            buf += line.rstrip()[:-1].rstrip() + " "
            continue
        out.append((start, buf + line))
        buf = ""
    if buf:
        out.append((start, buf))
    return out


def _shell_words(rest: str) -> list:
    rest = re.split(r"\s#|^#|\||&&|;|`", rest)[0]
    return [w.strip("[]()\"'") for w in rest.split()]


def _options(parser) -> set:
    return {s for a in parser._actions for s in a.option_strings}


def _subparsers(parser):
    import argparse

    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            return a.choices
    return None


@pytest.fixture(scope="module")
def cli_parser():
    from minksort.cli import build_parser

    return build_parser()


def check_command(parser, words: list) -> str | None:
    """Why ``minksort WORDS`` names no command or option of ``parser``, or None."""
    prog = "minksort"
    for i, w in enumerate(words):
        if w.startswith("--"):
            opt = w.split("=")[0]
            if opt not in _options(parser):
                return f"`{prog}` has no option {opt}"
            continue
        if w.startswith("-") or SKIP_TOKEN.match(w):
            continue
        choices = _subparsers(parser)
        if choices is None:
            continue  # a positional argument
        if w not in choices:
            return f"`{prog}` has no subcommand {w!r} (it has: {', '.join(choices)})"
        parser = choices[w]
        prog = f"{prog} {w}"
    return None


def test_cli_commands_exist(cli_parser):
    stale = []
    for p in code_pieces():
        if p.kind == "fence" and p.lang in ("python", "py"):
            continue
        for offset, line in logical_lines(p):
            for m in COMMAND.finditer(line):
                why = check_command(cli_parser, _shell_words(m.group(1)))
                if why:
                    stale.append((p.where(offset), f"{why}: minksort {m.group(1).strip()[:80]}"))
    fail_if(stale, "commands")


MAKE = re.compile(r"(?:^|(?<=[\s`$(;&|]))make((?:[ \t]+[\w.=/$-]+)*)")


def test_make_targets_exist():
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([\w.-]+)\s*:(?!=)", makefile, re.M))
    stale = []
    for p in code_pieces():
        if p.kind == "fence" and p.lang in ("python", "py"):
            continue
        for offset, line in logical_lines(p):
            for m in MAKE.finditer(line):
                for w in _shell_words(m.group(1)):
                    if "=" in w or w.startswith("-") or not w:
                        continue
                    if w not in targets:
                        stale.append((p.where(offset), f"no make target {w!r}"))
                    break  # only the first word is checked: later ones may be arguments of a comment
    fail_if(stale, "make targets")


# --- Python blocks run --------------------------------------------------------------------------

def python_blocks() -> list:
    return [p for p in all_pieces() if p.kind == "fence" and p.lang in ("python", "py")]


@pytest.mark.parametrize("block", python_blocks(), ids=lambda p: p.where())
def test_python_blocks_run(block, tmp_path, monkeypatch):
    if block.no_run is not None:
        pytest.skip(f"no-run: {block.no_run}")
    monkeypatch.chdir(tmp_path)
    code = compile(block.text, block.where(), "exec")
    failure = None
    try:
        exec(code, {"__name__": "__doc__"})
    except Exception as exc:  # noqa: BLE001 - any failure is the finding
        failure = f"{type(exc).__name__}: {exc}"
    if failure:
        pytest.fail(f"{block.where()}: the python block fails ({failure}); "
                    "fix it, or mark it <!-- no-run: REASON -->", pytrace=False)


# --- nothing refers outside the repository -----------------------------------------------------

# the machine's paths, the notes folder beside the checkout and the notes in it, by name (split:
# this file names them too)
OUTSIDE = re.compile(r"(?<![\w.-])/wor" r"k/|\.\./shar" r"ed(?![\w-])|\bDESI" r"GN\.md|\bpaper-no" r"tes\.md|"
                     r"\breal-err" r"ors\.md")
SCANNED = ("README.md", "Makefile", "pyproject.toml", "docs", "sim", "tests", "benches", "crates", ".ci")


def test_nothing_refers_outside_the_repository():
    """No absolute path of the machine it was written on, no notes beside the checkout."""
    import subprocess

    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "--", *SCANNED], cwd=ROOT,
                           capture_output=True, text=True, check=True).stdout.split()
    stale = []
    for rel in files:
        path = ROOT / rel
        if not path.is_file() or path.stat().st_size > 2_000_000:
            continue
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # binary
        for m in OUTSIDE.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            stale.append((f"{rel}:{line}", f"refers outside the repository: {text.splitlines()[line - 1].strip()[:100]}"))
    fail_if(stale, "references outside the repository")


# --- the checker itself -------------------------------------------------------------------------

def test_checker_finds_what_it_should(tmp_path):
    """The reader sees fences, inline code across lines, no-run markers and continuations."""
    doc = tmp_path / "x.md"
    doc.write_text(
        "Some `python -m\nminksort.x RUN` text.\n\n<!-- no-run: needs data -->\n"
        "```python\nimport minksort\n```\n\n```sh\nminksort track --a 1 \\\n  --b 2  # c\n```\n"
    )
    ps = pieces(doc)
    inline = [p for p in ps if p.kind == "inline"]
    assert [(p.line, p.text) for p in inline] == [(1, "python -m\nminksort.x RUN")]
    fences = [p for p in ps if p.kind == "fence"]
    assert fences[0].lang == "python" and fences[0].no_run == "needs data" and fences[0].line == 6
    assert fences[1].no_run is None
    assert logical_lines(fences[1]) == [(0, "minksort track --a 1 --b 2  # c")]
    assert _shell_words("track --a 1 --b 2  # c --d") == ["track", "--a", "1", "--b", "2"]
    assert path_exists("sim/minksort/cli/__init__.py") and path_exists("minksort/cli/")
    assert path_exists("tests/scipy_ties.rs") and path_exists("crates/*/benches")
    assert not path_exists("sim/minksort/no_such_module.py")
    refs = [m.group("link") or m.group("path") for m in SECTION_REF.finditer(
        '[a](docs/results.md), "Detection" and docs/metrics.md ("Input") and x.md, section "S"')]
    assert refs == ["docs/results.md", "docs/metrics.md", "x.md"]
    assert OUTSIDE.search("see /wor" "k/x") and OUTSIDE.search("../shar" "ed/tools")
    assert not OUTSIDE.search("/tmp/work/x") and not OUTSIDE.search("../shared-cache")
    missing = ModuleNotFoundError("No module named 'rerun'", name="rerun")
    assert _optional_dependency_missing(missing)
    assert not _optional_dependency_missing(ModuleNotFoundError("x", name="minksort.nosuch"))
    with pytest.raises(AttributeError):
        resolve("minksort.io.dataset.NoSuchReader")
    assert resolve("minksort.io.dataset.SequenceReader").__name__ == "SequenceReader"


def test_command_checker(cli_parser):
    assert check_command(cli_parser, ["sim", "generate", "--preset", "tiny", "--out", "D"]) is None
    assert check_command(cli_parser, ["track", "...", "--world-out", "w.json"]) is None
    assert "no subcommand 'nosuch'" in check_command(cli_parser, ["nosuch", "RUN"])
    assert "no subcommand 'nosuch'" in check_command(cli_parser, ["sim", "nosuch"])
    assert "no option --nosuch" in check_command(cli_parser, ["eval", "--nosuch"])
    assert COMMAND.search("`minksort eval --gt g`") and COMMAND.search(".venv/bin/minksort demo")
    assert not COMMAND.search("cargo bench -p minksort --bench step")
    assert not COMMAND.search("import minksort as m") and not COMMAND.search("minksort demo: 40 tomatoes")
