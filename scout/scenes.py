"""``scout scenes``: write generated scenes and suites to disk, check scene files, and resolve what ``scout eval``
is asked to run (scene names, paths and suite names) to scene files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from services.sim import generate
from services.sim.scenario import ScenarioError, available, load_scenario


def write_scene(data: dict, out_dir: Path) -> Path:
    """Write one scene mapping as ``<out_dir>/<name>.yaml``; returns the path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{data['name']}.yaml"
    header = f"# {data.get('description', '')}; written by `scout scenes generate` (services/sim/generate.py)\n"
    path.write_text(header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=118))
    return path


def write_suite(suite: str, out_dir: Path, *, size: int = generate.SUITE_SIZE, size_jitter: float = 0.0) -> list[Path]:
    """Generate a named suite into ``out_dir`` (deterministic: the same files every time)."""
    return [write_scene(data, out_dir) for data in generate.suite(suite, size=size, size_jitter=size_jitter)]


def resolve_scenes(spec: str, *, scenes_dir: Path, suite_size: int = generate.SUITE_SIZE,
                   size_jitter: float = 0.0) -> list[str]:
    """Comma-separated shipped scene names, scene-file paths and suite names -> scene names or paths to run (a
    suite's objects sized by ``size_jitter``, see ``generate.generate_scene``).

    Every entry is checked (and every file loaded and validated) before anything runs, so a typo fails at once."""
    out: list[str] = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        if item in generate.SUITE_SEEDS:
            folder = scenes_dir / (f"{item}-sized" if size_jitter > 0 else item)
            out += [str(p) for p in write_suite(item, folder, size=suite_size, size_jitter=size_jitter)]
            continue
        if item not in available() and not Path(item).suffix and not Path(item).exists():
            raise ScenarioError(f"{item!r} is neither a shipped scene ({', '.join(available())}), a suite "
                                f"({', '.join(generate.SUITE_SEEDS)}) nor a scene file")
        out.append(item)
    for item in out:
        load_scenario(item)  # raises ScenarioError naming the file, thing and rule
    return out


def main(argv: list[str]) -> int:
    """``scout scenes generate|validate ...``."""
    p = argparse.ArgumentParser(prog="scout scenes", description="generate and check scene files")
    sub = p.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="write a suite (--suite) or one scene (--family, --seed)")
    g.add_argument("--suite", choices=sorted(generate.SUITE_SEEDS), help="train, val or test")
    g.add_argument("--size", type=int, default=generate.SUITE_SIZE, help="scenes in the suite")
    g.add_argument("--family", choices=generate.FAMILIES + generate.LARGE_FAMILIES)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--size-jitter", type=float, default=0.0, metavar="J",
                   help="scale every object by its own factor in [1-J, 1+J] (0: one size per kind, as the suites)")
    g.add_argument("--out", required=True, help="folder for the YAML files")
    v = sub.add_parser("validate", help="load and check scene files (exit 2 on the first bad one)")
    v.add_argument("paths", nargs="+")
    args = p.parse_args(argv)
    try:
        if args.cmd == "generate":
            if bool(args.suite) == bool(args.family):
                p.error("give either --suite or --family (with --seed)")
            paths = (write_suite(args.suite, Path(args.out), size=args.size, size_jitter=args.size_jitter)
                     if args.suite else
                     [write_scene(generate.generate_scene(family=args.family, seed=args.seed,
                                                          size_jitter=args.size_jitter), Path(args.out))])
            for path in paths:
                print(path)
        else:
            for path in args.paths:
                sc = load_scenario(path)
                print(f"{path}: ok ({sc.name}: {len(sc.furniture)} furniture, {len(sc.objects)} objects)")
    except (ScenarioError, ValueError) as exc:
        print(f"scout scenes: {exc}", file=sys.stderr)
        return 2
    return 0
