#!/usr/bin/env python3
"""Chaos run (issue 11, item 1): a learner with N local actors, started the way README tells a user,
and FAULTS `kill -9`s at random times of random actors and of the learner during MINUTES minutes.
The learner's supervisor restarts killed actors; a killed learner is restarted by this script with
the same command (the README's resume). Called by scripts/chaos, which builds the release binaries.

Sampled every second: the learner's counters and every actor's weights version and pid. Checked:
  * recovery from every fault within --recovery-timeout s (an actor: its replacement sends
    experience on weights; the learner: the same command serves again, with exactly N actors alive,
    and trains past its checkpoint);
  * never more than N actor processes of the run, exactly N after each recovery, none after the stop;
  * env steps and DQN updates rose in every minute (summed over learner incarnations);
  * no actor's weights version ever went down;
  * every kept checkpoint loads (`learner --check-checkpoints`), and every restarted learner resumed
    (its `resumed` line in RUN/status.jsonl);
  * nothing is lost (issue 22: acknowledged delivery and the replay log): batches sent by the
    actors (their sequence ledgers) = batches received by the learner (the final checkpoint), with
    none lost, dropped by a full outbox, or missing from a sequence; and the books balance exactly
    (sent = received + lost + dropped + missing) whatever happened;
  * every restarted learner resumed on the replay it had (its replay right after the resume is at
    least what it held at the last sample before the kill) and made its first DQN update within
    --first-update-goal seconds of its start.
Writes OUT/chaos.md (the tables), OUT/faults.csv, OUT/samples.csv; exits 1 if a check failed.
Reads only what the processes write for tools (scripts/mbproc.py), never a log line.
"""
import argparse
import json
import random
import statistics
import signal
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mbproc  # noqa: E402

DQN = {"model": "dqn"}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", required=True, help="folder of the release learner and actor")
    ap.add_argument("--out", required=True, help="output folder (the run directory is OUT/run)")
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--faults", type=int, default=20)
    ap.add_argument("--learner-share", type=float, default=0.25, help="share of the faults that hit the learner")
    ap.add_argument("--actors", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--port", type=int, default=17447)
    ap.add_argument("--pretrained", help="a `models pretrain` output (frozen protocol); without it --joint")
    ap.add_argument("--min-gap", type=float, default=12.0, help="least seconds between two faults")
    ap.add_argument("--recovery-timeout", type=float, default=120.0)
    ap.add_argument("--first-update-goal", type=float, default=10.0,
                    help="most seconds from a restarted learner's start to its first DQN update")
    ap.add_argument("learner_args", nargs="*", help="extra learner flags")
    a = ap.parse_args()

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    run_dir = out / "run"
    rng = random.Random(a.seed)
    duration = a.minutes * 60
    n = a.actors
    # the schedule: FAULTS times in [30 s, duration − 30 s], at least min-gap apart; targets shuffled
    span = duration - 60 - a.min_gap * (a.faults - 1)
    if span <= 0:
        sys.exit(f"{a.faults} faults {a.min_gap} s apart do not fit in {a.minutes} minutes")
    times = sorted(rng.uniform(0, span) for _ in range(a.faults))
    times = [30 + t + k * a.min_gap for k, t in enumerate(times)]
    n_learner = max(1, round(a.faults * a.learner_share))
    targets = ["learner"] * n_learner + [f"actor-{rng.randrange(n)}" for _ in range(a.faults - n_learner)]
    rng.shuffle(targets)
    schedule = list(zip(times, targets))

    protocol = ["--pretrained", a.pretrained] if a.pretrained else ["--joint"]
    args = ["--actors", str(n), "--listen", f"tcp/127.0.0.1:{a.port}", *protocol, "--fresh",
            "--set", "run_id=\"chaos\"", "--set", "learner.max_seconds=0", "--set", "learner.max_env_steps=0",
            *a.learner_args]
    learner = mbproc.Learner(Path(a.bin) / "learner", run_dir, args, out / "learner.log")
    print(f"[chaos] {a.faults} faults ({n_learner} of the learner) in {a.minutes:g} min, {n} actors, "
          f"seed {a.seed}; run {run_dir}", flush=True)
    try:
        learner.start()
        # the resume is the same command without --fresh (README: run it again)
        learner.args.remove("--fresh")
        chaos(a, learner, run_dir, out, schedule, n, duration)
    finally:
        learner.close()


def chaos(a, learner, run_dir, out, schedule, n, duration):

    samples, faults, problems = [], [], []
    actor_versions = {}  # pid → last dqn version seen
    t0 = time.monotonic()
    pending = None  # the fault being recovered from
    next_fault = 0
    restarts_seen = 0

    def sample():
        now = time.monotonic() - t0
        m = mbproc.scrape(learner.addr) if learner.addr else None
        row = {"t": round(now, 1), "learner_pid": learner.proc.pid,
               "env_steps": mbproc.value(m, "mindbridge_env_steps_total"),
               "dqn_updates": mbproc.value(m, "mindbridge_updates_total", **DQN),
               "batches": mbproc.value(m, "mindbridge_batches_received_total"),
               "lost": mbproc.value(m, "mindbridge_batches_lost_total"),
               "dropped": mbproc.value(m, "mindbridge_batches_dropped_total"),
               "missing": mbproc.value(m, "mindbridge_batches_missing"),
               "duplicates": mbproc.value(m, "mindbridge_batches_duplicate_total"),
               "replay": mbproc.value(m, "mindbridge_replay_size"),
               "alive": mbproc.value(m, "mindbridge_actors_alive"),
               "version": mbproc.value(m, "mindbridge_weights_version", **DQN),
               "actor_procs": len(mbproc.actor_pids(run_dir))}
        if row["actor_procs"] > n:
            problems.append(f"t={now:.0f}s: {row['actor_procs']} actor processes for a {n}-actor run")
        for i in range(n):
            pid, ep = mbproc.actor_pid_file(run_dir, i), mbproc.actor_endpoint(run_dir, i)
            am = mbproc.scrape(ep, timeout=1) if ep and pid and mbproc.alive(pid) else None
            v = mbproc.value(am, "mindbridge_weights_version", **DQN)
            row[f"a{i}_pid"], row[f"a{i}_version"] = pid, v
            row[f"a{i}_sent"] = mbproc.value(am, "mindbridge_batches_sent_total")
            if v is not None:
                if v < actor_versions.get(pid, 0):
                    problems.append(f"t={now:.0f}s: actor {i} (pid {pid}) went from version "
                                    f"{actor_versions[pid]:.0f} down to {v:.0f}")
                actor_versions[pid] = max(v, actor_versions.get(pid, 0))
        samples.append(row)
        return row

    def recovered(f, row):
        if f["target"] == "learner":
            return (row["learner_pid"] != f["old_pid"] and row["alive"] == n and row["actor_procs"] == n
                    and row["dqn_updates"] is not None and f.get("resumed_updates") is not None
                    and row["dqn_updates"] > f["resumed_updates"]
                    and all(row[f"a{i}_sent"] for i in range(n)))
        i = int(f["target"].split("-")[1])
        return (row[f"a{i}_pid"] not in (None, f["old_pid"]) and bool(row[f"a{i}_sent"])
                and (row[f"a{i}_version"] or 0) >= 1 and row["alive"] == n and row["actor_procs"] == n)

    while True:
        now = time.monotonic() - t0
        if now >= duration and pending is None:
            break
        tick = time.monotonic()
        row = sample()
        if pending is not None:
            if pending["target"] == "learner" and pending.get("resumed_updates") is None:
                pending["resumed_updates"] = row["dqn_updates"]
            if recovered(pending, row):
                pending["recovery_s"] = round(row["t"] - pending["t"], 1)
                print(f"[chaos] t={row['t']:6.1f}s recovered from #{pending['n']} kill -9 {pending['target']} "
                      f"in {pending['recovery_s']} s", flush=True)
                pending = None
            elif row["t"] - pending["t"] > a.recovery_timeout:
                problems.append(f"#{pending['n']} {pending['target']}: no recovery in {a.recovery_timeout:.0f} s")
                pending["recovery_s"] = None
                pending = None
        elif (next_fault < len(schedule) and now >= schedule[next_fault][0]
              # a learner is killed only once it has a checkpoint to resume from
              and (schedule[next_fault][1] != "learner" or (run_dir / "checkpoints" / "LATEST").exists())):
            target = schedule[next_fault][1]
            f = {"n": next_fault + 1, "t": row["t"], "target": target, "lost_before": gone_total(row),
                 "scheduled_t": round(schedule[next_fault][0], 1)}
            if target == "learner":
                f["old_pid"] = learner.proc.pid
                f["replay_before"] = row["replay"]
                learner.kill9()
                learner.addr = None
                gone = wait_until(20, lambda: not mbproc.actor_pids(run_dir))
                f["actors_gone_s"] = round(time.monotonic() - t0 - row["t"], 1) if gone else None
                if not gone:
                    problems.append(f"#{f['n']}: actors outlived the killed learner: {mbproc.actor_pids(run_dir)}")
                learner.start()
                f["new_pid"] = learner.proc.pid
                restarts_seen += 1
                if len(mbproc.events(run_dir, "resumed")) < restarts_seen:
                    problems.append(f"#{f['n']}: the restarted learner did not resume from a checkpoint")
            else:
                i = int(target.split("-")[1])
                pid = mbproc.actor_pid_file(run_dir, i)
                f["old_pid"] = pid
                (run_dir / "endpoints" / f"actor-{i}").unlink(missing_ok=True)
                if pid and mbproc.alive(pid):
                    subprocess.run(["kill", "-9", str(pid)], check=False)
            print(f"[chaos] t={f['t']:6.1f}s #{f['n']} kill -9 {target} (pid {f['old_pid']})", flush=True)
            faults.append(f)
            pending = f
            next_fault += 1
        time.sleep(max(0.0, 1.0 - (time.monotonic() - tick)))

    # the clean stop, then the books
    final_row = sample()
    status = learner.stop()
    left = mbproc.actor_pids(run_dir)
    if status != 0:
        problems.append(f"the learner's clean stop exited with {status}")
    if left:
        problems.append(f"actor processes left after the clean stop: {left}")
    state = json.loads((run_dir / "checkpoints" / mbproc.read(run_dir / "checkpoints" / "LATEST") / "state.json").read_text())
    c = state["counters"]
    ledgers = {i: mbproc.read(run_dir / "ledger" / f"actor-{i}.seq") for i in range(n)}
    sent = sum(int(v) + 1 for v in ledgers.values() if v is not None)
    received = c["batches"] + sum(c.get("rejected", {}).values())
    lost, dropped = c["batches_lost"], c.get("batches_dropped", 0)
    missing = sum(s["ahead"][-1] + 1 - s["next"] - len(s["ahead"])
                  for s in c.get("sequences", {}).values() if s.get("ahead"))
    gone = lost + dropped + missing
    exact = sent == received + gone
    if not exact:
        problems.append(f"sent {sent} batches, received {received}, counted lost {lost}, dropped {dropped}, "
                        f"missing {missing}: {sent - received - gone:+d} unaccounted")
    if gone:
        problems.append(f"experience lost: {lost} batches lost, {dropped} dropped by a full outbox, {missing} missing")
    # each learner resume: the replay it came back with, and its first DQN update
    resumed = {r["pid"]: r for r in mbproc.events(run_dir, "resumed")}
    first = {r["pid"]: r for r in mbproc.events(run_dir, "first_update")}
    for f in faults:
        if f["target"] != "learner":
            continue
        r, u = resumed.get(f.get("new_pid")), first.get(f.get("new_pid"))
        f["replay_after"] = r.get("replay") if r else None
        f["first_update_s"] = round(u["seconds"], 2) if u else None
        if f["replay_after"] is None or f.get("replay_before") is None or f["replay_after"] < f["replay_before"]:
            problems.append(f"#{f['n']}: replay {f.get('replay_after')} after the resume, "
                            f"{f.get('replay_before')} before the kill")
        if f["first_update_s"] is None or f["first_update_s"] > a.first_update_goal:
            problems.append(f"#{f['n']}: first DQN update {f['first_update_s']} s after the restart "
                            f"(goal ≤ {a.first_update_goal:g} s)")
    check = subprocess.run([str(Path(a.bin) / "learner"), "--check-checkpoints", "--run-dir", str(run_dir),
                            "--config", str(run_dir / "config.toml")], capture_output=True, text=True)
    if check.returncode != 0:
        problems.append(f"learner --check-checkpoints failed: {check.stdout}{check.stderr}")

    # loss per fault: what the learner counted lost between this fault and the next (or the stop)
    for k, f in enumerate(faults):
        after = faults[k + 1]["lost_before"] if k + 1 < len(faults) else gone
        f["lost_batches"] = None if after is None or f["lost_before"] is None else int(after - f["lost_before"])
    per_minute = minute_table(samples, duration)
    for m in per_minute:
        if m["env_steps"] <= 0 or m["dqn_updates"] <= 0:
            problems.append(f"minute {m['minute']}: env steps +{m['env_steps']}, DQN updates +{m['dqn_updates']}")

    mbproc.write_csv(out / "samples.csv", samples)
    mbproc.write_csv(out / "faults.csv", faults)
    actor_cfg = mbproc.config(run_dir)["actor"]
    tuples = actor_cfg["num_envs"] * actor_cfg["send_every"]
    books = {"sent": sent, "received": received, "lost": lost, "dropped": dropped, "missing": missing,
             "exact": exact, "duplicates": c.get("duplicates", 0)}
    md = report(a, faults, per_minute, books, c, check.stdout, problems, tuples)
    (out / "chaos.md").write_text(md)
    print(md)
    sys.exit(1 if problems else 0)


def gone_total(row):
    """Batches the learner has given up or still misses (lost + dropped + missing), None before a scrape."""
    parts = [row.get(k) for k in ("lost", "dropped", "missing")]
    return None if any(v is None for v in parts) else sum(parts)


def wait_until(seconds, f):
    t = time.monotonic()
    while time.monotonic() - t < seconds:
        if f():
            return True
        time.sleep(0.1)
    return False


def minute_table(samples, duration):
    """Env steps and DQN updates gained per minute, summed over increments within one learner process."""
    rows = []
    for m in range(int(duration // 60)):
        steps = updates = 0
        for prev, cur in zip(samples, samples[1:]):
            if not (m * 60 <= cur["t"] < (m + 1) * 60) or prev["learner_pid"] != cur["learner_pid"]:
                continue
            for key in ("env_steps", "dqn_updates"):
                if prev[key] is not None and cur[key] is not None and cur[key] > prev[key]:
                    if key == "env_steps":
                        steps += cur[key] - prev[key]
                    else:
                        updates += cur[key] - prev[key]
        rows.append({"minute": m + 1, "env_steps": int(steps), "dqn_updates": int(updates)})
    return rows


def report(a, faults, per_minute, books, c, checkpoints, problems, tuples):
    lines = [f"# Chaos: {len(faults)} kill -9 in {a.minutes:g} minutes, {a.actors} actors (seed {a.seed})", "",
             f"Protocol: {'frozen, --pretrained ' + a.pretrained if a.pretrained else 'joint'}; "
             f"extra learner flags: {' '.join(a.learner_args) or 'none'}.", "",
             "Recovered: for an actor, its replacement sends experience on the learner's weights with all "
             f"{a.actors} actors alive; for the learner, the same command serves again with exactly {a.actors} "
             "actor processes, all alive and sending, and trains past its checkpoint. Lost: batches the learner "
             "gave up (lost, or dropped by a full outbox) or still missed, from this fault to the next. Replay: "
             "tuples in the learner's replay at the last sample before the kill and right after the resume "
             "(the replay log loaded); first update: seconds from the restarted learner's start to its first "
             "DQN update.", "",
             "| # | at (s) | killed | pid | recovery (s) | batches lost | tuples lost | replay before kill | "
             "replay after resume | first DQN update (s) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    opt = lambda v, fmt="{}": "—" if v is None else fmt.format(v)  # noqa: E731
    for f in faults:
        rec = "no recovery" if f.get("recovery_s") is None else f"{f['recovery_s']:.1f}"
        lb = f.get("lost_batches")
        tl = "?" if lb is None or tuples is None else str(lb * tuples)
        learner = f["target"] == "learner"
        lines.append(f"| {f['n']} | {f['t']:.0f} | {f['target']} | {f['old_pid']} | {rec} | "
                     f"{'?' if lb is None else lb} | {tl} | "
                     f"{opt(f.get('replay_before'), '{:.0f}') if learner else ''} | "
                     f"{opt(f.get('replay_after')) if learner else ''} | "
                     f"{opt(f.get('first_update_s')) if learner else ''} |")
    by = {}
    for f in faults:
        kind = "learner" if f["target"] == "learner" else "actor"
        by.setdefault(kind, []).append(f)
    lines += ["", "| fault | count | recovery median (s) | max (s) | batches lost (total) |", "|---|---|---|---|---|"]
    for kind, fs in sorted(by.items()):
        rec = sorted(f["recovery_s"] for f in fs if f.get("recovery_s") is not None)
        med = statistics.median(rec) if rec else float("nan")
        lines.append(f"| kill -9 {kind} | {len(fs)} | {med:.1f} | {max(rec) if rec else float('nan'):.1f} | "
                     f"{sum(f.get('lost_batches') or 0 for f in fs)} |")
    lines += ["", "| minute | env steps | DQN updates |", "|---|---|---|"]
    lines += [f"| {m['minute']} | {m['env_steps']} | {m['dqn_updates']} |" for m in per_minute]
    b = books
    gone = b["lost"] + b["dropped"] + b["missing"]
    lines += ["", f"Experience: sent {b['sent']} batches (actors' ledgers), received {b['received']} (final "
              f"checkpoint: {c['batches']} accepted + {sum(c.get('rejected', {}).values())} rejected); lost "
              f"{b['lost']}, dropped by a full outbox {b['dropped']}, missing {b['missing']}: sent − received − "
              f"lost − dropped − missing = {b['sent'] - b['received'] - gone} "
              f"({'exact' if b['exact'] else 'NOT exact'}); {gone * (tuples or 0)} tuples lost. Re-sent batches "
              f"the learner already held (dropped as duplicates): {b['duplicates']}.",
              f"Final counters: {c['env_steps']} env steps, {c['dqn_updates']} DQN updates, version {c['version']}.",
              "", "Checkpoints (`learner --check-checkpoints`):", "", "```", checkpoints.strip(), "```", ""]
    lines.append("Problems: none." if not problems else "Problems:\n" + "\n".join(f"- {p}" for p in problems))
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.default_int_handler)
    main()
