"""Copy the best expert and the demonstrations of an expert run into the package artifacts.

    python recipes/ship_expert.py runs/experts/PointMazeLeft-v0
    python recipes/ship_expert.py runs/experts/CustomAnt-v0 runs/experts/CustomAnt-v0/demos20

Writes airl_torchrl/artifacts/experts/<env_id>.pt (+ .json provenance: the run's summary and
evaluation curve) and airl_torchrl/artifacts/demos/<env_id>/: the run's demos/ folder, or the
demonstration set given second (e.g. a smaller one from ``airl-torchrl demos``; it must be of
this env).
"""
import json
import shutil
import sys
from pathlib import Path

from airl_torchrl.artifacts import ROOT
from airl_torchrl.experiment import demos_summary
from airl_torchrl.logger import read_eval_csv


def main(run_dir: str, demos_dir: str | None = None) -> None:
    run = Path(run_dir)
    summary = json.loads((run / "summary.json").read_text())
    env_id, best = summary["env_id"], summary["experts"][0]
    (ROOT / "experts").mkdir(exist_ok=True)
    shutil.copy(run / f"seed_{best}" / "expert.pt", ROOT / "experts" / f"{env_id}.pt")
    info = {"env_id": env_id, "seed": best, "command": summary["command"],
            "seeds": summary["seeds"], "demos": summary.get("demos"),
            "eval_curve": read_eval_csv(run / f"seed_{best}" / "eval.csv"),
            "agent": summary["config"]["agent"], "trainer": summary["config"]["trainer"]}
    demos = Path(demos_dir) if demos_dir else run / "demos"
    if demos_dir:
        meta = json.loads((demos / "metadata.json").read_text())
        if meta.get("env_id") != env_id:
            raise SystemExit(f"{demos} holds demonstrations of {meta.get('env_id')}, not {env_id}")
        info["demos"] = {**demos_summary(demos.resolve(), meta["expert_returns"],
                                         meta["num_transitions"]),
                         "num_trajectories": meta["num_trajectories"], "command": meta["command"]}
    (ROOT / "experts" / f"{env_id}.json").write_text(json.dumps(info, indent=2))
    if demos.is_dir():
        dest = ROOT / "demos" / env_id
        if dest.exists():
            shutil.rmtree(dest)
        shutil.copytree(demos, dest)
    print(f"shipped {env_id}: seed {best}, final return {summary['seeds'][0]['return']:.2f}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
