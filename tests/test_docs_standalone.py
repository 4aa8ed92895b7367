"""Docs that stand alone (issue 12): a user has this repository only. Every repository path
cited in README.md, docs/*.md, bags/README.md and the module docstrings of the package,
scripts/ and bench/ exists; no document names a path of one machine (/tmp, /work, a home
directory...) or anything outside the repository except ``../shared/data/measured`` (the
optional measured data); commands run the interpreter of ``.venv/``."""

import ast
import re
from pathlib import Path

from rosenv import REPO

ROOTS = ("docs", "brain_motion_node", "tests", "scripts", "bench", "config", "launch", "bags",
         "msg_defs", "resource")
REPO_PATH = re.compile(r"(?<![\w./-])((?:%s)/[\w./*-]*[\w*])" % "|".join(ROOTS))
TOP_FILES = re.compile(r"(?<![\w./-])(README\.md|requirements\.txt|package\.xml|setup\.py|"
                       r"setup\.cfg|pytest\.ini)(?![\w-])")
MACHINE_PATH = re.compile(r"(?<![\w.~-])(/(?:tmp|work|home|root|opt|usr|var|mnt|srv|etc|scratch)"
                          r"/[^\s`'\")\]]*)")
PARENT_PATH = re.compile(r"(?<![\w.])(\.\./[^\s`'\")\]]*)")
INTERPRETER = re.compile(r"(?<![\w.$])([\w./~$-]*/bin/python[\w.]*)")
BARE_PYTHON = re.compile(r"(?<![\w/.$-])(python3? (?:-m|scripts/|bench/))")
ALLOWED_PARENT = "../shared/data/measured"
#: system places a document may name because it tells the user to change a setting there
ALLOWED_SYSTEM = {"/etc/sysctl.d/"}


def _texts():
    """(where, text) of every document and module docstring."""
    out = [(p.relative_to(REPO), p.read_text(encoding="utf-8"))
           for p in [REPO / "README.md", REPO / "bags" / "README.md",
                     *sorted((REPO / "docs").glob("*.md"))]]
    for d in ("brain_motion_node", "scripts", "bench"):
        for p in sorted((REPO / d).rglob("*.py")):
            doc = ast.get_docstring(ast.parse(p.read_text(encoding="utf-8")))
            if doc:
                out.append((p.relative_to(REPO), doc))
    return out


def _exists(cited: str, where: Path) -> bool:
    cited = cited.rstrip(".")
    if "*" in cited:
        return any(REPO.glob(cited))
    if (REPO / cited).exists():
        return True
    # a module path written without .py, or a package data file named from its package
    return (REPO / (cited + ".py")).exists() or (REPO / cited.replace(".", "/")).exists()


def test_every_cited_repository_path_exists():
    missing = []
    for where, text in _texts():
        for m in REPO_PATH.finditer(text):
            cited = m.group(1)
            if text[m.end():m.end() + 1] in ("<", "{"):
                continue  # a placeholder (docs/figures/model_<set>.png)
            if not _exists(cited, where):
                missing.append(f"{where}: {cited}")
    assert not missing, "cited paths that do not exist:\n" + "\n".join(missing)


def test_top_level_files_cited_exist():
    for where, text in _texts():
        for m in TOP_FILES.finditer(text):
            assert (REPO / m.group(1)).exists(), f"{where}: {m.group(1)}"


def test_no_machine_or_outside_paths():
    bad = []
    for where, text in _texts():
        for m in MACHINE_PATH.finditer(text):
            if m.group(1) not in ALLOWED_SYSTEM:
                bad.append(f"{where}: {m.group(1)}")
        for m in PARENT_PATH.finditer(text):
            p = m.group(1).rstrip(".,;:")
            if not p.startswith(ALLOWED_PARENT):
                bad.append(f"{where}: {p}")
    assert not bad, "paths outside the repository:\n" + "\n".join(bad)


def test_commands_use_the_venv_interpreter():
    bad = []
    for where, text in _texts():
        for m in INTERPRETER.finditer(text):
            if m.group(1) not in (".venv/bin/python", ".venv/bin/python3", "$VENV/bin/python",
                                  "sys.executable/bin/python"):
                bad.append(f"{where}: {m.group(1)}")
        # a bare `python` is whatever interpreter the shell finds, not the one set up here
        bad += [f"{where}: {m.group(1)}" for m in BARE_PYTHON.finditer(text)]
    assert not bad, "\n".join(bad)


def test_the_scan_finds_what_it_should():
    """The patterns catch the kinds of slip this test exists for."""
    sample = ("see docs/ros2_wheels notes; run /tmp/venvtest/bin/python x.py; data in "
              "../shared/docs/reference.md and ../shared/data/measured/dts; topic /head/imu")
    assert [m.group(1) for m in REPO_PATH.finditer(sample)] == ["docs/ros2_wheels"]
    assert not _exists("docs/ros2_wheels", Path("x"))
    assert [m.group(1) for m in MACHINE_PATH.finditer(sample)] == ["/tmp/venvtest/bin/python"]
    assert [m.group(1).rstrip(".,;:") for m in PARENT_PATH.finditer(sample)] == \
        ["../shared/docs/reference.md", "../shared/data/measured/dts"]
    assert [m.group(1) for m in INTERPRETER.finditer(sample)] == ["/tmp/venvtest/bin/python"]
    assert [m.group(1) for m in BARE_PYTHON.finditer(
        "run `python -m pkg.mod` or .venv/bin/python -m pkg.mod")] == ["python -m"]
