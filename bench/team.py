"""Observations to converge with 1, 2 and 4 robots sharing one graph in one scene (issue 20, "a shared graph").

Each team is real processes on loopback (``scout.team``): per robot a sim, a perception and a planner, one graph for
all. A team has converged when every robot's mission ended converged on the shared graph (the paper's rule:
coverage >= 95%, every node settled). Reported per team size and seed: observations per robot, their total and
maximum, whether the team converged, the wall time and the node / edge F1 of the final shared graph. The goal: two
robots converge in at most 60% of one robot's observations each (``ratio_2`` = max per-robot observations with 2
robots / observations with 1, over the seeds where both converged).

    python bench/team.py [--robots 1,2,4] [--seeds 0] [--scenario challenging] [--max-observations 80]
                         [--sensor-errors independent|correlated] [--belief paper|dirichlet]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scout.cli import _scenario
from scout.evaluation.metrics import score_graph
from scout.team import TeamOptions, repeated_views, run_team


def run_one(scenario: str, robots: int, seed: int, args: argparse.Namespace) -> dict[str, object]:
    path, vocabulary = _scenario(scenario)
    opts = TeamOptions(scenario_path=path, vocabulary=vocabulary, robots=robots, seed=seed,
                       max_observations=args.max_observations, sensor_errors=args.sensor_errors,
                       belief=args.belief, namespace=f"team{robots}s{seed}",
                       out_dir=Path(args.out) / f"r{robots}-s{seed}")
    res = run_team(opts)
    obs = res.observations()
    row: dict[str, object] = {"robots": robots, "seed": seed, "converged": res.converged,
                              "observations": obs, "total": sum(obs.values()), "max_per_robot": max(obs.values()),
                              "wall_s": round(res.wall_s, 1),
                              "reasons": {r: (st.reason if st is not None else "no status") for r, st in
                                          res.final.items()},
                              "final": {r: ({"coverage": round(st.coverage, 3), "max_entropy": round(st.max_entropy, 3),
                                             "n_nodes": st.n_nodes} if st is not None else None)
                                        for r, st in res.final.items()}}
    if res.graph is not None and res.truth is not None:
        score = score_graph(res.graph, res.truth)
        row.update(node_f1=round(score.nodes.f1, 4), edge_f1=round(score.edges.f1, 4), nodes=len(res.graph.nodes),
                   frames_integrated=res.graph.frames_integrated)
    row["goals_repeating_a_teammates"] = repeated_views(res.goals)
    print(f"{robots} robot(s), seed {seed}: converged {res.converged}, observations {obs} (total {row['total']}), "
          f"node F1 {row.get('node_f1')}, edge F1 {row.get('edge_f1')}, {row['wall_s']} s", flush=True)
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", default="1,2,4")
    p.add_argument("--seeds", default="0")
    p.add_argument("--scenario", default="challenging")
    p.add_argument("--max-observations", type=int, default=80)
    p.add_argument("--sensor-errors", default=None, choices=["correlated", "independent"],
                   help="simulated sensor errors (default: the perception service's, correlated)")
    p.add_argument("--belief", default=None, choices=["dirichlet", "paper"],
                   help="graph belief (default: the graph's, dirichlet)")
    p.add_argument("--out", default="out/bench-team")
    args = p.parse_args()
    sizes = [int(v) for v in args.robots.split(",") if v]
    seeds = [int(v) for v in args.seeds.split(",") if v]
    rows = [run_one(args.scenario, n, s, args) for s in seeds for n in sizes]
    summary: dict[str, object] = {"scenario": args.scenario, "sensor_errors": args.sensor_errors or "default",
                                  "belief": args.belief or "default", "cap": args.max_observations, "runs": rows}
    for n in sizes:
        if n == 1:
            continue
        # per seed: the team's largest per-robot count over one robot's count; when one robot hit the cap without
        # converging, its count is at least the cap and the ratio at most team / cap (an upper bound)
        ratios, bounds = [], []
        for s in seeds:
            one = next((r for r in rows if r["robots"] == 1 and r["seed"] == s), None)
            team = next((r for r in rows if r["robots"] == n and r["seed"] == s), None)
            if not (one and team and team["converged"]):
                continue
            (ratios if one["converged"] else bounds).append(
                team["max_per_robot"] / one["total"])  # type: ignore[operator]
        summary[f"ratio_{n}"] = round(sum(ratios) / len(ratios), 3) if ratios else None
        summary[f"ratio_{n}_at_most"] = [round(b, 3) for b in bounds]  # seeds where one robot did not converge
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
