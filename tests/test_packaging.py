"""`pip install .` (not editable) must carry every data file the package reads, or `faithpilot sim` fails on a
fresh machine while the editable test install hides it."""

import fnmatch
import tomllib

from conftest import REPO


def test_every_data_file_in_the_package_is_declared_as_package_data():
    patterns = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["faithpilot"]
    package = REPO / "faithpilot"
    data_files = [
        p.relative_to(package).as_posix()
        for p in package.rglob("*")
        if p.is_file() and p.suffix not in (".py", ".pyc", ".nbi", ".nbc") and "__pycache__" not in p.parts
    ]
    assert data_files, "expected the scene files at least"
    undeclared = [f for f in data_files if not any(fnmatch.fnmatch(f, pattern) for pattern in patterns)]
    assert not undeclared, f"not installed by `pip install .`: {undeclared}"
