"""Installation: dependency ranges + the exact lock, and the Makefile's virtualenv / IPOPT steps.

The Makefile tests run the real targets in a scratch folder holding a copy of the Makefile:
`make venv` with Debian's own externally-managed python3 (PEP 668) where this machine has one,
and the IPOPT prerequisite check as an unprivileged user (``nobody``) without sudo. Two
situations are simulated and say so: a python without ``ensurepip`` (Debian without
python3-venv), by shadowing the module; a machine without libamplsolver-dev, by pointing
``ASL_HEADER`` (the file that package installs) at a path that does not exist.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent
LOCK = ROOT / "constraints.txt"


def _lock() -> dict[str, str]:
    pins: dict[str, str] = {}
    for line in LOCK.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        name, sep, ver = line.partition("==")
        assert sep and ver, f"constraints.txt: {line!r} is not an exact name==version pin"
        key = canonicalize_name(name)
        assert key not in pins, f"constraints.txt pins {name} twice"
        pins[key] = ver
    return pins


def _declared() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in ("test", "bench"):
        reqs += [Requirement(r) for r in project["optional-dependencies"][extra]]
    return reqs


# ---------------------------------------------------------------- ranges + lock
def test_pyproject_declares_ranges_and_the_lock_satisfies_them():
    lock = _lock()
    reqs = _declared()
    names = {canonicalize_name(r.name) for r in reqs}
    assert {"hydra-core", "omegaconf", "filelock", "stable-baselines3", "pytest"} <= names
    for r in reqs:
        ops = {s.operator for s in r.specifier}
        assert "==" not in ops, f"pyproject.toml pins {r} exactly; declare a compatible range (the lock pins)"
        assert ">=" in ops and "<" in ops, f"{r}: needs a lower (tested) and an upper bound"
        key = canonicalize_name(r.name)
        assert key in lock, f"{r.name} is declared but not pinned in constraints.txt"
        assert r.specifier.contains(lock[key], prereleases=True), f"lock {r.name}=={lock[key]} is outside {r.specifier}"
    # torch: the CPU build of 2.13.0 (an unpinned torch resolves to a multi-GB CUDA build)
    assert lock["torch"] == "2.13.0+cpu"
    assert not [n for n in lock if n.startswith("nvidia-") or n == "triton"]
    assert Version(lock["hydra-core"]) == Version("1.3.8") and Version(lock["stable-baselines3"]) == Version("2.9.2")


def test_lock_is_the_installed_dependency_closure():
    """Every package the declared dependencies pull in (as installed) is pinned at the version
    installed: CI and `make install` install with `-c constraints.txt`, so a drift means the
    lock is stale (regenerate: python .ci/update_lock.py). Extras that are not installed here
    (`make install` installs `.[test,bench]`; the IPOPT step's cyipopt-wheels are
    optional) are left out of the comparison."""
    from importlib import metadata

    sys.path.insert(0, str(ROOT / ".ci"))
    try:
        import update_lock
    finally:
        sys.path.pop(0)

    def installed(r: Requirement) -> bool:
        try:
            metadata.distribution(r.name)
            return True
        except metadata.PackageNotFoundError:
            return False

    everything = _declared() + [Requirement(r) for r in update_lock.EXTRA_REQUIREMENTS]
    present = [r for r in everything if installed(r)]
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    required = [Requirement(r) for r in project["dependencies"] + project["optional-dependencies"]["test"]]
    assert all(installed(r) for r in required), "runtime or test dependencies are not installed"
    closure = update_lock.closure(present)
    closure.pop("torchrl-bldg", None)
    lock = _lock()
    assert sorted(set(closure) - set(lock)) == [], "installed dependencies missing from constraints.txt"
    assert {n: v for n, v in closure.items() if lock[n] != v} == {}, "installed versions differ from constraints.txt"
    if len(present) == len(everything):
        assert sorted(set(lock) - set(closure)) == [], "constraints.txt pins packages nothing needs"


# ---------------------------------------------------------------- Makefile
def _scratch() -> Path:
    """A folder any user can read (pytest's tmp_path is private to root), with the Makefile."""
    d = Path(tempfile.mkdtemp(prefix="tb_install_"))
    try:
        d.chmod(0o755)
        for f in ("Makefile", "constraints.txt", "pyproject.toml"):
            shutil.copy(ROOT / f, d / f)
    except BaseException:
        shutil.rmtree(d)
        raise
    return d


def _make(d: Path, *args: str, env: dict | None = None, user: str | None = None) -> subprocess.CompletedProcess:
    e = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PY", "PYTHON", "MAKEFLAGS", "MAKELEVEL")}
    e.update(env or {})
    cmd = ["make", "--no-print-directory", "-C", str(d), *args]
    if user:
        cmd = ["runuser", "-u", user, "--", *cmd]
    return subprocess.run(cmd, capture_output=True, text=True, env=e, timeout=300)


def _externally_managed_python311() -> str | None:
    py = "/usr/bin/python3"
    if not Path(py).exists():
        return None
    out = subprocess.run(
        [
            py,
            "-c",
            "import sys, sysconfig, os; print(sys.version_info[:2] == (3, 11) and "
            "os.path.exists(os.path.join(sysconfig.get_path('stdlib'), 'EXTERNALLY-MANAGED')))",
        ],
        capture_output=True,
        text=True,
    )
    return py if out.stdout.strip() == "True" else None


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_creates_and_uses_a_venv_on_an_externally_managed_python():
    py = _externally_managed_python311()
    if py is None:
        pytest.skip("no externally-managed (PEP 668) Python 3.11 at /usr/bin/python3 on this machine")
    # the premise: the system python refuses a bare pip install
    bare = subprocess.run([py, "-m", "pip", "install", "--dry-run", "pytest"], capture_output=True, text=True)
    assert bare.returncode != 0 and "externally-managed-environment" in bare.stderr + bare.stdout
    d = _scratch()
    try:
        r = _make(d, "venv", f"PYTHON={py}")
        assert r.returncode == 0, r.stderr
        assert f"creating the project virtualenv .venv with {py}" in r.stdout
        venv_py = d / ".venv" / "bin" / "python"
        assert re.search(
            rf"using Python {re.escape(str(venv_py))} \(3\.11\.\d+\) — the project virtualenv \.venv", r.stdout
        ), r.stdout
        assert (d / ".venv" / ".gitignore").read_text().strip() == "*"
        pip = subprocess.run([str(venv_py), "-m", "pip", "--version"], capture_output=True, text=True)
        assert pip.returncode == 0 and str(d / ".venv") in pip.stdout
        # a second run reuses it; `install` installs into it, with the lock
        r = _make(d, "venv", f"PYTHON={py}")
        assert r.returncode == 0 and "creating" not in r.stdout
        r = _make(d, "-n", "install", f"PYTHON={py}")
        assert '.venv/bin/python -m pip install -q -e ".[test,bench]" -c constraints.txt' in r.stdout
        # an active virtualenv is used as it is, no .venv made
        other = _scratch()
        try:
            r = _make(other, "venv", env={"VIRTUAL_ENV": str(d / ".venv")})
            assert r.returncode == 0, r.stderr
            assert f"using Python {venv_py} " in r.stdout and f"the active virtualenv {d / '.venv'}" in r.stdout
            assert not (other / ".venv").exists()
        finally:
            shutil.rmtree(other)
    finally:
        shutil.rmtree(d)


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_says_how_to_get_venv_and_which_python_it_needs(tmp_path):
    d = _scratch()
    try:
        # simulated Debian python without python3-venv: `import ensurepip` fails
        shadow = tmp_path / "shadow"
        (shadow / "ensurepip").mkdir(parents=True)
        (shadow / "ensurepip" / "__init__.py").write_text(
            "raise ImportError('ensurepip is not installed (python3-venv)')\n"
        )
        fake = tmp_path / "python3"
        fake.write_text(f'#!/bin/sh\nPYTHONPATH={shadow} exec {sys.executable} "$@"\n')
        fake.chmod(0o755)
        r = _make(d, "venv", f"PYTHON={fake}")
        assert r.returncode != 0 and not (d / ".venv").exists()
        assert "sudo apt-get install python3-venv" in r.stderr, r.stderr
        # another Python minor version: say so before pip would fail on requires-python
        others = [p for v in ("3.12", "3.13", "3.10") if (p := shutil.which(f"python{v}")) is not None]
        others += (
            [str(p) for p in Path("/root/.pyenv/versions").glob("3.1[023]*/bin/python3")]
            if os.access("/root", os.R_OK)
            else []
        )
        if others:
            r = _make(d, "venv", f"PYTHON={others[0]}")
            assert (
                r.returncode != 0
                and "torchrl_bldg needs Python 3.11" in r.stderr
                and "make PYTHON=python3.11" in r.stderr
            )
        r = _make(d, "venv", "PYTHON=no-such-python3")
        assert r.returncode != 0 and "no-such-python3 not found" in r.stderr
    finally:
        shutil.rmtree(d)


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_ipopt_step_without_root_names_the_system_package():
    if os.geteuid() == 0:
        if shutil.which("runuser") is None:
            pytest.skip("needs runuser to drop root")
        user = "nobody"
    else:
        user = None
    if shutil.which("sudo"):
        pytest.skip("sudo is installed: the IPOPT step would use it")
    d = _scratch()
    try:
        missing = "ASL_HEADER=/nonexistent/asl.h"  # simulated: libamplsolver-dev not installed
        r = _make(d, "ipopt-prereq", missing, user=user)
        assert r.returncode != 0
        assert "ERROR: cannot install IPOPT: missing system package(s): libamplsolver-dev" in r.stderr, r.stderr
        assert "neither root nor has sudo" in r.stderr
        assert "apt-get install --no-install-recommends libamplsolver-dev" in r.stderr
        # `make reproduce`'s step: the same message as a warning, then ripopt; exit 0
        r = _make(d, "ipopt-or-ripopt", missing, "PY=/bin/false", user=user)
        assert r.returncode == 0, r.stderr
        assert "WARNING: cannot install IPOPT" in r.stderr and "MPC uses the ripopt solver" in r.stderr
        if user is not None:  # as root the step can install the package itself: no stop
            assert _make(d, "ipopt-prereq", missing).returncode == 0
    finally:
        shutil.rmtree(d)


def test_make_test_and_reproduce_install_ipopt_from_the_lock():
    text = (ROOT / "Makefile").read_text()
    dry = subprocess.run(["make", "-n", "-C", str(ROOT), "test", "PY=python3"], capture_output=True, text=True)
    assert "PIP_CONSTRAINT=" in dry.stdout and "bash ci/install_ipopt.sh" in dry.stdout
    assert "TORCHRL_BLDG_REQUIRE_IPOPT=1 python3 -m pytest" in dry.stdout
    assert re.search(r"^reproduce: check-vars install ipopt-or-ripopt$", text, re.M)
    assert re.search(
        r"^python3 -m torchrl_bldg\.generation\.generate --shipped --ensemble 16 --higher-orders\s*$",
        subprocess.run(["make", "-n", "-C", str(ROOT), "data", "PY=python3"], capture_output=True, text=True).stdout,
        re.M,
    )
    for target in ("install", "install-ipopt", "test", "data", "reproduce"):
        assert re.search(rf"^{target}:", text, re.M), target
