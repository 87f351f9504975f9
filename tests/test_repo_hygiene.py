"""The tracked tree: no merge leftovers, no paths of a developer's machine; the slow tier's table current."""
import ast
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def tracked():
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    out = subprocess.run(["git", "-C", str(ROOT), "ls-files"], capture_output=True, text=True, check=True).stdout
    for name in out.splitlines():
        p = ROOT / name
        if p.is_file() and p.suffix not in (".png", ".csv", ".so", ".o"):
            try:
                yield name, p.read_text()
            except UnicodeDecodeError:
                continue


def test_no_merge_conflict_markers():
    bad = [n for n, t in tracked() if re.search(r"^(<<<<<<< |>>>>>>> )", t, re.M)]
    assert not bad, f"merge conflict markers in {bad}"


def test_no_absolute_paths_of_this_machine():
    pat = re.compile(r"/work/(main|wt-)|/root/\.pyenv|/tmp/pytest-of-")
    bad = [n for n, t in tracked() if pat.search(t) and n != "tests/test_repo_hygiene.py"]
    assert not bad, f"machine paths in {bad}"


def test_every_entry_of_the_slow_table_names_a_test():
    """tests/conftest.py SLOW: a test renamed or moved must not leave the slow tier without a word."""
    tree = ast.parse((ROOT / "tests" / "conftest.py").read_text())
    slow = next(ast.literal_eval(n.value) for n in tree.body
                if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", None) == "SLOW")
    for entry in slow:
        path, _, name = entry.partition("::")
        p = ROOT / path
        assert p.is_dir() if path.endswith("/") else p.is_file(), f"SLOW entry {entry}: no such folder or file"
        if name:
            names = {n.name for n in ast.walk(ast.parse(p.read_text())) if isinstance(n, ast.FunctionDef)}
            assert name in names, f"SLOW entry {entry}: no such test in {path}"
