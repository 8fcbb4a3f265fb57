"""What scripts/chaos and scripts/soak share: starting a learner the way a user does, reading a run
directory's endpoints, scraping Prometheus text, and finding a run's processes in /proc.
Standard library only."""
import csv
import os
import signal
import subprocess
import time
import urllib.request
from pathlib import Path


def scrape(addr, timeout=2.0):
    """{(name, labels): value} of the exposition text at http://addr/metrics; None if unreachable."""
    try:
        with urllib.request.urlopen(f"http://{addr}/metrics", timeout=timeout) as r:
            return parse(r.read().decode())
    except OSError:
        return None


def parse(text):
    """{(name, labels): value} of Prometheus exposition text."""
    out = {}
    for line in text.splitlines():
        if not line or line.startswith("#"):
            continue
        key, _, v = line.rpartition(" ")
        name, _, labels = key.partition("{")
        try:
            out[(name, labels.rstrip("}"))] = float(v)
        except ValueError:
            pass
    return out


def value(m, name, labels=""):
    return None if m is None else m.get((name, labels))


def read(path):
    try:
        return Path(path).read_text().strip() or None
    except OSError:
        return None


def alive(pid):
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return ") Z " not in stat


def rss_kib(pid):
    """Resident set size of pid in KiB (VmRSS), None if gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def actor_pids(run_dir):
    """Live `actor` processes started with run_dir's config (wherever they came from)."""
    config = (Path(run_dir) / "config.toml").resolve()
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if os.readlink(entry / "exe").rsplit("/", 1)[-1].split(" ")[0] != "actor":
                continue
            cwd = os.readlink(entry / "cwd")
            args = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if any(a and (Path(cwd) / a.decode(errors="replace")).resolve() == config for a in args):
            out.append(int(entry.name))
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
        ep = self.run_dir / "endpoints" / "learner"
        ep.unlink(missing_ok=True)
        log = open(self.log_path, "a")
        log.write(f"\n=== {time.strftime('%H:%M:%S')} {' '.join(self.command())}\n")
        log.flush()
        self.proc = subprocess.Popen(self.command(), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        log.close()
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the learner exited ({self.proc.returncode}) while starting; see {self.log_path}")
            addr = read(ep)
            if addr and scrape(addr) is not None:
                self.addr = addr
                return addr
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


def config_int(text, key):
    """The integer value of the first `key = N` line of a config.toml text (None if absent)."""
    for line in text.splitlines():
        if line.split("=")[0].strip() == key:
            try:
                return int(line.split("=")[1].strip().replace("_", ""))
            except ValueError:
                return None
    return None
