"""What scripts/chaos, scripts/soak and scripts/scaling share: starting a learner the way a user does
and reading what a run's processes write for tools, never their log lines:

  * RUN/status.jsonl (node/src/status.rs): one JSON object a line, `started` {metrics}, `resumed`
    {checkpoint}, `progress` {env_steps, …}, `actor_started` {actor, actor_pid}, `stopped` {reason};
  * RUN/config.toml through tomllib, RUN/endpoints/* (metrics addresses, actor pids), checkpoint
    state.json;
  * the /metrics text through prometheus_client's parser (python/requirements.txt).

What is read from /proc is the kernel's format (a pid's liveness, start time, RSS, CPU time).
"""
import csv
import json
import os
import signal
import subprocess
import time
import tomllib
import urllib.request
from pathlib import Path

from prometheus_client.parser import text_string_to_metric_families

TICKS = os.sysconf("SC_CLK_TCK")


def scrape(addr, timeout=2.0):
    """The samples of the exposition text at http://addr/metrics ({(name, labels): value}); None if unreachable."""
    try:
        with urllib.request.urlopen(f"http://{addr}/metrics", timeout=timeout) as r:
            return parse(r.read().decode())
    except OSError:
        return None


def parse(text):
    """{(sample name, frozenset of label pairs): value} of Prometheus exposition text."""
    return {(s.name, frozenset(s.labels.items())): s.value
            for family in text_string_to_metric_families(text) for s in family.samples}


def value(m, name, **labels):
    """The sample `name{labels}` of a scrape, None if the scrape or the sample is missing."""
    return None if m is None else m.get((name, frozenset(labels.items())))


def samples(m, name):
    """[(labels dict, value)] of every sample called `name`."""
    return [] if m is None else [(dict(k), v) for (n, k), v in m.items() if n == name]


def read(path):
    try:
        return Path(path).read_text().strip() or None
    except OSError:
        return None


def config(run_dir):
    """RUN/config.toml, as the learner wrote it."""
    with open(Path(run_dir) / "config.toml", "rb") as f:
        return tomllib.load(f)


def status(run_dir):
    """The records of RUN/status.jsonl, oldest first; a line that does not parse (torn by a kill) is skipped."""
    try:
        text = (Path(run_dir) / "status.jsonl").read_text()
    except OSError:
        return []
    out = []
    for line in text.splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            pass
    return out


def events(run_dir, event):
    return [r for r in status(run_dir) if r.get("event") == event]


def alive(pid):
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return ") Z " not in stat


def started_at(pid):
    """Unix time at which pid started (/proc/PID/stat's starttime after the boot time), None if gone."""
    try:
        ticks = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
        btime = next(int(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                     if line.startswith("btime "))
    except (OSError, IndexError, ValueError, StopIteration):
        return None
    return btime + ticks / TICKS


def rss_kib(pid):
    """Resident set size of pid in KiB (VmRSS), None if gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def cpu_seconds(pid):
    """User + system CPU seconds of pid, None if gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / TICKS
    except (OSError, IndexError, ValueError):
        return None


def actor_pids(run_dir):
    """Live actor processes any learner of run_dir started (its `actor_started` lines): the pid alive
    and started within 3 s of the line (so that a reused pid is not taken for an actor)."""
    out = set()
    for r in events(run_dir, "actor_started"):
        pid = r["actor_pid"]
        t = started_at(pid)
        if alive(pid) and t is not None and abs(t - r["t"]) < 3:
            out.add(pid)
    return sorted(out)


class Learner:
    """One `learner` process of a run, started with a fixed command (resuming = the same command)."""

    def __init__(self, binary, run_dir, args, log):
        self.binary, self.run_dir, self.args, self.log_path = binary, Path(run_dir), list(args), log
        self.proc = None
        self.addr = None

    def command(self):
        return [str(self.binary), "--run-dir", str(self.run_dir), *self.args]

    def start(self, timeout=180):
        """Starts the learner and waits for its `started` status line and its first scrape."""
        log = open(self.log_path, "a")
        log.write(f"\n=== {time.strftime('%H:%M:%S')} {' '.join(self.command())}\n")
        log.flush()
        self.proc = subprocess.Popen(self.command(), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        log.close()
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the learner exited ({self.proc.returncode}) while starting; see {self.log_path}")
            mine = [r for r in events(self.run_dir, "started") if r["pid"] == self.proc.pid]
            if mine and scrape(mine[-1]["metrics"]) is not None:
                self.addr = mine[-1]["metrics"]
                return self.addr
            time.sleep(0.2)
        raise RuntimeError(f"the learner served no metrics within {timeout} s; see {self.log_path}")

    def close(self):
        """Stops the learner if it still runs (an interrupted script leaves nothing behind)."""
        if self.proc is not None and self.proc.poll() is None:
            self.stop(timeout=60)

    def kill9(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()

    def stop(self, timeout=300):
        """SIGTERM and wait (the final evaluation and checkpoint run first); the exit status."""
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            return None


def actor_endpoint(run_dir, i):
    return read(Path(run_dir) / "endpoints" / f"actor-{i}")


def actor_pid_file(run_dir, i):
    p = read(Path(run_dir) / "endpoints" / f"actor-{i}.pid")
    return int(p) if p and p.isdigit() else None


def write_csv(path, rows):
    """rows (dicts) as a CSV whose columns are every key in first-seen order; empty rows, empty file."""
    keys = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(path, "w", newline="") as f:
        if keys:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)
