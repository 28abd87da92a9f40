#!/usr/bin/env python3
"""Write ``constraints.txt``: the exact versions, as installed in this interpreter, of the
project's dependency closure (``pyproject.toml`` runtime deps + the ``test`` and ``bench``
extras + the IPOPT step's ``cyipopt-wheels``), one ``name==version`` a line.

``pip freeze`` restricted to what the project needs: walks the installed distributions'
``Requires-Dist`` from the declared requirements, evaluating environment markers and
following the extras asked for (``ray[default]``). Fails when a declared dependency is not
installed or its installed version is outside the declared range, so the lock always
satisfies ``pyproject.toml``.

Usage:  python .ci/update_lock.py [--check]
   --check: exit 1 if constraints.txt differs from what would be written (no write).
"""

from __future__ import annotations

import argparse
import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parent.parent
LOCK = ROOT / "constraints.txt"
EXTRAS = ("test", "bench")
#: installed by ci/install_ipopt.sh (the IPOPT step of `make test`), not a package dependency
EXTRA_REQUIREMENTS = ("cyipopt-wheels",)

HEADER = """\
# Exact versions of torchrl_bldg's dependency closure (runtime + test + bench extras + the
# IPOPT step's cyipopt-wheels) for Python 3.11 on Linux x86_64, as installed and tested.
# Install with:  pip install -e ".[test]" -c constraints.txt   (what `make install` does)
# Regenerate from a working environment:  python .ci/update_lock.py
# torch is the CPU build (+cpu): from a local wheel / find-links, or
# --extra-index-url https://download.pytorch.org/whl/cpu (the Makefile adds it when reachable).
"""


def closure(roots: list[Requirement]) -> dict[str, str]:
    seen: dict[str, str] = {}
    stack = [(r, set(r.extras)) for r in roots]
    done: set[tuple[str, frozenset]] = set()
    while stack:
        req, extras = stack.pop()
        key = (canonicalize_name(req.name), frozenset(extras))
        if key in done:
            continue
        done.add(key)
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            raise SystemExit(f"update_lock: {req.name} is required but not installed in {sys.executable}")
        if req.specifier and not req.specifier.contains(dist.version, prereleases=True):
            raise SystemExit(
                f"update_lock: installed {req.name} {dist.version} is outside the declared range {req.specifier}"
            )
        seen[canonicalize_name(dist.metadata["Name"])] = dist.version
        for line in dist.requires or []:
            sub = Requirement(line)
            envs = [{"extra": e} for e in extras] or [{"extra": ""}]
            if sub.marker is not None and not any(sub.marker.evaluate(env) for env in envs):
                continue
            stack.append((sub, set(sub.extras)))
    return seen


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="exit 1 if constraints.txt is out of date")
    args = ap.parse_args()
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in EXTRAS:
        reqs += [Requirement(r) for r in project["optional-dependencies"][extra]]
    reqs += [Requirement(r) for r in EXTRA_REQUIREMENTS]
    pins = closure(reqs)
    pins.pop(canonicalize_name(project["name"]), None)
    text = HEADER + "".join(f"{n}=={v}\n" for n, v in sorted(pins.items()))
    if args.check:
        current = LOCK.read_text() if LOCK.exists() else ""
        if current != text:
            old = set(re.findall(r"^\S+==\S+$", current, re.M))
            new = set(re.findall(r"^\S+==\S+$", text, re.M))
            print(f"constraints.txt is out of date: -{sorted(old - new)} +{sorted(new - old)}")
            return 1
        print(f"constraints.txt is up to date ({len(pins)} packages)")
        return 0
    LOCK.write_text(text)
    print(f"wrote {LOCK} ({len(pins)} packages)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
