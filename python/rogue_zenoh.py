"""A stranger's Zenoh client (eclipse-zenoh from PyPI, not our code) attacking a mindbridge run, for the
security tests (SPEC §6). It does what the attack in issue 10 did, and says in one JSON line what worked:

    python rogue_zenoh.py --connect tcp/127.0.0.1:7447 --run RUN [--user U --password P]
        [--ca CA.pem [--cert C.pem --key K.pem]] [--ctl-hex HEX] [--weights-file F] [--seconds 4]

1. open a client session (with the given login and TLS files, or none): `connected`;
2. subscribe to the run's `experience/**` and `stats/**` and count what arrives: `experience`, `stats`;
3. put the bytes of --weights-file (a tampered weights message), or junk, on `weights/dqn`, and, with
   --ctl-hex, the given bytes (an encoded stop) on `ctl/all`, each once a subscriber is known
   (`weights_matching`, `ctl_matching`) or after 3 s;
4. query `weights/**/latest` and count the replies: `weights_replies` (--dump-weights F: write the
   DQN's reply to F).

Exit status 0 whatever was refused: the caller judges the JSON.
"""

import argparse
import json
import threading
import time

import zenoh


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--run", required=True)
    ap.add_argument("--user")
    ap.add_argument("--password")
    ap.add_argument("--ca")
    ap.add_argument("--cert")
    ap.add_argument("--key")
    ap.add_argument("--ctl-hex")
    ap.add_argument("--weights-file")
    ap.add_argument("--dump-weights")
    ap.add_argument("--seconds", type=float, default=4.0)
    a = ap.parse_args()

    conf = zenoh.Config()
    for key, value in [
        ("mode", "client"),
        ("connect/endpoints", [a.connect]),
        ("scouting/multicast/enabled", False),
        # try for 5 s, then give up with an error instead of waiting for ever
        ("connect/timeout_ms", 5000),
        ("connect/exit_on_failure", True),
    ]:
        conf.insert_json5(key, json.dumps(value))
    if a.user:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(a.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(a.password or ""))
    if a.ca:
        conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(a.ca))
    if a.cert:
        conf.insert_json5("transport/link/tls/enable_mtls", "true")
        conf.insert_json5("transport/link/tls/connect_certificate", json.dumps(a.cert))
        conf.insert_json5("transport/link/tls/connect_private_key", json.dumps(a.key))

    out = {"connected": False, "experience": 0, "stats": 0, "weights_replies": 0, "error": None}
    try:
        session = zenoh.open(conf)
    except Exception as e:  # zenoh.ZError: refused, or nobody answered
        out["error"] = str(e)
        print(json.dumps(out), flush=True)
        return
    out["connected"] = True
    lock = threading.Lock()

    def counter(field):
        def on_sample(_sample):
            with lock:
                out[field] += 1

        return on_sample

    root = f"mindbridge/{a.run}"
    subs = [
        session.declare_subscriber(f"{root}/experience/**", counter("experience")),
        session.declare_subscriber(f"{root}/stats/**", counter("stats")),
    ]
    block = zenoh.CongestionControl.BLOCK
    weights = b"rogue weights: not a weights message"
    if a.weights_file:
        with open(a.weights_file, "rb") as f:
            weights = f.read()
    targets = [("weights", f"{root}/weights/dqn", weights)]
    if a.ctl_hex:
        targets.append(("ctl", f"{root}/ctl/all", bytes.fromhex(a.ctl_hex)))
    for name, key, payload in targets:
        # put once the session knows a subscriber (an actor) for the key, or after 3 s anyway
        pub = session.declare_publisher(key, congestion_control=block)
        deadline = time.monotonic() + 3.0
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        out[f"{name}_matching"] = pub.matching_status.matching
        pub.put(payload)
        pub.undeclare()
    for reply in session.get(f"{root}/weights/**/latest", timeout=2.0):
        if reply.ok is not None:
            out["weights_replies"] += 1
            if a.dump_weights and str(reply.ok.key_expr).endswith("/weights/dqn/latest"):
                with open(a.dump_weights, "wb") as f:
                    f.write(reply.ok.payload.to_bytes())
    time.sleep(a.seconds)
    for s in subs:
        s.undeclare()
    session.close()
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
