"""Run the benchmark's trial function on listed jobs: OUT 'tracker:task:seed[:clearance_mm],...' [workers].
Resumable by key; the source tree is whatever PYTHONPATH points at."""
import json, multiprocessing as mp, pathlib, sys
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
import insertion as bench

if __name__ == "__main__":
    out = pathlib.Path(sys.argv[1])
    jobs = []
    for spec in sys.argv[2].split(","):
        parts = spec.split(":")
        jobs.append({"tracker": parts[0], "task": parts[1], "seed": int(parts[2]),
                     "clearance_m": float(parts[3]) * 1e-3 if len(parts) > 3 else 0.25e-3})
    workers = int(sys.argv[3]) if len(sys.argv) > 3 else 2
    done = {bench._key(json.loads(l)) for l in out.read_text().splitlines() if l.strip()} if out.exists() else set()
    todo = [j for j in jobs if bench._key(j) not in done]
    print(f"{len(jobs)} jobs, {len(todo)} to run", flush=True)
    with mp.get_context("spawn").Pool(workers, maxtasksperchild=1) as pool, out.open("a") as f:
        for r in pool.imap_unordered(bench._run, todo):
            f.write(json.dumps(r) + "\n"); f.flush()
            lg = [round(t, 1) for n, t in r["phases"] if n == "let_go"]
            print(r["tracker"], r["task"], r["seed"], r["clearance_m"], r["success"], r["reason"][:60], r["total_s"], r["wall_s"], "let_go", lg, flush=True)
