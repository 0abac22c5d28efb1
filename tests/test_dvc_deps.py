"""dvc.yaml declares the code each stage runs: `dvc repro` reruns a stage only when a declared dep changes.

Every stage tracks every module its command imports, directly or not, in function bodies too (a file, or a folder
holding it). Otherwise an edit there leaves stale products that `dvc status` calls up to date.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

from src.config import ROOT


def module_file(name: str) -> Path | None:
    path = ROOT.joinpath(*name.split("."))
    for candidate in (path / "__init__.py", path.with_suffix(".py")):
        if candidate.is_file():
            return candidate
    return None


def imported_names(path: Path, name: str) -> set[str]:
    """Every `src.*` name the module imports anywhere (function bodies too), relative imports resolved."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            names |= {base} | {f"{base}.{alias.name}" for alias in node.names}  # `from pkg import module` too
    return {n for n in names if n.split(".")[0] == "src"}


def import_closure(module: str) -> set[str]:
    """The files (relative to the repository) that importing `module` loads, parent packages included."""
    files: dict[str, Path] = {}
    todo = [module]
    while todo:
        parts = todo.pop().split(".")
        for i in range(1, len(parts) + 1):
            name = ".".join(parts[:i])
            path = module_file(name)
            if path is not None and name not in files:
                files[name] = path
                todo.extend(imported_names(path, name))
    return {path.relative_to(ROOT).as_posix() for path in files.values()}


def stage_code() -> dict[str, tuple[str, list[str]]]:
    """stage name → (the module its command runs, its declared deps under src/), foreach stages expanded."""
    from dvc.repo import Repo

    stages = {}
    with Repo(str(ROOT)) as repo:
        for stage in repo.index.stages:
            cmd = stage.cmd if isinstance(stage.cmd, str) else " ".join(stage.cmd)
            match = re.search(r"python -m (src[\w.]*)", cmd)
            if match:
                deps = [Path(d.def_path).as_posix() for d in stage.deps]
                stages[stage.addressing] = match.group(1), [d for d in deps if d.startswith("src/")]
    return stages


def test_import_closure_follows_relative_and_function_level_imports():
    files = import_closure("src.stages.evaluate")
    assert {"src/stages/evaluate.py", "src/experiments/runner.py", "src/control/controller.py"} <= files
    assert "src/experiments/summary.py" not in files  # only the report reads the summary code


def untracked_imports(deps: list[str], files: set[str]) -> list[str]:
    """The files of `files` with code in them that no dep (a file, or a folder above it) covers."""
    def empty(file: str) -> bool:  # a docstring only
        body = ast.parse((ROOT / file).read_text()).body
        return all(isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant) for n in body)

    return [f for f in sorted(files) if not empty(f) and not any(f == d or f.startswith(f"{d}/") for d in deps)]


def test_an_untracked_import_is_found_even_in_an_untracked_package():
    files = import_closure("src.stages.augment")
    assert "src/perception/extractor.py" in files  # augment measures chain patches with the extractor
    assert "src/perception/extractor.py" in untracked_imports(["src/stages", "src/learning"], files)
    assert "src/perception/extractor.py" not in untracked_imports(["src/perception"], files)


def test_every_stage_tracks_every_module_it_imports():
    stages = stage_code()
    assert {"capture", "train@controller_ours", "evaluate@structural", "report"} <= set(stages)
    problems = [f"{name}: imports {file}, not among its deps" for name, (module, deps) in sorted(stages.items())
                for file in untracked_imports(deps, import_closure(module))]
    assert not problems, "dvc.yaml:\n" + "\n".join(problems)
