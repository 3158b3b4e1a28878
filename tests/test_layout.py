"""The project's layering and housekeeping rules, checked on the source tree:

- the library (`diwbench/`) imports nothing from the baselines or the studies built on it, and
  the baselines nothing from the studies (so `pip install diwbench` is the whole benchmark);
- pyproject's package list is every package folder (and the task specs ship as diwbench.tasks);
- the code and documents speak of the project alone: no numbered work periods, no private
  folders that are not in the repository;
- the command lines list their commands.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in the file, at any depth (function-level ones too), and of
    every importlib.import_module / __import__ call with a literal name."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            if name in ("import_module", "__import__"):
                found.append((node.lineno, node.args[0].value))
    return found


def _violations(folder: str, forbidden: tuple[str, ...]) -> list[str]:
    out = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        for line, module in _imports(path):
            if module.split(".")[0] in forbidden:
                out.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    return out


def test_the_library_imports_neither_baselines_nor_studies():
    assert _violations("diwbench", ("baselines", "studies")) == []


def test_the_baselines_do_not_import_the_studies():
    assert _violations("baselines", ("studies",)) == []


def test_the_import_walk_sees_function_level_and_dynamic_imports(tmp_path):
    """The rule's own check: a lazy import inside a function and an import_module call count."""
    src = tmp_path / "m.py"
    src.write_text("import importlib\n\ndef f():\n    from baselines.brax_ppo import train\n"
                   "    return importlib.import_module('studies.flow_probe')\n")
    assert [m for _, m in _imports(src)] == ["importlib", "baselines.brax_ppo", "studies.flow_probe"]


def test_every_package_folder_is_installed():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    folders = {".".join(p.parent.relative_to(ROOT).parts) for top in ("diwbench", "baselines")
               for p in (ROOT / top).rglob("__init__.py")}
    assert listed == folders | {"diwbench.tasks"}
    assert (ROOT / "tasks" / "__init__.py").is_file()  # what diwbench.tasks is built from


def test_the_task_specs_are_read_from_the_package_not_the_working_directory(tmp_path, monkeypatch):
    """A `tasks/` folder in the working directory (a user's own project) does not shadow the
    registry's specs."""
    (tmp_path / "tasks").mkdir()
    (tmp_path / "tasks" / "__init__.py").write_text("")
    (tmp_path / "tasks" / "mine.toml").write_text('[Mine-v0]\ntask = "outline"\n')
    code = "import diwbench; ids = diwbench.task_ids(); assert 'Outline-v0' in ids and 'Mine-v0' not in ids, ids"
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


WORK_PERIOD = re.compile(r"\bsessions? [0-9]+|\.devjobs|\.runs/", re.IGNORECASE)


def test_no_work_period_labels_or_private_folders():
    files = [ROOT / "README.md", ROOT / "tasks" / "README.md"]
    for top in ("docs", "diwbench", "baselines", "studies", "tasks"):
        files += [p for p in (ROOT / top).rglob("*") if p.suffix in (".md", ".py", ".toml")]
    hits = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}" for p in sorted(set(files))
            for i, line in enumerate(p.read_text().splitlines(), 1) if WORK_PERIOD.search(line)]
    assert hits == []


def _help(*args: str) -> str:
    r = subprocess.run([sys.executable, *args, "--help"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_diwbench_help_lists_every_command_and_the_baselines_train():
    from diwbench.cli import COMMANDS

    text = _help("-m", "diwbench")
    for name in [*COMMANDS, "train"]:
        assert re.search(rf"^\s+{re.escape(name)}\b", text, re.MULTILINE), f"{name} missing from diwbench --help"


@pytest.mark.parametrize("command", ["train", "eval", "export"])
def test_brax_ppo_help_lists_its_commands(command):
    assert command in _help("-m", "baselines.brax_ppo")
