#!/usr/bin/env python3
"""Scaling (issue 11, item 5): aggregate env steps/s and learner DQN updates/s for 1, 2, 4, 8 local
actors (`learner --actors K`), and for actors on network-namespace hosts joining through the real
zenohd with the cluster's security (TLS, logins, access control; broker-config/README.md's steps).
Called by scripts/scaling, which builds the release binaries and the pre-trained models.

Each setting: a fresh run of the main job's protocol (frozen, --pretrained), warm-up until every
actor is alive and the DQN trains plus --warmup seconds, then a --seconds window over which the
rates, the CPU used by the learner and by the actors (/proc utime + stime), and the share of time
the rate limiter held the actors are measured. Writes OUT/scaling.md and OUT/scaling.csv. Reads
only what the processes write for tools (scripts/mbproc.py), never a log line.
"""
import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mbproc  # noqa: E402

DQN = {"model": "dqn"}
ROOT = Path(__file__).resolve().parent.parent


def measure(a, label, actors, hosts, scrape, learner_pid, actor_pids):
    """Waits for the setting to run, then measures one window; a result row."""
    t0 = time.monotonic()
    while True:
        m = scrape()
        if (mbproc.value(m, "mindbridge_actors_alive") == actors
                and (mbproc.value(m, "mindbridge_updates_total", **DQN) or 0) > 0):
            break
        if time.monotonic() - t0 > 240:
            raise RuntimeError(f"{label}: {actors} actors never all alive and training")
        time.sleep(1)
    time.sleep(a.warmup)
    pids = [learner_pid, *actor_pids()]
    m0, c0, w0 = scrape(), {p: mbproc.cpu_seconds(p) for p in pids}, time.monotonic()
    held = samples = 0
    while time.monotonic() - w0 < a.seconds:
        time.sleep(1)
        m = scrape()
        held += mbproc.value(m, "mindbridge_actors_held") or 0
        samples += 1
    m1, w1 = scrape(), time.monotonic()
    c1 = {p: mbproc.cpu_seconds(p) for p in pids}
    dt = w1 - w0

    def rate(name, **labels):
        return (mbproc.value(m1, name, **labels) - mbproc.value(m0, name, **labels)) / dt

    def cpu(ps):
        return sum((c1[p] - c0[p]) for p in ps if c0.get(p) is not None and c1.get(p) is not None) / dt * 100

    row = {"setting": label, "actors": actors, "hosts": hosts,
           "env_steps_per_s": round(rate("mindbridge_env_steps_total"), 1),
           "dqn_updates_per_s": round(rate("mindbridge_updates_total", **DQN), 1),
           "learner_cpu_pct": round(cpu([learner_pid]), 1),
           "actors_cpu_pct": round(cpu(pids[1:]), 1),
           "held_pct": round(100 * held / max(samples, 1), 1),
           "lost_batches": int(mbproc.value(m1, "mindbridge_batches_lost_total") - mbproc.value(m0, "mindbridge_batches_lost_total"))}
    print(f"[scaling] {label}: {row}", flush=True)
    return row


def local(a, k, out):
    run_dir = out / f"local-{k}"
    args = ["--actors", str(k), "--listen", f"tcp/127.0.0.1:{a.port}", "--pretrained", a.pretrained, "--fresh",
            "--set", f'run_id="scaling-{k}"', "--set", "learner.max_seconds=0", "--set", "learner.max_env_steps=0",
            "--set", "learner.eval_every=0", *a.learner_args]
    learner = mbproc.Learner(Path(a.bin) / "learner", run_dir, args, out / f"local-{k}.log")
    try:
        learner.start()
        return measure(a, f"local, {k} actor{'s' * (k > 1)}", k, 1, lambda: mbproc.scrape(learner.addr),
                       learner.proc.pid, lambda: mbproc.actor_pids(run_dir))
    finally:
        learner.close()


class Net:
    """Hosts in network namespaces on one bridge (as tests/tests/cluster.rs makes them)."""

    def __init__(self, hosts):
        self.prefix = f"mbs{os.getpid()}"
        self.hosts = hosts
        self.delete()
        sw = self.ns("switch")
        ip("netns", "add", sw)
        ip("-n", sw, "link", "add", "br0", "type", "bridge")
        ip("-n", sw, "link", "set", "br0", "up")
        for i, h in enumerate(hosts):
            ns, veth, port = self.ns(h), f"{self.prefix}h{i}", f"{self.prefix}s{i}"
            ip("netns", "add", ns)
            ip("link", "add", veth, "type", "veth", "peer", "name", port)
            ip("link", "set", veth, "netns", ns)
            ip("link", "set", port, "netns", sw)
            ip("-n", ns, "link", "set", veth, "name", "eth0")
            ip("-n", ns, "addr", "add", f"{self.ip(h)}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", sw, "link", "set", port, "master", "br0")
            ip("-n", sw, "link", "set", port, "up")

    def ns(self, host):
        return f"{self.prefix}-{host}"

    def ip(self, host):
        return f"10.214.0.{self.hosts.index(host) + 1}"

    def spawn(self, host, argv, log):
        f = open(log, "a")
        p = subprocess.Popen(["ip", "netns", "exec", self.ns(host), *map(str, argv)], stdout=f,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        f.close()
        return p

    def scrape(self, host, port):
        r = subprocess.run(["ip", "netns", "exec", self.ns(host), "curl", "-s", "--max-time", "3",
                            f"http://127.0.0.1:{port}/metrics"], capture_output=True, text=True)
        return mbproc.parse(r.stdout) if r.returncode == 0 else None

    def delete(self):
        for h in [*self.hosts, "switch"]:
            subprocess.run(["ip", "netns", "del", self.ns(h)], capture_output=True)


def ip(*args):
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


def cluster(a, actors, n_hosts, out):
    """`actors` actors spread over `n_hosts` actor hosts, a learner host and a router host."""
    label = f"netns, {actors} actors on {n_hosts} host{'s' * (n_hosts > 1)} via zenohd"
    d = out / f"netns-{actors}x{n_hosts}"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    hosts = ["router", "learner", *[f"actors{h}" for h in range(n_hosts)]]
    net = Net(hosts)
    procs = []
    try:
        router = net.ip("router")
        broker = ROOT / "broker-config"
        subprocess.run([str(broker / "make-test-ca"), str(d / "certs"), router], check=True, capture_output=True)
        run_id = f"scaling-netns-{actors}x{n_hosts}"
        subprocess.run([str(Path(a.bin) / "learner"), "--make-credentials", str(d / "secrets"), "--router-template",
                        str(broker / "router.json5"), "--set", f'run_id="{run_id}"'], check=True, capture_output=True)

        def fill(src, dst):
            text = Path(src).read_text().replace("CERTS_DIR", str(d / "certs"))
            text = text.replace("tls/0.0.0.0:7447", f"tls/{router}:7447").replace("tls/ROUTER_HOST:7447", f"tls/{router}:7447")
            Path(dst).write_text(text)
            return dst

        fill(d / "secrets" / "router.json5", d / "router.json5")
        lcfg = fill(broker / "learner-client.json5", d / "learner-client.json5")
        acfg = fill(broker / "actor-client.json5", d / "actor-client.json5")
        procs.append(net.spawn("router", [os.environ["MINDBRIDGE_ZENOHD"], "-c", d / "router.json5"], d / "zenohd.log"))
        time.sleep(2)
        run_dir = d / "run"
        largs = ["--run-dir", run_dir, "--zenoh-config", lcfg, "--credentials", d / "secrets" / "learner.toml",
                 "--pretrained", a.pretrained, "--fresh", "--metrics-addr", "127.0.0.1:9464",
                 "--set", f'run_id="{run_id}"', "--set", "learner.max_seconds=0", "--set", "learner.max_env_steps=0",
                 "--set", "learner.eval_every=0", *a.learner_args]
        learner = net.spawn("learner", [Path(a.bin) / "learner", *largs], d / "learner.log")
        procs.append(learner)
        t0 = time.monotonic()
        while not (run_dir / "config.toml").exists():
            if time.monotonic() - t0 > 120 or learner.poll() is not None:
                raise RuntimeError(f"{label}: the learner did not start; see {d / 'learner.log'}")
            time.sleep(0.5)
        actor_procs = []
        for i in range(actors):
            host = f"actors{i % n_hosts}"
            aargs = ["--zenoh-config", acfg, "--credentials", d / "secrets" / "actors" / f"actor-{i}.toml",
                     "--config", run_dir / "config.toml", "--id", i, "--num-actors", actors,
                     "--metrics-addr", f"127.0.0.1:{9500 + i}"]
            p = net.spawn(host, [Path(a.bin) / "actor", *aargs], d / f"actor-{i}.log")
            procs.append(p)
            actor_procs.append(p)
        # `ip netns exec` execs the program: the Popen pid is the process itself
        return measure(a, label, actors, n_hosts, lambda: net.scrape("learner", 9464), learner.pid,
                       lambda: [p.pid for p in actor_procs])
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
        for p in reversed(procs):
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        net.delete()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--pretrained", required=True)
    ap.add_argument("--counts", default="1,2,4,8", help="local actor counts")
    ap.add_argument("--netns", default="4x1,4x2,4x4", help="ACTORSxHOSTS settings through zenohd ('' = none)")
    ap.add_argument("--warmup", type=float, default=20.0)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--port", type=int, default=17647)
    ap.add_argument("learner_args", nargs="*")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [local(a, int(k), out) for k in a.counts.split(",") if k]
    for s in [s for s in a.netns.split(",") if s]:
        actors, hosts = map(int, s.split("x"))
        rows.append(cluster(a, actors, hosts, out))
    mbproc.write_csv(out / "scaling.csv", rows)
    lines = [f"# Scaling: {a.warmup:g} s warm-up, {a.seconds:g} s window per setting, {os.cpu_count()} cores", "",
             "| setting | env steps/s | DQN updates/s | learner CPU % | actors CPU % | limiter held % | batches lost |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['setting']} | {r['env_steps_per_s']:.0f} | {r['dqn_updates_per_s']:.1f} | "
                     f"{r['learner_cpu_pct']:.0f} | {r['actors_cpu_pct']:.0f} | {r['held_pct']:.0f} | {r['lost_batches']} |")
    md = "\n".join(lines) + "\n"
    (out / "scaling.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
