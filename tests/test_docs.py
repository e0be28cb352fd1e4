"""Docs that cannot drift: the commands and paths that README.md and docs/*.md show are real.

- Every ``ocean-bench ...`` command shown in a fenced code block or an inline code span (shell
  chains split at ``&&``, ``||``, ``|`` and ``;``; ``\\`` continuations joined; ``#`` comments dropped)
  parses against the CLI: its subcommands exist and its options and arguments are accepted
  (click's ``make_context``, which parses without running the command). A bare command name in prose
  (``ocean-bench report``) only has to exist.
- A ``run suite`` of a suite in ``suites/`` also runs, with ``--dry-run`` (added when not shown) and
  fixed update rates, so the suite expands and its ``--only`` filters match; a suite that is only a
  path to a file the doc tells the reader to write is parsed only.
- Every repository path a doc names (in code, or as a link or image relative to the doc) exists; a
  ``file.py::name`` or ``file.py::Class.method`` reference names something defined in that file; a
  link's ``#anchor`` is a heading of its target. Paths under ``reports/<suite>/`` and
  ``results/<suite>/`` are outputs and are checked only for the suites whose outputs are committed.
"""

from __future__ import annotations

import collections
import re
import shlex
from pathlib import Path

import pytest
import torch
import typer
from typer.main import get_command
from typer.testing import CliRunner

from ocean_bench.cli import app

try:  # typer >= 0.22 carries its own copy of click
    from typer._click.exceptions import UsageError
except ImportError:
    from click.exceptions import UsageError

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
#: first path components of the repository's files that docs name
TOP = ("ocean_bench", "tests", "scripts", "suites", "docs", "reports", "results", "baselines", "benchmarks", ".ci")
TOPS = "|".join(map(re.escape, TOP))
PATH = re.compile(rf"(?<![\w./~$-])((?:{TOPS})/[\w./<>*:-]*|README\.md|noxfile\.py|pyproject\.toml)")
FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.S | re.M)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
SEPARATORS = {"&&", "||", "|", ";", "&"}


def fenced_and_prose(text: str) -> tuple[list[str], str]:
    """(the fenced code blocks' bodies, the text outside them)."""
    return FENCE.findall(text), FENCE.sub("", text)


def inline_code(prose: str) -> list[str]:
    """The inline code spans of ``prose``; a span may wrap onto the next line."""
    return [" ".join(s.split()) for s in re.findall(r"`([^`]+)`", prose)]


def shell_commands(line: str) -> list[list[str]]:
    """The ``ocean-bench`` commands of one shell line, as argument lists (after ``ocean-bench``)."""
    lex = shlex.shlex(line, posix=True, punctuation_chars=";&|")
    lex.whitespace_split = True
    lex.commenters = "#"
    try:
        tokens = list(lex)
    except ValueError:  # not shell (an unbalanced quote in prose)
        return []
    out, seg = [], []
    for tok in [*tokens, ";"]:
        if tok in SEPARATORS:
            if seg and seg[0] == "ocean-bench":
                out.append(seg[1:])
            seg = []
        else:
            seg.append(tok)
    return out


def doc_commands(text: str) -> list[list[str]]:
    blocks, prose = fenced_and_prose(text)
    lines = [ln for b in blocks for ln in b.replace("\\\n", " ").splitlines()] + inline_code(prose)
    return [cmd for ln in lines for cmd in shell_commands(ln)]


def all_commands() -> list[tuple[str, tuple[str, ...]]]:
    """(doc name, args) of every command shown, each once."""
    seen = {}
    for doc in DOCS:
        for cmd in doc_commands(doc.read_text()):
            seen.setdefault(tuple(cmd), doc.relative_to(REPO).as_posix())
    return [(doc, cmd) for cmd, doc in seen.items()]


COMMANDS = all_commands()


def parse(args: list[str]) -> typer.Context | None:
    """Parse ``ocean-bench args`` without running it: the leaf command's context, or None when
    ``args`` is only a command path (a name in prose). Raises UsageError on a bad command line."""
    cmd = get_command(app)
    parent, name, rest = None, "ocean-bench", list(args)
    while hasattr(cmd, "list_commands"):  # a group
        if not rest:
            return None
        parent = typer.Context(cmd, info_name=name, parent=parent)
        name = rest.pop(0)
        sub = cmd.get_command(parent, name)
        if sub is None:
            raise UsageError(f"no command {name!r} under {parent.command_path!r}")
        cmd = sub
    if not rest and not any(p.required for p in cmd.params):
        return cmd.make_context(name, [], parent=parent)
    if not rest:
        return None
    return cmd.make_context(name, rest, parent=parent)


def repo_suite(args: tuple[str, ...]) -> bool:
    """Whether ``args`` is ``run suite NAME ...`` with NAME a suite of the repository's suites/."""
    return args[:2] == ("run", "suite") and len(args) > 2 and (REPO / "suites" / f"{args[2]}.toml").is_file()


def test_the_extraction_sees_chains_continuations_comments_and_inline_code():
    text = ("Run `ocean-bench status\nsmoke` or `pip install ocean-bench[ray]`.\n\n```bash\n"
            "python3 -m venv .venv && ocean-bench run suite smoke && ocean-bench report smoke\n"
            "ocean-bench run single --task hopper-random-v2 \\\n    --seed 0   # a comment --bogus\n```\n")
    assert doc_commands(text) == [["run", "suite", "smoke"], ["report", "smoke"],
                                  ["run", "single", "--task", "hopper-random-v2", "--seed", "0"],
                                  ["status", "smoke"]]


def test_parse_refuses_a_renamed_flag_and_an_unknown_command():
    assert parse(["run", "suite", "smoke", "--workers", "2", "--threads", "1"]).params["threads"] == 1
    assert parse(["report"]) is None  # a command name in prose
    with pytest.raises(UsageError):
        parse(["run", "suite", "smoke", "--worker", "2"])
    with pytest.raises(UsageError):
        parse(["run", "suites", "smoke"])
    with pytest.raises(UsageError):
        parse(["run", "suite", "smoke", "--workers", "two"])


def test_the_docs_show_commands():
    assert len(COMMANDS) > 20
    assert any(repo_suite(cmd) for _, cmd in COMMANDS)


@pytest.mark.parametrize("doc, args", COMMANDS, ids=[" ".join(c)[:60] for _, c in COMMANDS])
def test_every_command_shown_parses(doc, args):
    try:
        parse(list(args))
    except UsageError as exc:
        pytest.fail(f"{doc}: `ocean-bench {' '.join(args)}` does not parse: {exc.format_message()}")


@pytest.fixture
def fixed_rates(monkeypatch):
    """Dry runs estimate the cost from fixed rates instead of measuring this machine (minutes)."""
    from ocean_bench import estimate

    monkeypatch.setattr(estimate, "measured_rates", lambda *a, **k: collections.defaultdict(lambda: 100.0))


SUITE_RUNS = [(doc, cmd) for doc, cmd in COMMANDS if repo_suite(cmd)]


@pytest.mark.parametrize("doc, args", SUITE_RUNS, ids=[" ".join(c)[:60] for _, c in SUITE_RUNS])
def test_every_suite_run_shown_dry_runs(doc, args, fixed_rates, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing it might write lands in the repository
    argv = [*args, *([] if "--dry-run" in args else ["--dry-run"])]
    res = CliRunner().invoke(app, argv)
    assert res.exit_code == 0, f"{doc}: `ocean-bench {' '.join(argv)}` exited {res.exit_code}:\n{res.output}"
    text = " ".join(res.output.split())  # however wrapped
    if "cuda" in args and not torch.cuda.is_available():  # a GPU suite planned on a machine without a GPU
        assert "gradient steps; cost unknown here: this machine keeps no cuda rates" in text
    else:
        assert "gradient steps; estimated" in text  # the cost line


def doc_paths(doc: Path) -> list[str]:
    """The repository paths ``doc`` names: in its code and prose (relative to the repository root), and
    in its links and images (relative to the doc), as paths from the root, with any ``#anchor``."""
    text = doc.read_text()
    out = []
    for target in LINK.findall(text):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        path, _, anchor = target.partition("#")
        rel = (doc.parent / path).resolve().relative_to(REPO).as_posix()
        out.append(rel + (f"#{anchor}" if anchor else ""))
    text = LINK.sub("", text)
    out += [m.rstrip(".:,") for m in PATH.findall(text)]
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def check_path(ref: str) -> str | None:
    """None when ``ref`` (a path, maybe with ``::name`` or ``#anchor``) exists, else what is wrong."""
    ref, _, anchor = ref.partition("#")
    path, _, name = ref.partition("::")
    parts = path.split("/")
    if parts[0] in ("reports", "results") and len(parts) > 2 and not (REPO / parts[0] / parts[1]).is_dir():
        return None  # an output of a suite whose outputs are not committed
    if "<" in path:  # a pattern: its fixed part must exist
        path = path[: path.index("<")].rpartition("/")[0]
    if "*" in path:
        return None if list(REPO.glob(path)) else f"{path} matches no file"
    file = REPO / path
    if not file.exists():
        return f"{path} does not exist"
    if name:
        last = name.split(".")[-1]
        if not re.search(rf"^\s*(def|class)\s+{re.escape(last)}\b|^{re.escape(last)}\s*[:=]", file.read_text(), re.M):
            return f"{path} defines no {name}"
    if anchor:
        headings = {slug(h) for h in re.findall(r"^#+\s+(.*)$", file.read_text(), re.M)}
        if anchor not in headings:
            return f"{path} has no heading #{anchor}"
    return None


@pytest.mark.parametrize("doc", DOCS, ids=[d.relative_to(REPO).as_posix() for d in DOCS])
def test_every_path_a_doc_names_exists(doc):
    refs = doc_paths(doc)
    bad = sorted({f"{r}: {why}" for r in refs if (why := check_path(r))})
    assert not bad, f"{doc.relative_to(REPO)} names what is not in the repository:\n" + "\n".join(bad)


def test_the_path_check_sees_missing_files_names_and_anchors():
    assert check_path("ocean_bench/train.py::run_population") is None
    assert check_path("ocean_bench/rollout/ocean.py::OceanRollout.select") is None
    assert check_path("ocean_bench/train.py::no_such_function") == "ocean_bench/train.py defines no no_such_function"
    assert check_path("ocean_bench/no_such.py") == "ocean_bench/no_such.py does not exist"
    assert check_path("docs/data.md#fingerprints") is None
    assert check_path("docs/data.md#no-such-heading") == "docs/data.md has no heading #no-such-heading"
    assert check_path("results/<suite>/runs/<run_id>.parquet") is None
    assert check_path("results/evidence/_dynamics/*.pt") is None
    assert check_path("reports/evidence/figures/no_such.png") is not None
    assert check_path("reports/smoke/index.html") is None  # written by `ocean-bench report smoke`


def suite_blocks() -> list[tuple[str, str]]:
    """(doc name, text) of every TOML block in the docs that is a suite file (has a ``[[matrix]]``)."""
    fence = re.compile(r"^```toml\n(.*?)^```", re.S | re.M)
    return [(doc.relative_to(REPO).as_posix(), body) for doc in DOCS for body in fence.findall(doc.read_text())
            if "[[matrix]]" in body]


def test_every_suite_file_shown_loads(tmp_path, monkeypatch):
    """With the example package's plugins declared in-process (docs/plugins.md shows their suites), not
    pip-installed: the default test run does not depend on what is installed."""
    from plugin_fixtures import EXAMPLE_ENTRY_POINTS, reset_plugins, use_plugins

    from ocean_bench.suites import load_suite

    use_plugins(monkeypatch, tmp_path / "site", {"ocean-bench-examples": EXAMPLE_ENTRY_POINTS})
    blocks = suite_blocks()
    assert blocks
    try:
        for i, (doc, body) in enumerate(blocks):
            path = tmp_path / f"shown{i}.toml"
            path.write_text(body)
            assert load_suite(str(path)).specs, f"{doc}: the suite file shown gives no runs"
    finally:
        reset_plugins()  # the plugins' caches must not outlive the declaration


def test_the_rambo_upstream_suite_shown_gives_upstream_alpha_lr_and_target_entropy(tmp_path):
    """docs/differences.md: RAMBO's alpha lr 1e-4 and target entropy -|A| (upstream run_rambo.py)."""
    from ocean_bench.config import resolve_agent
    from ocean_bench.data.tasks import get_task
    from ocean_bench.suites import load_suite

    (body,) = [b for doc, b in suite_blocks() if doc == "docs/differences.md"]
    path = tmp_path / "rambo_upstream.toml"
    path.write_text(body)
    specs = load_suite(str(path)).specs
    assert {sp.agent.algo for sp in specs} == {"rambo"}
    for sp in specs:
        agent = resolve_agent(sp.agent)
        assert agent.alpha_lr == 1e-4
        assert agent.target_entropy == -get_task(sp.data.task).act_dim
