#!/usr/bin/env python3
"""Soak run (issue 11, item 2): a learner with N local actors at full load for MINUTES minutes, the
resident memory of every process sampled every --every seconds, then the table and the plot.
Called by scripts/soak, which builds the release binaries and the pre-trained models.

Checked: RSS growth of every process from the 5th minute (median of its samples in minute 5) to
the last (median in the last minute) under --max-growth (5 %); no process died or was replaced;
the learner's experience queue never held more than its capacity (learner.queue) and the replay
never more than learner.replay_capacity; training went on every minute.
Writes OUT/soak.md, OUT/rss.csv (t, process, pid, RSS), OUT/learner.csv, and OUT/rss.png (through
`mbexperiment soak-plot`); exits 1 if a check failed. Reads only what the processes write for
tools (scripts/mbproc.py), never a log line.
"""
import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mbproc  # noqa: E402

DQN = {"model": "dqn"}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--pretrained", required=True)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--actors", type=int, default=4)
    ap.add_argument("--every", type=float, default=10.0, help="seconds between samples")
    ap.add_argument("--baseline-minute", type=int, default=5)
    ap.add_argument("--max-growth", type=float, default=0.05)
    ap.add_argument("--port", type=int, default=17547)
    ap.add_argument("learner_args", nargs="*")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    run_dir = out / "run"
    args = ["--actors", str(a.actors), "--listen", f"tcp/127.0.0.1:{a.port}", "--pretrained", a.pretrained,
            "--fresh", "--set", 'run_id="soak"', "--set", "learner.max_seconds=0",
            "--set", "learner.max_env_steps=0", *a.learner_args]
    learner = mbproc.Learner(Path(a.bin) / "learner", run_dir, args, out / "learner.log")
    print(f"[soak] {a.minutes:g} min, {a.actors} actors, RSS every {a.every:g} s; run {run_dir}", flush=True)
    try:
        learner.start()
        soak(a, learner, run_dir, out)
    finally:
        learner.close()


def soak(a, learner, run_dir, out):
    rss_rows, learner_rows, problems = [], [], []
    first_pids = {}
    # the clock starts once every actor runs
    started = time.monotonic()
    while not all((p := mbproc.actor_pid_file(run_dir, i)) and mbproc.alive(p) for i in range(a.actors)):
        if time.monotonic() - started > 120:
            raise RuntimeError(f"not all {a.actors} actors started within 120 s; see {out / 'learner.log'}")
        time.sleep(0.2)
    t0 = time.monotonic()
    duration = a.minutes * 60
    next_print = 60
    while True:
        t = time.monotonic() - t0
        if t > duration:
            break
        procs = {"learner": learner.proc.pid}
        for i in range(a.actors):
            procs[f"actor-{i}"] = mbproc.actor_pid_file(run_dir, i)
        for name, pid in procs.items():
            rss = mbproc.rss_kib(pid) if pid else None
            if rss is None:
                problems.append(f"t={t:.0f}s: {name} (pid {pid}) is not running")
                continue
            if first_pids.setdefault(name, pid) != pid:
                problems.append(f"t={t:.0f}s: {name} was replaced (pid {first_pids[name]} → {pid})")
                first_pids[name] = pid
            rss_rows.append({"t_s": round(t, 1), "process": name, "pid": pid, "rss_mib": round(rss / 1024, 2)})
        m = mbproc.scrape(learner.addr)
        learner_rows.append({
            "t_s": round(t, 1),
            "env_steps": mbproc.value(m, "mindbridge_env_steps_total"),
            "dqn_updates": mbproc.value(m, "mindbridge_updates_total", **DQN),
            "replay_size": mbproc.value(m, "mindbridge_replay_size"),
            "queue_depth_max": queue_max(m),
            "lost": mbproc.value(m, "mindbridge_batches_lost_total"),
            "alive": mbproc.value(m, "mindbridge_actors_alive"),
            "eval_cache_rows": mbproc.value(m, "mindbridge_eval_cache_rows", kind="rows"),
            "learner_episodes": mbproc.value(m, "mindbridge_episodes_total"),
        })
        if t >= next_print:
            cur = {r["process"]: r["rss_mib"] for r in rss_rows if r["t_s"] == round(t, 1)}
            print(f"[soak] {t / 60:4.1f} min  " + "  ".join(f"{k} {v:.0f} MiB" for k, v in cur.items())
                  + f"  env steps {learner_rows[-1]['env_steps']}", flush=True)
            next_print += 60
        time.sleep(max(0.0, a.every - (time.monotonic() - t0 - t)))
    status = learner.stop()
    if status != 0:
        problems.append(f"the learner's clean stop exited with {status}")
    if mbproc.actor_pids(run_dir):
        problems.append(f"actors left after the stop: {mbproc.actor_pids(run_dir)}")
    learner_cfg = mbproc.config(run_dir)["learner"]
    capacity, replay_capacity = learner_cfg["queue"], learner_cfg["replay_capacity"]
    mbproc.write_csv(out / "rss.csv", rss_rows)
    mbproc.write_csv(out / "learner.csv", learner_rows)

    minutes = int(a.minutes)
    names = list(dict.fromkeys(r["process"] for r in rss_rows))
    table = {}
    for name in names:
        for m in range(minutes):
            vals = [r["rss_mib"] for r in rss_rows if r["process"] == name and m * 60 <= r["t_s"] < (m + 1) * 60]
            table[(name, m + 1)] = statistics.median(vals) if vals else None
    growth = {}
    for name in names:
        base, last = table.get((name, a.baseline_minute)), table.get((name, minutes))
        if base and last:
            growth[name] = last / base - 1
            if growth[name] >= a.max_growth:
                problems.append(f"{name}: RSS grew {100 * growth[name]:.1f} % from minute {a.baseline_minute} "
                                f"({base:.0f} MiB) to minute {minutes} ({last:.0f} MiB)")
        else:
            problems.append(f"{name}: no samples in minute {a.baseline_minute} or {minutes}")
    qmax = max((r["queue_depth_max"] or 0 for r in learner_rows), default=0)
    rmax = max((r["replay_size"] or 0 for r in learner_rows), default=0)
    if qmax > capacity:
        problems.append(f"the experience queue held {qmax:.0f} messages, more than its capacity {capacity}")
    if rmax > replay_capacity:
        problems.append(f"the replay held {rmax:.0f} tuples, more than its capacity {replay_capacity}")
    per_min = []
    for m in range(minutes):
        rows = [r for r in learner_rows if m * 60 <= r["t_s"] < (m + 1) * 60 and r["env_steps"] is not None]
        if len(rows) >= 2:
            ds, du = rows[-1]["env_steps"] - rows[0]["env_steps"], rows[-1]["dqn_updates"] - rows[0]["dqn_updates"]
            per_min.append((m + 1, ds, du))
            if ds <= 0 or du <= 0:
                problems.append(f"minute {m + 1}: env steps +{ds:.0f}, DQN updates +{du:.0f}")

    plot = subprocess.run([str(Path(a.bin) / "mbexperiment"), "soak-plot", "--samples", str(out / "rss.csv"),
                           "--out", str(out / "rss.png"), "--title",
                           f"RSS of the learner and {a.actors} actors over a {a.minutes:g}-minute soak"],
                          capture_output=True, text=True)
    if plot.returncode != 0:
        problems.append(f"mbexperiment soak-plot failed: {plot.stderr.strip()}")

    lines = [f"# Soak: {a.minutes:g} minutes, {a.actors} actors, full load", "",
             f"RSS (VmRSS) median per minute, MiB; growth = minute {minutes} / minute {a.baseline_minute} − 1.", "",
             "| minute | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for m in range(1, minutes + 1):
        cells = [f"{table[(n, m)]:.0f}" if table.get((n, m)) else "–" for n in names]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines.append("| growth | " + " | ".join(f"{100 * growth[n]:+.1f} %" if n in growth else "–" for n in names) + " |")
    last = learner_rows[-1] if learner_rows else {}
    lines += ["", f"Experience queue: at most {qmax:.0f} messages waiting at a drain (capacity {capacity}); "
              f"replay at most {rmax:.0f} tuples (capacity {replay_capacity}).",
              f"Training: {last.get('env_steps')} env steps, {last.get('dqn_updates')} DQN updates, "
              f"{last.get('lost')} batches lost; per minute env steps "
              f"{min((d for _, d, _ in per_min), default=0):.0f}–{max((d for _, d, _ in per_min), default=0):.0f}, "
              f"DQN updates {min((u for _, _, u in per_min), default=0):.0f}–{max((u for _, _, u in per_min), default=0):.0f}.",
              "", "What fills while the learner runs (its bounded parts): "
              + "; ".join(f"minute {mm}: replay {at(learner_rows, mm, 'replay_size')}, evaluation cache "
                          f"{at(learner_rows, mm, 'eval_cache_rows')} rows, {at(learner_rows, mm, 'learner_episodes')} episodes"
                          for mm in sorted({1, a.baseline_minute, minutes})) + ".",
              "", "Plot: rss.png.", ""]
    lines.append("Problems: none." if not problems else "Problems:\n" + "\n".join(f"- {p}" for p in problems))
    md = "\n".join(lines) + "\n"
    (out / "soak.md").write_text(md)
    print(md)
    sys.exit(1 if problems else 0)


def at(rows, minute, key):
    """The last value of `key` sampled in `minute` (1-based), as an integer text."""
    vals = [r[key] for r in rows if (minute - 1) * 60 <= r["t_s"] < minute * 60 and r.get(key) is not None]
    return f"{vals[-1]:.0f}" if vals else "–"


def queue_max(m):
    """The smallest bucket bound that holds every observed queue depth (the histogram's max, rounded up)."""
    if m is None:
        return None
    count = mbproc.value(m, "mindbridge_experience_queue_depth_count")
    if not count:
        return 0
    bounds = [float(labels["le"]) for labels, v in mbproc.samples(m, "mindbridge_experience_queue_depth_bucket")
              if v >= count and labels["le"] != "+Inf"]
    return min(bounds, default=None)


if __name__ == "__main__":
    main()
