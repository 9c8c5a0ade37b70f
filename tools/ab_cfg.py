"""Trials with config overrides: OUT 'field=value;...' tracker task:seed,... [workers]  (task:a-b for a seed range).
Rows like the benchmark's (plus 'override'); resumable by (tracker, task, seed). Source tree: PYTHONPATH."""
import ast, dataclasses, json, multiprocessing as mp, pathlib, sys

def run(job):
    import tightfit  # noqa: F401
    from tightfit.experiments.trial import run_trial
    from tightfit.tasks.insertion import default_config
    cfg = dataclasses.replace(default_config(job["task"]), **job["override"])
    try:
        r = run_trial(job["task"], job["seed"], tracker=job["tracker"], config=cfg).to_dict()
    except Exception as err:
        r = {"success": False, "reason": f"crash: {type(err).__name__}: {err}", "planning_s": 0, "total_s": 0, "wall_s": 0, "hand_actions": 0}
    row = {**job, "clearance_m": 0.25e-3, **{k: r[k] for k in ("success", "reason", "planning_s", "total_s", "wall_s", "hand_actions")}}
    row["phases"] = [[n, round(float(t), 2)] for n, t in r.get("phases", [])]
    return row

def parse(s):
    out = {}
    for kv in filter(None, s.split(";")):
        k, v = kv.split("=", 1)
        out[k.strip()] = ast.literal_eval(v.strip())
    return out

if __name__ == "__main__":
    out, override, tracker = pathlib.Path(sys.argv[1]), parse(sys.argv[2]), sys.argv[3]
    jobs = []
    for ts in sys.argv[4].split(","):
        task, seeds = ts.split(":")
        a, _, b = seeds.partition("-")
        for s in range(int(a), int(b or a) + 1):
            jobs.append({"tracker": tracker, "task": task, "seed": s, "override": override})
    done = {(j["tracker"], j["task"], j["seed"]) for j in map(json.loads, filter(str.strip, out.read_text().splitlines()))} if out.exists() else set()
    todo = [j for j in jobs if (j["tracker"], j["task"], j["seed"]) not in done]
    print(f"{len(jobs)} jobs, {len(todo)} to run", flush=True)
    with mp.get_context("spawn").Pool(int(sys.argv[5]) if len(sys.argv) > 5 else 2, maxtasksperchild=1) as pool, out.open("a") as f:
        for r in pool.imap_unordered(run, todo):
            f.write(json.dumps(r) + "\n"); f.flush()
            print(r["tracker"], r["task"], r["seed"], r["success"], r["reason"][:70], r["total_s"], r["wall_s"], flush=True)
