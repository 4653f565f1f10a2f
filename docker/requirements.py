"""The pip requirement files of one image, from pyproject.toml alone (no code: the layer that installs them stays
cached until pyproject.toml changes).

    python docker/requirements.py pyproject.toml EXTRAS OUT_DIR [--exclude NAMES] [--no-deps NAMES]

EXTRAS is a comma-separated list of dependency groups (``scout[...]`` references inside a group are expanded).
Writes OUT_DIR/requirements.txt (installed with their dependencies) and OUT_DIR/nodeps.txt (installed with
``--no-deps``: open3d-cpu's declared dependencies are its Jupyter/web visualiser, dash, flask, ipywidgets, nbformat,
none of which the ray casting and TSDF code uses). ``--exclude`` drops packages an image does not need (the mission
image leaves out rerun-sdk, imported only by ``scout run --rerun``). Environment markers are kept for pip.
"""

from __future__ import annotations

import argparse
import re
import sys
import tomllib
from pathlib import Path


def _name(requirement: str) -> str:
    match = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", requirement)
    if not match:
        raise SystemExit(f"requirements.py: cannot parse {requirement!r}")
    return re.sub(r"[-_.]+", "-", match.group(1)).lower()


def _names(text: str) -> set[str]:
    return {_name(n) for n in text.split(",") if n.strip()}


def expand(project: dict, extras: list[str]) -> list[str]:
    """The base dependencies plus every requirement of the named groups, self-references expanded, in order."""
    groups = project.get("optional-dependencies", {})
    self_name = _name(project["name"])
    out: list[str] = list(project.get("dependencies", []))
    seen: set[str] = set()
    todo = list(extras)
    while todo:
        group = todo.pop(0)
        if group in seen:
            continue
        if group not in groups:
            raise SystemExit(f"requirements.py: no dependency group {group!r} in pyproject.toml "
                             f"(have {sorted(groups)})")
        seen.add(group)
        for req in groups[group]:
            if _name(req) == self_name:
                inner = re.search(r"\[([^\]]*)\]", req)
                todo.extend(e.strip() for e in (inner.group(1) if inner else "").split(",") if e.strip())
            elif req not in out:
                out.append(req)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("pyproject")
    p.add_argument("extras")
    p.add_argument("out_dir")
    p.add_argument("--exclude", default="")
    p.add_argument("--no-deps", default="open3d-cpu,open3d")
    args = p.parse_args(argv)
    project = tomllib.loads(Path(args.pyproject).read_text())["project"]
    reqs = expand(project, [e.strip() for e in args.extras.split(",") if e.strip()])
    exclude, nodeps = _names(args.exclude), _names(args.no_deps)
    kept = [r for r in reqs if _name(r) not in exclude]
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "requirements.txt").write_text("".join(f"{r}\n" for r in kept if _name(r) not in nodeps))
    (out / "nodeps.txt").write_text("".join(f"{r}\n" for r in kept if _name(r) in nodeps))
    for r in kept:
        print(("--no-deps " if _name(r) in nodeps else "") + r, file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
