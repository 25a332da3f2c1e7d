"""The documentation holds together: README length, relative links and anchors, the
options the README quotes, and docs/benchmarks.md written only by benchmark runs
(through benchmarks/_markdown.py, tested here too)."""
from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md")])
README_MAX_LINES = 200

FENCE = re.compile(r"^\s*(```|~~~)")
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


def prose_lines(text: str):
    """(line number, line) outside fenced code blocks, with inline code spans blanked."""
    fenced = False
    for i, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            yield i, re.sub(r"`[^`]*`", lambda m: " " * len(m.group()), line)


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: link text kept, lower case, punctuation dropped
    (letters, digits, '_' and '-' stay), spaces to '-'."""
    heading = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)
    heading = re.sub(r"<[^>]+>", "", heading).strip().lower()
    return re.sub(r"[^\w\- ]", "", heading).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    fenced, seen, out = False, {}, set()
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        m = None if fenced else HEADING.match(line)
        if m:
            s = slug(m.group(2))
            n = seen.get(s, 0)
            seen[s] = n + 1
            out.add(s if n == 0 else f"{s}-{n}")
    return out


def links(path: Path):
    for i, line in prose_lines(path.read_text(encoding="utf-8")):
        for m in LINK.finditer(line):
            yield i, m.group(1)


def test_slug_matches_github():
    assert slug("The indexed model `WS/model/`") == "the-indexed-model-wsmodel"
    assert slug("Synthetic test videos: `heritage3d synth --mode video`") == \
        "synthetic-test-videos-heritage3d-synth---mode-video"
    assert slug("three.js: vendored, pinned, how to update") == "threejs-vendored-pinned-how-to-update"


def test_readme_is_short():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}: details go to docs/)"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(doc: Path):
    broken = []
    for line, target in links(doc):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:, file:
            continue
        file, _, anchor = target.partition("#")
        dest = (doc.parent / file).resolve() if file else doc
        if not dest.exists():
            broken.append(f"{doc.name}:{line}: {target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{doc.name}:{line}: {target} (no heading with anchor #{anchor})")
    assert not broken, "\n".join(broken)


def test_link_checker_catches_breakage(tmp_path):
    (tmp_path / "a.md").write_text("# Top\n\n[ok](b.md#part-two) [bad](c.md) [no anchor](b.md#nope)\n"
                                   "```\n[ignored](in-code.md)\n```\n`[ignored](span.md)`\n")
    (tmp_path / "b.md").write_text("# B\n\n## Part two\n")
    found = [t for _, t in links(tmp_path / "a.md")]
    assert found == ["b.md#part-two", "c.md", "b.md#nope"]
    assert anchors(tmp_path / "b.md") == {"b", "part-two"}


def quoted_commands(doc: Path) -> list[tuple[int, list[str]]]:
    """(line, argv) of the `heritage3d ...` command lines a document quotes: in code
    blocks (continuations joined: a trailing backslash, or an indented line starting with
    an option or a bracket; comments dropped) and, in README.md, in inline code."""
    out, fenced, cmd = [], False, None  # cmd: [start line, text, ends with a backslash]

    def flush():
        if cmd:
            argv = cmd[1].split(" #")[0].split()
            out.append((cmd[0], argv[next(k for k, t in enumerate(argv) if t.endswith("heritage3d")):]))

    for i, line in enumerate(doc.read_text(encoding="utf-8").splitlines(), 1):
        if FENCE.match(line):
            flush()
            fenced, cmd = not fenced, None
            continue
        if not fenced:
            if doc.name == "README.md":
                out += [(i, s.split()) for s in re.findall(r"`(heritage3d [a-z][^`]*)`", line)]
            continue
        if cmd and (cmd[2] or re.match(r"\s+[\[(-]", line)):
            cmd[1] += " " + line
        else:
            flush()
            cmd = [i, line, False] if re.match(r"\s*(\.venv/bin/)?heritage3d [a-z]", line) else None
        if cmd:
            cmd[2] = cmd[1].rstrip().endswith("\\")
            cmd[1] = cmd[1].rstrip().rstrip("\\")
    flush()
    return out


def test_quoted_commands_are_found(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("```\nheritage3d fuse -w WS \\\n    --method vote   # comment --nope\nls -l\n"
                   "heritage3d run IMAGES -w WS\n    [--format ply]\n  --not-this\n```\n"
                   "`heritage3d COMMAND --help`\n")
    assert quoted_commands(doc) == [(2, ["heritage3d", "fuse", "-w", "WS", "--method", "vote"]),
                                    (5, ["heritage3d", "run", "IMAGES", "-w", "WS", "[--format", "ply]",
                                         "--not-this"])]


def test_quoted_options_exist():
    """Every option the README and docs/ quote for a command is one that command accepts
    (so renamed options cannot leave the docs behind)."""
    import click

    from heritage3d.cli import main as cli

    helps, missing, n = {}, [], 0
    for doc in DOCS:
        for line, argv in quoted_commands(doc):
            n += 1
            path, group, last = [], cli, 0
            for k, tok in enumerate(argv[1:], 1):  # the (sub)command path: `catalogue OUT query`
                if not isinstance(group, click.Group):
                    break
                if tok in group.commands:
                    path.append(tok)
                    group, last = group.commands[tok], k
                elif tok.startswith("-"):
                    break
            if not path:
                missing.append(f"{doc.name}:{line}: unknown command {argv[1]!r}")
                continue
            key = " ".join(path)
            if key not in helps:  # the help text, as `heritage3d KEY --help` prints it
                helps[key] = group.get_help(click.Context(group, info_name=key, terminal_width=200))
            rest = argv[last + 1:]
            takes_args = bool(re.search(r"\[OPTIONS\]\s*\S", helps[key].splitlines()[0]))  # its usage line
            if rest and not rest[0].startswith(("-", "[", "(", "|")) and not takes_args:
                missing.append(f"{doc.name}:{line}: heritage3d {key} takes no argument {rest[0]!r}")
            for opt in re.findall(r"(?<![\w./-])(--?[a-zA-Z][\w.-]*)", " ".join(argv[1:])):
                if re.fullmatch(r"--?[A-Z][A-Z.]*", opt):
                    continue  # a placeholder such as --STAGE.OPTION
                if not re.search(rf"(^|[\s,/\[]){re.escape(opt)}([\s,=/\]]|$)", helps[key], re.M):
                    missing.append(f"{doc.name}:{line}: heritage3d {key} {opt}")
    assert n >= 30, n  # the README's quick start and command table, the stage docs' synopses
    assert not missing, "documented options the commands do not have:\n" + "\n".join(missing)


def test_api_md_matches_the_code():
    """Every function docs/api.md documents exists, with the parameters it lists, in order."""
    import importlib
    import inspect

    text = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    documented = re.findall(r"`(heritage3d(?:\.\w+)+)\(([^()`]*)\)", text)
    assert len(documented) >= 20, documented
    wrong = []
    for dotted, params in documented:
        parts = dotted.split(".")
        for k in range(len(parts) - 1, 0, -1):  # longest importable module prefix
            try:
                obj = importlib.import_module(".".join(parts[:k]))
                break
            except ImportError:
                continue
        try:
            for name in parts[k:]:
                obj = getattr(obj, name)
        except AttributeError:
            wrong.append(f"{dotted}: no such function")
            continue
        names = [p.split("=")[0].strip() for p in params.split(",") if p.strip()]
        actual = list(inspect.signature(obj).parameters)
        if names != actual[:len(names)] or any(inspect.signature(obj).parameters[a].default is inspect.Parameter.empty
                                               for a in actual[len(names):]):
            wrong.append(f"{dotted}({', '.join(names)}): the code has ({', '.join(actual)})")
    assert not wrong, "\n".join(wrong)


# --- docs/benchmarks.md and benchmarks/_markdown.py ---------------------------------

def _helper():
    spec = importlib.util.spec_from_file_location("_markdown", ROOT / "benchmarks" / "_markdown.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


SECTION = re.compile(r"<!-- bench:([\w.-]+) start -->\n(.*?)\n<!-- bench:\1 end -->", re.S)
STAMP = re.compile(r"^Run (\d{4}-\d\d-\d\d \d\d:\d\d) UTC on (.+?), (\d+) cores, (.+?); "
                   r"load average \(1/5/15 min\) (.+?) at start, (.+?) at the end; wall time .+?\. Command:\n\n"
                   r"```\n(python benchmarks/([\w.-]+)\.py[^\n]*)\n```", re.M)


def check_benchmarks_md(text: str) -> list[str]:
    """Problems of a benchmarks page: figures outside a stamped section, a section
    without its run's stamp, a stamp whose command is not the section's script."""
    problems = []
    starts = re.findall(r"<!-- bench:([\w.-]+) start -->", text)
    ends = re.findall(r"<!-- bench:([\w.-]+) end -->", text)
    if starts != ends or len(set(starts)) != len(starts):
        problems.append(f"unbalanced or repeated section markers: {starts} / {ends}")
    outside = SECTION.sub("", text)
    if re.search(r"\d", outside):
        problems.append("digits outside the benchmark sections (figures must come from a run): "
                        + repr(re.findall(r"[^\n]*\d[^\n]*", outside)[:3]))
    for name, body in SECTION.findall(text):
        stamps = STAMP.findall(body)
        if not stamps:
            prose = "\n".join(line for _, line in prose_lines(body))
            if "Not yet run with" not in body or re.search(r"\d", prose):
                problems.append(f"section {name}: no run stamp (date, machine, command) but figures or no "
                                "'Not yet run with' note")
        elif len(stamps) > 1:
            problems.append(f"section {name}: {len(stamps)} stamps")
        elif stamps[0][7] != name and not name.startswith(stamps[0][7] + "_"):  # a script may own NAME_PART sections
            problems.append(f"section {name}: stamped by benchmarks/{stamps[0][7]}.py")
    return problems


def test_benchmarks_md_comes_from_runs():
    assert check_benchmarks_md((ROOT / "docs" / "benchmarks.md").read_text(encoding="utf-8")) == []


def test_benchmarks_md_check_catches_pasted_figures(tmp_path):
    md = _helper()
    page = tmp_path / "b.md"
    md.write_section("fuse", ["| a |\n|---|\n| 0.98 |"], path=page,
                     command="python benchmarks/fuse.py --markdown")
    assert check_benchmarks_md(page.read_text()) == []
    text = page.read_text()
    assert check_benchmarks_md(text + "\nPasted: 0.98 mIoU.\n")  # a figure outside a section
    assert check_benchmarks_md(text.replace("Run ", "Ran "))  # figures without a stamp
    assert check_benchmarks_md(text.replace("benchmarks/fuse.py", "benchmarks/texture.py"))  # wrong script
    assert check_benchmarks_md(text.replace("<!-- bench:fuse end -->", ""))  # unbalanced


def test_write_section_replaces_only_its_own(tmp_path):
    md = _helper()
    page = tmp_path / "docs" / "benchmarks.md"
    md.write_section("a", "first A", path=page, command="python benchmarks/a.py")
    md.write_section("b", ["B one", md.md_table(["x", "y"], [[1, 0.25], ["n", float("nan")]])], path=page,
                     title="Bee", command="python benchmarks/b.py --n 3")
    md.write_section("a", "second A", path=page, notes="reduced run", command="python benchmarks/a.py --small")
    text = page.read_text()
    assert text.startswith("# Benchmarks")
    assert "first A" not in text and "second A" in text and "reduced run" in text
    assert text.index("bench:a start") < text.index("bench:b start")  # replaced in place
    assert "| 1 | 0.250 |" in text and "| n | – |" in text and "## Bee" in text
    assert "python benchmarks/a.py --small" in text and "python benchmarks/b.py --n 3" in text
    assert [p.name for p in page.parent.iterdir()] == ["benchmarks.md"]  # no temp file left behind
    (name, section), = [s for s in SECTION.findall(text) if s[0] == "b"]
    when, cpu, cores, gpu, load0, load1, command, script = STAMP.search(section).groups()
    assert int(cores) >= 1 and cpu and gpu and script == "b" and re.match(r"[\d.]+ / [\d.]+ / [\d.]+", load1)


def test_helper_refuses_bad_input(tmp_path):
    md = _helper()
    with pytest.raises(ValueError):
        md.md_table(["x", "y"], [[1]])
    with pytest.raises(ValueError):
        md.write_section("no spaces allowed", "x", path=tmp_path / "b.md")
    page = tmp_path / "c.md"
    page.write_text("# B\n\n<!-- bench:a start -->\nhalf a section\n")
    with pytest.raises(ValueError):
        md.write_section("a", "x", path=page)
    assert page.read_text() == "# B\n\n<!-- bench:a start -->\nhalf a section\n"  # untouched


def test_helper_imports_no_heavy_modules():
    """benchmarks/_markdown.py must not change what a benchmark measures."""
    src = (ROOT / "benchmarks" / "_markdown.py").read_text()
    imported = set(re.findall(r"^\s*(?:import|from)\s+([\w.]+)", src, re.M))
    assert not imported & {"numpy", "torch", "pycolmap", "open3d", "cv2", "pandas", "heritage3d"}, imported


def test_every_benchmark_has_markdown():
    scripts = sorted(p for p in (ROOT / "benchmarks").glob("*.py") if not p.name.startswith("_"))
    lacking = [p.name for p in scripts if "write_section(" not in p.read_text() or "--markdown" not in
               p.read_text() and "add_markdown_arg(" not in p.read_text()]
    assert len(scripts) >= 8 and not lacking, lacking


def test_license_matches_pyproject():
    import tomllib

    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    licence = meta.get("license")
    licence = licence.get("text") if isinstance(licence, dict) else licence
    text = (ROOT / "LICENSE").read_text()
    assert licence == "MIT" and text.startswith("MIT License")
    assert "Copyright (c) 2026 the heritage3d authors" in text
    assert "THE SOFTWARE IS PROVIDED \"AS IS\"" in text
