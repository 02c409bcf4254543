"""Installing as the README says: numba's kernel cache stays out of the installed package, and the README's two
commands, run one after the other in one clone, leave a working CLI (issue 16: the cache files a non-editable
install's `faithpilot sim` wrote into site-packages/faithpilot/ outlived its uninstall and shadowed the editable
install that followed: `No module named 'faithpilot.pipeline.settings'`)."""

import os
import re
import resource
import subprocess
import sys
import time

import pytest
from conftest import REPO

KERNEL_MODULE = '''
from faithpilot.jit import njit

@njit
def plus_one(x):
    return x + 1
'''


def _environment(**overrides) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "VIRTUAL_ENV")}
    return {**env, **overrides}


def _kernel_cache_files(tmp_path, **env) -> tuple[list, list]:
    """Compile a kernel in a fresh process (numba imported before faithpilot, as a test runner may do); the
    numba cache files beside its source and under tmp_path/cache."""
    source = tmp_path / "src"
    source.mkdir()
    (source / "tiny_kernel.py").write_text(KERNEL_MODULE)
    code = "import numba, tiny_kernel; assert tiny_kernel.plus_one(1) == 2"
    subprocess.run([sys.executable, "-c", code], cwd=source, env=_environment(**env), check=True)
    beside = sorted(p.name for p in source.rglob("*.nb?"))
    return beside, sorted(p.relative_to(tmp_path / "cache") for p in (tmp_path / "cache").rglob("*.nb?"))


@pytest.mark.parametrize("where", ["xdg", "home", "explicit"])
def test_kernels_are_cached_outside_the_package(tmp_path, where):
    env = {"xdg": {"XDG_CACHE_HOME": str(tmp_path / "cache")},
           "home": {"HOME": str(tmp_path / "cache" / "home"), "XDG_CACHE_HOME": "relative/is/ignored"},
           # The systemd unit's Environment=NUMBA_CACHE_DIR wins over the user's cache directory.
           "explicit": {"NUMBA_CACHE_DIR": str(tmp_path / "cache" / "unit"), "XDG_CACHE_HOME": str(tmp_path / "x")}}
    expected = {"xdg": ("faithpilot", "numba"), "home": ("home", ".cache", "faithpilot", "numba"),
                "explicit": ("unit",)}[where]
    beside, cached = _kernel_cache_files(tmp_path, **env[where])
    assert beside == []
    assert {p.suffix for p in cached} == {".nbi", ".nbc"}
    assert all(p.parts[:len(expected)] == expected for p in cached), cached


def _readme_commands() -> list[str]:
    """The README's first two shell blocks: install and fly the simulation; install the test extras and test."""
    blocks = re.findall(r"```sh\n(.*?)\n```", (REPO / "README.md").read_text(), re.S)
    return blocks[:2]


@pytest.mark.slow
@pytest.mark.timeout(1800)  # a hang guard: two installs and a cold-cache flight take minutes, many more under load
def test_the_readme_commands_in_sequence_leave_a_working_cli(tmp_path):
    clone = tmp_path / "checkout"  # not "faithpilot": a folder of that name in the cwd would shadow the package
    subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], check=True)
    install_and_fly, install_and_test = _readme_commands()
    install_tests, run_tests = install_and_test.rsplit(" && ", 1)
    assert "pytest" in run_tests and "pip install ." in install_and_fly  # the README still reads as expected
    env = _environment(XDG_CACHE_HOME=str(tmp_path / "cache"))
    for command in (install_and_fly, install_tests):  # the suite itself is this test's caller, not run again
        started_s, cpu = time.monotonic(), resource.getrusage(resource.RUSAGE_CHILDREN)
        result = subprocess.run(["bash", "-c", command], cwd=clone, env=env, capture_output=True, text=True)
        assert result.returncode == 0, f"{command}\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
        done = resource.getrusage(resource.RUSAGE_CHILDREN)
        print(f"{command}: {time.monotonic() - started_s:.0f} s, CPU {done.ru_utime + done.ru_stime - cpu.ru_utime - cpu.ru_stime:.0f} s")
    left = [p for p in (clone / ".venv" / "lib").glob("python*/site-packages/faithpilot")]
    assert left == [], f"the uninstalled package left {sorted(p.name for p in left[0].rglob('*'))[:5]}"
    cli = clone / ".venv" / "bin" / "faithpilot"
    usage = subprocess.run([cli, "--help"], cwd=clone, env=env, capture_output=True, text=True)
    assert usage.returncode == 0 and "check-config" in usage.stdout, usage.stderr
    check = subprocess.run([cli, "check-config", "config.toml"], cwd=clone, env=env, capture_output=True, text=True)
    assert check.returncode == 0, check.stderr
    # The editable install is the one imported: the clone's sources, not a copy in site-packages.
    where = subprocess.run([clone / ".venv" / "bin" / "python", "-c", "import faithpilot; print(faithpilot.__file__)"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, check=True)
    assert where.stdout.strip() == str(clone / "faithpilot" / "__init__.py")
