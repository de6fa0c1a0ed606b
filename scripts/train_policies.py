"""Train and evaluate the shipped policies: H in {32, 128, 512} x {fc, ring, sw, mh}, into policies/.

Each condition is one `zenfleet train --init bc` run (runs/policies/<topology>_h<H>/, resumable: a finished
condition is skipped, an interrupted one resumed): the scripted baseline cloned, then PPO. Its checkpoint,
its clone and the curves are copied to --out (policies/), and the twin plays seeds 2000-2019 (never trained
on) with the clone, the trained policy, the scripted baseline and the random policy, into evaluation.json.
Several instances may train different conditions into one --out at once (`--only`): each merges its own
conditions into evaluation.json under a lock.
Then every checkpoint plays those seeds in the distributed fleet (the paper grid, `zenfleet grid
configs/grids/paper.toml`).
Usage: python scripts/train_policies.py [--steps 200000] [--eval-every 100000] [--only mh_h128] [--skip-fleet]
       [--init bc|fresh] [--out policies] [--target-box nearest|assigned]

`--scale` instead trains MH at every H of the scale sweep (configs/grids/scale.toml, 32-4096) into
<out>/scale/, with one reduced budget for every size (SCALE: what fits H = 4096 on a 2-core machine in under an
hour, where a clone pass runs at ~440 robot steps/s and a PPO update of 10 epochs costs up to ~180 s; the clone's
early-stopping rule is the shipped one, capped at SCALE's passes), then plays the scale grid in the in-process twin
(runs/policies/grid-scale), and each size's clone and checkpoint beside the scripted baseline and the random
policy on the grid's seeds (<out>/scale/evaluation.json). The large checkpoints are not committed (134 MB at
H = 4096); the seeds make them reproducible.
"""

from __future__ import annotations

import argparse
import csv
import fcntl
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from zenfleet.experiments.spec import load_grid  # noqa: E402  # the script runs from a checkout

TOPOLOGIES = ("fc", "ring", "sw", "mh")
HIDDEN = (32, 128, 512)
FLEET_SEEDS = (2000, 2001, 2002, 2003, 2004)
# The twin evaluation: the fleet's five seeds first (the bar), then fifteen more (its SE is about half)
TWIN_SEEDS = tuple(range(2000, 2020))
# The scale sweep's budget, the same at every H: 8 demonstration episodes (not 48), at most 6 clone passes (not 200),
# 8 000 env steps of PPO (10 updates, not 250)
SCALE = {"steps": 8_000, "bc_episodes": 8, "bc_epochs": 6}


def zenfleet(*args: str, log=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "zenfleet", *args], cwd=REPO, text=True,
                          stdout=subprocess.PIPE, stderr=log or subprocess.PIPE)


def train(name: str, topology: str, hidden: int, steps: int, eval_every: int, runs: Path, out: Path,
          init: str = "fresh", sets: tuple[str, ...] = ()) -> dict:
    """One condition's `zenfleet train` (resumed if it stopped), its files copied to `out`; `sets` are dotted
    overrides of a fresh run."""
    run = runs / name
    manifest = run / "manifest.json"
    status = json.loads(manifest.read_text())["status"] if manifest.is_file() else None
    if status == "completed":
        print(f"{name}: trained already", file=sys.stderr)
    else:
        resume = (run / "train_state.pt").is_file()
        every = ["--set", f"train.eval_every_steps={eval_every}", "--set", f"train.checkpoint_every_steps={eval_every}"]
        args = (["train", "--resume", str(run), "--steps", str(steps)] if resume else
                ["train", "--topology", topology, "--hidden", str(hidden), "--steps", str(steps), "--out", str(run),
                 "--init", init, *every, *(a for o in sets for a in ("--set", o))])
        if status is not None and not (run / "train_state.pt").is_file():
            shutil.rmtree(run)  # died before its first checkpoint: start over
        run.parent.mkdir(parents=True, exist_ok=True)
        started = time.time()
        with open(runs / f"{name}.log", "a") as log:
            done = zenfleet(*args, "--quiet", "--json", log=log)
        if done.returncode != 0:
            raise SystemExit(f"{name}: zenfleet train failed (see {runs / f'{name}.log'})")
        print(f"{name}: trained in {time.time() - started:.0f} s", file=sys.stderr)
    for src, dst in (("policy.npz", f"{name}.npz"), ("train.csv", f"{name}.train.csv"),
                     ("eval.csv", f"{name}.eval.csv"), ("policy_bc.npz", f"{name}.bc.npz"),
                     ("bc.csv", f"{name}.bc.csv")):
        if (run / src).is_file():
            shutil.copyfile(run / src, out / dst)
    summary = json.loads((run / "manifest.json").read_text())["summary"]
    if (run / "bc.json").is_file():
        summary["bc"] = json.loads((run / "bc.json").read_text())
    summary["wall_s_end_to_end"] = _wall_s(run)
    return summary


def _wall_s(run: Path) -> float | None:
    """The training run's wall time from its manifest (start to finish, resumes included in between)."""
    from datetime import datetime

    m = json.loads((run / "manifest.json").read_text())
    try:
        return round((datetime.fromisoformat(m["finished_at"]) - datetime.fromisoformat(m["started_at"]))
                     .total_seconds(), 1)
    except (KeyError, TypeError, ValueError):
        return None


def update_summary(path: Path, change) -> dict:
    """evaluation.json as on disk now, with `change(summary)` applied and written back (atomically, under a lock):
    another instance's conditions, written meanwhile, are kept. `change` None: read only."""
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        summary = json.loads(path.read_text()) if path.is_file() else {"conditions": {}}
        if change is None:  # only read, under the lock: no half-written file is read
            return summary
        change(summary)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
        os.replace(tmp, path)
    return summary


def _bc_rule() -> dict:
    """The clone's fitting rule, recorded per condition: a condition fitted under another is trained again."""
    tc = _defaults().train
    return {"bc_epochs": tc.bc_epochs, "bc_patience": tc.bc_patience}


def _defaults():
    from zenfleet.config import load_config

    return load_config(None, [])


def twin_eval(name: str, topology: str, out: Path, cache: dict, target_box: str, seeds=TWIN_SEEDS) -> dict:
    """Seeds 2000-2019 (or `seeds`) in the twin, 300 s each: the clone before PPO, the trained policy, and (once
    per topology, in `cache`) the scripted baseline and the random policy on the same seeds (whose controllers do
    not read the observation, so target_box does not change them). `mean` is over the first five seeds (the
    fleet's), `mean_20` over all twenty (only where there are more than five)."""
    seeds = list(seeds)
    from zenfleet.config import load_config
    from zenfleet.policy.runtime import NumpyPolicy
    from zenfleet.training.evaluate import evaluate, summarise

    def play(kind: str, path: Path | None = None) -> dict:
        cfg = load_config(None, [f"topology.name={topology}", f"policy.kind={kind}",
                                 f'policy.target_box="{target_box}"'])
        results = evaluate(cfg, NumpyPolicy.load(path, target_box) if path else None, seeds, n_threads=2)
        means = {"mean": summarise(results[:len(FLEET_SEEDS)])}
        if len(results) > len(FLEET_SEEDS):
            means["mean_20"] = summarise(results)
        return {**means, "seeds": seeds, "transport": [r["transport"] for r in results],
                "map_accuracy": [r["map_accuracy"] for r in results], "score": [r["score"] for r in results]}

    for kind in ("baseline", "random"):
        if cache.setdefault(topology, {}).get(kind, {}).get("seeds") != seeds:
            cache[topology][kind] = play(kind)
    result = {"ppo": play("network", out / f"{name}.npz")}
    if (out / f"{name}.bc.npz").is_file():
        result["clone"] = play("network", out / f"{name}.bc.npz")
    return result


def _runs_set(target_box: str) -> str:
    """The grid override that gives every run the observation the checkpoints were trained on."""
    return f"set=['policy.target_box=\"{target_box}\"']"


def run_grid(grid_file: Path, grid_dir: Path, *extra: str) -> str:
    """`zenfleet grid` into grid_dir (resumable), logged beside it; its JSON summary, or exit on failure."""
    log = grid_dir.parent / f"{grid_dir.name}.log"
    grid_dir.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as f:
        done = zenfleet("grid", str(grid_file), "--out", str(grid_dir), *extra, "--json", log=f)
    if done.returncode != 0:
        raise SystemExit(f"{grid_file.name} failed (see {log}):\n{done.stdout[-2000:]}")
    return done.stdout


def fleet_eval(grid_dir: Path, target_box: str, mode: str = "fleet") -> dict[str, list[dict]]:
    """Every checkpoint on seeds 2000-2004: the paper grid (configs/grids/paper.toml, resumable), whose 60 runs
    are exactly these; its day effects are the emulated lab days. `mode` twin plays the same runs in-process
    (bit-identical to the fleet for a seed, tested)."""
    run_grid(REPO / "configs" / "grids" / "paper.toml", grid_dir, "--mode", mode, "--set", _runs_set(target_box))
    with open(grid_dir / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    out: dict[str, list[dict]] = {}
    for r in rows:
        out.setdefault(f"{r['topology']}_h{r['hidden']}", []).append(
            {"seed": int(r["seed"]), "block": int(r["block"]), "mode": r["mode"], "transport": int(r["transport"]),
             **{k: float(r[k]) for k in ("map_accuracy", "energy_j", "score", "wall_time_s")},
             "ledger_ok": r["ledger_ok"] == "True"})
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, help="env steps per condition (default 200000; with --scale "
                        f"{SCALE['steps']})")
    parser.add_argument("--eval-every", type=int, help="default 100000; with --scale only at the end")
    parser.add_argument("--init", choices=("bc", "fresh"), default="bc", help="what PPO starts from (default: "
                        "a clone of the scripted baseline)")
    parser.add_argument("--out", default="policies", help="where checkpoints, curves and evaluation.json go")
    parser.add_argument("--scale", action="store_true", help="the scale sweep's MH checkpoints and grid instead")
    parser.add_argument("--only", nargs="*", help="conditions, e.g. mh_h128")
    parser.add_argument("--skip-fleet", action="store_true", help="no distributed-fleet evaluation")
    parser.add_argument("--grid-mode", choices=("fleet", "twin"), default="fleet",
                        help="play the evaluation grid in the fleet (default) or in-process")
    parser.add_argument("--target-box", choices=("nearest", "assigned"),
                        help="the observation's box rule (policy.target_box; default: the configuration's)")
    parser.add_argument("--runs", default="runs/policies")
    args = parser.parse_args()
    target_box = args.target_box or _defaults().policy.target_box
    if args.scale:
        return scale(args.steps or SCALE["steps"], REPO / args.runs / "scale", REPO / args.out / "scale", args.init,
                     target_box)
    args.steps, args.eval_every = args.steps or 200_000, args.eval_every or 100_000
    out, runs = REPO / args.out, REPO / args.runs
    out.mkdir(exist_ok=True)
    runs.mkdir(parents=True, exist_ok=True)
    summary_path = out / "evaluation.json"
    budget = {"env_steps_per_condition": args.steps, "agent_steps_per_condition": args.steps * 10,
              "init": args.init, "bc_coef": _defaults().train.bc_coef, "target_box": target_box,
              "paper_env_steps": 2_000_000, "fleet_seeds": list(FLEET_SEEDS),
              "fleet_evaluation": "the paper grid: zenfleet grid configs/grids/paper.toml"}
    summary = update_summary(summary_path, lambda s: s.update(budget=budget))
    names = [f"{t}_h{h}" for h in HIDDEN for t in TOPOLOGIES]
    for name in args.only or names:
        topology, hidden = name.split("_h")
        entry = summary["conditions"].get(name, {})
        if (not (runs / name / "manifest.json").is_file() and (out / f"{name}.npz").is_file()
                and entry.get("training", {}).get("env_steps") == args.steps and "twin_eval" in entry
                and entry.get("target_box", "nearest") == target_box and entry.get("bc_rule") == _bc_rule()):
            print(f"{name}: trained and evaluated in {out} already (its run folder is gone)", file=sys.stderr)
            continue
        trained = train(name, topology, int(hidden), args.steps, args.eval_every, runs, out, args.init,
                        (f'policy.target_box="{target_box}"',))
        summary = update_summary(summary_path, None)  # what other instances wrote meanwhile
        entry = summary["conditions"].get(name, {})
        entry.update({"topology": topology, "hidden": int(hidden), "target_box": target_box, "training": trained,
                      "bc_rule": _bc_rule()})
        reference = summary.setdefault("reference", {})
        if ("twin_eval" not in entry or entry["twin_eval"].get("env_steps") != trained.get("env_steps")
                or entry["twin_eval"]["ppo"].get("seeds") != list(TWIN_SEEDS)):
            entry["twin_eval"] = {"env_steps": trained.get("env_steps"),
                                  **twin_eval(name, topology, out, reference, target_box)}

        def record(s: dict, name=name, entry=entry, topology=topology, reference=reference) -> None:
            s["conditions"][name] = entry
            s.setdefault("reference", {})[topology] = reference[topology]

        summary = update_summary(summary_path, record)
        ev = entry["twin_eval"]
        ref = summary["reference"][topology]
        print(f"{name}: boxes clone {ev.get('clone', {}).get('mean', {}).get('transport')}, ppo "
              f"{ev['ppo']['mean']['transport']}, baseline {ref['baseline']['mean']['transport']}; map ppo "
              f"{ev['ppo']['mean']['map_accuracy']:.1f}, random {ref['random']['mean']['map_accuracy']:.1f}; "
              f"20 seeds: boxes clone {ev.get('clone', {}).get('mean_20', {}).get('transport')}, ppo "
              f"{ev['ppo']['mean_20']['transport']}, baseline {ref['baseline']['mean_20']['transport']}",
              file=sys.stderr)
    if not args.skip_fleet:
        name = "grid-paper" if args.grid_mode == "fleet" else "grid-paper-twin"
        fleet = fleet_eval(runs / name, target_box, args.grid_mode)

        def record_fleet(s: dict) -> None:
            s["budget"]["evaluation_mode"] = args.grid_mode
            for name in args.only or names:
                results = fleet[name]
                s["conditions"][name].update(fleet=results, fleet_mean={
                    k: sum(r[k] for r in results) / len(results)
                    for k in ("transport", "map_accuracy", "energy_j", "score")})

        summary = update_summary(summary_path, record_fleet)
    print(json.dumps({n: summary["conditions"][n].get("fleet_mean") for n in args.only or names}, indent=2))
    return 0


def scale(steps: int, runs: Path, out: Path, init: str, target_box: str) -> int:
    """MH at every H of the scale sweep with one budget (SCALE), then the sweep itself in the twin, and each
    size's clone and checkpoint beside the scripted baseline and the random policy on the grid's seeds into
    <out>/evaluation.json (its checkpoint's runs equal the grid's: one block, the same seeds)."""
    grid_file = REPO / "configs" / "grids" / "scale.toml"
    grid = load_grid(grid_file)
    hidden = grid.hidden
    out.mkdir(parents=True, exist_ok=True)
    runs.mkdir(parents=True, exist_ok=True)
    box = f'policy.target_box="{target_box}"'
    sets = (box, f"train.bc_episodes={SCALE['bc_episodes']}", f"train.bc_epochs={SCALE['bc_epochs']}")
    summary = {"budget": {"env_steps_per_condition": steps, "init": init, "target_box": target_box,
                          "bc_episodes": SCALE["bc_episodes"], "bc_epochs": SCALE["bc_epochs"],
                          "bc_patience": _defaults().train.bc_patience, "paper_env_steps": 2_000_000,
                          "topology": "mh"},
               "conditions": {}}
    for h in hidden:  # the end-to-end wall time (demonstrations, clone, PPO, evaluations) is the manifest's
        trained = train(f"mh_h{h}", "mh", h, steps, steps, runs, out, init, sets if init == "bc" else (box,))
        summary["conditions"][f"mh_h{h}"] = {"hidden": h, "env_steps": steps, "training": trained}
        (out / "training.json").write_text(json.dumps(summary, indent=2) + "\n")
    policy = (out / "mh_h{hidden}.npz").relative_to(REPO)
    print(run_grid(grid_file, runs.parent / "grid-scale", "--set", f'policy="{policy}"', "--set",
                   _runs_set(target_box)))
    seeds = [grid.base_seed + r for r in range(grid.replicates)]
    path = out / "evaluation.json"
    ev = json.loads(path.read_text()) if path.is_file() else {}
    if ev.get("seeds") != seeds or ev.get("target_box") != target_box:
        ev = {"seeds": seeds, "target_box": target_box, "reference": {}, "conditions": {}}
    for h in hidden:
        name = f"mh_h{h}"
        env_steps = summary["conditions"][name]["training"].get("env_steps")
        if ev["conditions"].get(name, {}).get("env_steps") != env_steps:
            ev["conditions"][name] = {"hidden": h, "env_steps": env_steps,
                                      **twin_eval(name, "mh", out, ev["reference"], target_box, seeds)}
            path.write_text(json.dumps(ev, indent=2) + "\n")
        c, ref = ev["conditions"][name], ev["reference"]["mh"]
        print(f"{name}: boxes clone {c.get('clone', {}).get('mean', {}).get('transport')}, ppo "
              f"{c['ppo']['mean']['transport']}, baseline {ref['baseline']['mean']['transport']}; map ppo "
              f"{c['ppo']['mean']['map_accuracy']:.1f}, random {ref['random']['mean']['map_accuracy']:.1f}",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
