"""The README and docs/*.md held to the code where a test can.

- Every source path they name exists: `src/...`, `tests/...`, `experiments/...`, `docs/...`,
  module paths relative to `src/agile_cli/` (`env/mirror.py`, `choices.py`), a test node
  (`tests/env/test_mirror.py::test_...`), a symbol after a module path (`cli/train_cmds.py:train`,
  `env/config.py:EnvConfig.nominal`), dotted module names (`run.controller.load_controller`) and
  config keys (`env.randomization.joint_damping.distribution`, `--set ppo.desired_kl=0.01`).
  Package folders (`env/`, `control/`) are checked where the layers are described
  (docs/architecture.md); elsewhere a bare folder is usually a run's (`train/`, `evaluate/`).
- Every `agile ...` line of a code block parses: its command exists, `--help` of that command
  runs, and the line's options and values are accepted by it (placeholders such as RUN are
  arguments like any other; `[--opt value]` is optional, `a|b` takes the first choice). An
  `agile ...` mention inside a sentence names an existing command and options.
- Every `make` target, `agile-cli[extra]` and relative link (with its #anchor) exists.
Outputs (`runs/...`, `figures/...`, `RUN/...`) are not source paths and are not checked.
"""

from __future__ import annotations

import ast
import functools
import re
import shlex
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "agile_cli"
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
ROOT_FILES = {"README.md", "Makefile", "pyproject.toml"}
SOURCE_ROOTS = ("src/", "tests/", "experiments/", "docs/")
# names that end a run's output file, never a module (`metrics.json`, `controller.onnx`, ...)
OUTPUT_SUFFIXES = {"json", "jsonl", "md", "mcap", "pt", "pt2", "onnx", "toml", "png", "svg", "pdf", "csv", "gif",
                   "txt", "xml", "lock", "py"}

FENCE = re.compile(r"^```[^\n]*\n(.*?)^```[ \t]*$", re.M | re.S)
INLINE = re.compile(r"`([^`]+)`")  # a span may wrap onto the next line
LINK = re.compile(r"\[[^\]\n]*\]\(([^)\s]+)\)")
SYMBOL = re.compile(r"^([\w./-]+\.py):([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*)")
DOTTED = re.compile(r"^[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+$")
OPTIONAL_GROUP = re.compile(r"\[(--[^\[\]]*)\]")  # `[--status finished]`: an optional part of a command line


@dataclass(frozen=True)
class Snippet:
    doc: Path
    line: int
    text: str
    in_block: bool  # a line of a fenced code block (else an inline code span)

    def where(self) -> str:
        return f"{self.doc.relative_to(ROOT)}:{self.line}"


def snippets(doc: Path) -> list[Snippet]:
    """Every code-block line and every inline code span of `doc`, with its line number."""
    text = doc.read_text(encoding="utf-8")
    out: list[Snippet] = []
    prose = list(text)
    for block in FENCE.finditer(text):
        first = text.count("\n", 0, block.start(1)) + 1
        for i, line in enumerate(block.group(1).splitlines()):
            if line.strip():
                out.append(Snippet(doc, first + i, line, True))
        prose[block.start():block.end()] = re.sub(r"[^\n]", " ", block.group(0))  # keep line numbers
    prose_text = "".join(prose)
    for span in INLINE.finditer(prose_text):
        text = span.group(1).replace("\n", " ").replace("\\|", "|")
        out.append(Snippet(doc, prose_text.count("\n", 0, span.start()) + 1, text, False))
    return out


def prose_without_blocks(doc: Path) -> str:
    return FENCE.sub(lambda m: re.sub(r"[^\n]", " ", m.group(0)), doc.read_text(encoding="utf-8"))


# --------------------------------------------------------------------------- source names
def _defined_names(body: list[ast.stmt]) -> set[str]:
    names: set[str] = set()
    for node in body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            for target in node.targets:
                names |= {n.id for n in ast.walk(target) if isinstance(n, ast.Name)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
    return names


@functools.cache
def _module_tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"))


def symbol_problem(path: Path, symbol: str) -> str | None:
    """None if `symbol` (`name` or `Class.attr`) is defined in the module at `path`."""
    tree = _module_tree(path)
    head, *rest = symbol.split(".")
    if head not in _defined_names(tree.body):
        return f"{path.relative_to(ROOT)} defines no {head}"
    if rest:
        classes = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == head]
        if classes and rest[0] not in _defined_names(classes[0].body):
            return f"{path.relative_to(ROOT)}: {head} has no {rest[0]}"
    return None


def module_problem(parts: list[str]) -> str | None:
    """None if `parts` (a dotted name under agile_cli) is a module, or a name defined in one."""
    for i in range(len(parts), 0, -1):
        base = PACKAGE.joinpath(*parts[:i])
        module = base.with_suffix(".py") if base.with_suffix(".py").is_file() else base / "__init__.py"
        rest = parts[i:]
        if module.is_file():
            return symbol_problem(module, ".".join(rest)) if rest else None
        if base.is_dir() and not rest:
            return None
    return f"agile_cli.{'.'.join(parts)}: no such module"


def _model_of(annotation) -> type | None:
    from pydantic import BaseModel

    for candidate in (annotation, *typing.get_args(annotation)):
        if isinstance(candidate, type) and issubclass(candidate, BaseModel):
            return candidate
    return None


def config_problem(parts: list[str]) -> str | None:
    """None if `parts` is a key of the training config (`env.commands.vx`); a message otherwise."""
    from agile_cli.rl.config import TrainConfig

    model = TrainConfig
    for i, part in enumerate(parts):
        if model is None or part not in model.model_fields:
            return f"config key {'.'.join(parts)}: no {part!r} in {'.'.join(parts[:i]) or 'the config'}"
        model = _model_of(model.model_fields[part].annotation)
    return None


@functools.cache
def config_sections() -> frozenset[str]:
    from agile_cli.rl.config import TrainConfig

    return frozenset(name for name, field in TrainConfig.model_fields.items() if _model_of(field.annotation))


def dotted_problem(name: str) -> str | None:
    """A dotted name that starts with a config section or a module of agile_cli must be one
    of the two; any other dotted name (`torch.export`, `metrics.jsonl`) is not checked."""
    parts = name.removeprefix("agile_cli.").split(".")
    if parts[-1] in OUTPUT_SUFFIXES:
        return None
    problems = []
    if parts[0] in config_sections():
        problems.append(config_problem(parts))
    if (PACKAGE / parts[0]).is_dir() or (PACKAGE / f"{parts[0]}.py").is_file():
        problems.append(module_problem(parts))
    return problems[0] if problems and all(problems) else None


def path_problem(word: str, doc: Path) -> str | None:
    """None if `word` is no source path, or names one that exists; a message otherwise."""
    word = word.strip("\"'(),;")
    if not word or any(c in word for c in "<>*{}$=") or word.startswith(("http", "runs/", "figures/", "/")):
        return None
    if match := SYMBOL.match(word):
        target = _source_file(match.group(1))
        if target is None or not target.is_file():
            return f"{match.group(1)}: no such file"
        return symbol_problem(target, match.group(2))
    word = word.rstrip(".:")
    if "::" in word:  # a test node
        file, _, test = word.partition("::")
        target = ROOT / file
        if not target.is_file():
            return f"{file}: no such file"
        return symbol_problem(target, test.split("[")[0])
    first = word.split("/")[0]
    if word in ROOT_FILES:
        return None if (ROOT / word).exists() else f"{word}: no such file"
    if word.startswith(SOURCE_ROOTS):
        return None if (ROOT / word).exists() else f"{word}: no such file or folder"
    if re.fullmatch(r"[A-Z][A-Z_]*", first.split(".")[0]):  # RUN/..., FILE.xml, COPY: placeholders
        return None
    if word.endswith(".py") or (word.endswith(".xml") and "/" in word):
        target = _source_file(word)
        return None if target is not None and target.is_file() else f"{word}: no such file under src/agile_cli/"
    if word.endswith("/") and doc.name == "architecture.md" and re.fullmatch(r"[a-z_]+(/[a-z_]+)*/", word):
        return None if (PACKAGE / word).is_dir() else f"{word}: no such package under src/agile_cli/"
    if DOTTED.match(word):
        return dotted_problem(word)
    return None


def _source_file(name: str) -> Path | None:
    if name.startswith(("src/", "tests/")):
        return ROOT / name
    if "/" in name or name.endswith(".py"):
        return PACKAGE / name
    return None


def _words(text: str) -> list[str]:
    """The words of a snippet, and the key of each `key=value` word (`ppo.desired_kl=0.01`)."""
    words = text.split()
    return words + [w.split("=")[0] for w in words if "=" in w]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_named_source_path_exists(doc):
    problems = []
    for snippet in snippets(doc):
        for word in _words(snippet.text):
            if problem := path_problem(word, doc):
                problems.append(f"{snippet.where()}: `{word.strip(chr(39) + chr(34))}`: {problem}")
    assert not problems, "\n".join(dict.fromkeys(problems))


# --------------------------------------------------------------------------- agile commands
@functools.cache
def _cli():
    import typer.main

    from agile_cli.cli.main import app

    return app, typer.main.get_command(app)


@functools.cache
def _help_of(path: tuple[str, ...]) -> tuple[int, str]:
    from typer.testing import CliRunner

    app, _ = _cli()
    result = CliRunner().invoke(app, [*path, "--help"], env={"COLUMNS": "200"})
    return result.exit_code, result.output


def command_line(text: str) -> list[str] | None:
    """The arguments of an `agile ...` line (comment, prompt, optional brackets and
    alternatives resolved), or None if it is no agile command."""
    text = text.strip().removeprefix("$ ")
    if not text.startswith("agile "):
        return None
    while OPTIONAL_GROUP.search(text):
        text = OPTIONAL_GROUP.sub(r"\1", text)
    try:
        words = shlex.split(text, comments=True)
    except ValueError as e:
        raise AssertionError(f"{text!r}: {e}") from None
    args = [w.split("|")[0] if "|" in w and not w.startswith("-") else w for w in words[1:]]
    return None if args[:1] == ["..."] else args  # `agile ...`: agile commands in general


def command_problem(args: list[str], full: bool) -> str | None:
    """None if the `agile` command `args` exists and takes these options (and, if `full`,
    parses as a whole: values, arguments, counts)."""
    from typer._click.exceptions import ClickException

    _, command = _cli()
    path: list[str] = []
    rest = list(args)
    while hasattr(command, "commands") and rest and not rest[0].startswith("-"):
        name = rest.pop(0)
        if name not in command.commands:
            return f"agile {' '.join(path)} has no command {name!r} (has: {', '.join(command.commands)})".replace("  ", " ")
        command, path = command.commands[name], [*path, name]
    code, output = _help_of(tuple(path))
    if code != 0 or "Usage" not in output:
        return f"`agile {' '.join(path)} --help` exited {code}: {output[-300:]}"
    accepted = {"--help"} | {o for p in command.params for o in (*p.opts, *p.secondary_opts)}
    for word in rest:
        if word.startswith("-") and word != "-" and not re.fullmatch(r"-\d.*", word):
            option = word.split("=")[0]
            if option not in accepted:
                return f"agile {' '.join(path)}: no option {option} (has: {', '.join(sorted(accepted))})"
    if hasattr(command, "commands"):
        return None if not full or rest else f"agile {' '.join(path)}: a group, not a command"
    if full:
        try:
            command.make_context(path[-1], list(rest))
        except ClickException as e:
            return f"agile {' '.join(path)} {' '.join(rest)}: {e.format_message()}"
    set_keys = [rest[i + 1].split("=")[0] for i, w in enumerate(rest[:-1]) if w == "--set"]
    for key in set_keys:
        if problem := config_problem(key.split(".")):
            return f"--set {key}: {problem}"
    return None


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_agile_command_line_parses(doc):
    problems = []
    for snippet in snippets(doc):
        args = command_line(snippet.text)
        if args is not None and (problem := command_problem(args, full=snippet.in_block)):
            problems.append(f"{snippet.where()}: `{snippet.text.strip()}`: {problem}")
    assert not problems, "\n".join(problems)


# --------------------------------------------------------------------------- make, extras, links
@functools.cache
def make_targets() -> frozenset[str]:
    return frozenset(re.findall(r"^([\w-]+):", (ROOT / "Makefile").read_text(), re.M))


@functools.cache
def extras() -> frozenset[str]:
    return frozenset(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"])


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


@functools.cache
def anchors(doc: Path) -> frozenset[str]:
    seen: dict[str, int] = {}
    found = set()
    for heading in re.findall(r"^#{1,6}\s+(.+?)\s*#*$", prose_without_blocks(doc), re.M):
        base = slug(heading)
        found.add(f"{base}-{seen[base]}" if base in seen else base)  # GitHub numbers repeated headings
        seen[base] = seen.get(base, 0) + 1
    return frozenset(found)


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_make_targets_extras_and_links_exist(doc):
    problems = []
    for snippet in snippets(doc):
        text = snippet.text.strip().removeprefix("$ ")
        if text.startswith("make "):
            for target in shlex.split(text, comments=True)[1:]:
                if "=" not in target and not target.startswith("-") and target not in make_targets():
                    problems.append(f"{snippet.where()}: `{text}`: the Makefile has no target {target!r}")
        for extra in re.findall(r"agile-cli\[([\w,-]+)\]", text):
            problems += [f"{snippet.where()}: no extra {e!r} in pyproject.toml" for e in extra.split(",") if e not in extras()]
    prose = prose_without_blocks(doc)
    for link in LINK.finditer(prose):
        target = link.group(1)
        if re.match(r"[a-z]+:", target):
            continue
        file, _, anchor = target.partition("#")
        path = (doc.parent / file).resolve() if file else doc
        where = f"{doc.relative_to(ROOT)}:{prose.count(chr(10), 0, link.start()) + 1}"
        if not path.exists():
            problems.append(f"{where}: link {target}: no such file")
        elif anchor and path.suffix == ".md" and anchor not in anchors(path):
            problems.append(f"{where}: link {target}: {path.name} has no heading #{anchor}")
    assert not problems, "\n".join(problems)
