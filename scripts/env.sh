# Sourced by the other scripts: where things live, and the idempotent set-up.
#
#   MINDBRIDGE_CACHE   cache outside the clone (default ~/.cache/mindbridge): the Python reference
#                      venv and the cargo target directory, so fresh clones reuse both.
#   MINDBRIDGE_PYTHON  the venv's python (exported for tests and benchmarks).

MB_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
export MINDBRIDGE_CACHE=${MINDBRIDGE_CACHE:-$HOME/.cache/mindbridge}
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$MINDBRIDGE_CACHE/target}
MB_VENV=$MINDBRIDGE_CACHE/venv
export MINDBRIDGE_PYTHON=$MB_VENV/bin/python

mb_log() { printf '[mindbridge] %s\n' "$*" >&2; }

# Creates or refreshes the reference venv when python/requirements.txt changed; quick otherwise.
mb_setup_python() {
    local req=$MB_ROOT/python/requirements.txt stamp=$MB_VENV/.requirements.sha256 want
    want=$(sha256sum "$req" | cut -d' ' -f1)
    if [ -x "$MINDBRIDGE_PYTHON" ] && [ "$(cat "$stamp" 2>/dev/null)" = "$want" ]; then
        return 0
    fi
    command -v python3 >/dev/null || { mb_log "python3 is missing: install it (apt-get install python3 python3-venv)"; return 1; }
    mb_log "creating the Python reference venv in $MB_VENV (minigrid and friends, pinned) ..."
    mkdir -p "$MINDBRIDGE_CACHE"
    if ! python3 -m venv "$MB_VENV" 2>/dev/null; then
        mb_log "python3 -m venv failed; installing python3-venv"
        apt-get update -qq && apt-get install -y -qq python3-venv >/dev/null
        python3 -m venv "$MB_VENV"
    fi
    "$MB_VENV/bin/pip" install --quiet --disable-pip-version-check -r "$req"
    echo "$want" > "$stamp"
}

# Points cargo at the venv's libtorch (tch 0.26 needs PyTorch 2.13.0) and at the cached target
# directory, in an untracked .cargo/config.toml, so plain `cargo build` / `cargo test` work too.
mb_setup_cargo() {
    local torch cfg=$MB_ROOT/.cargo/config.toml
    torch=$("$MINDBRIDGE_PYTHON" -c 'import pathlib, torch; print(pathlib.Path(torch.__file__).parent)')
    local want
    want=$(cat <<TOML
# Written by scripts/setup for this machine (not tracked): libtorch from the reference venv.
[build]
target-dir = "$CARGO_TARGET_DIR"

[env]
LIBTORCH = "$torch"
LIBTORCH_CXX11_ABI = "1"
# Tests run in parallel threads; libtorch's intra-op threads on top of them spin against each
# other on a small machine. Binaries set their own thread count (--threads).
OMP_NUM_THREADS = "1"
TOML
)
    if [ "$(cat "$cfg" 2>/dev/null)" != "$want" ]; then
        mkdir -p "$MB_ROOT/.cargo"
        printf '%s\n' "$want" > "$cfg"
        mb_log "wrote $cfg (libtorch: $torch)"
    fi
}

# The real Zenoh router, for the cluster test and broker-config/: zenohd 1.10.2 (the zenoh version the
# workspace links) built once from crates.io into the cache, with its own lock file and target dir.
export MINDBRIDGE_ZENOHD=$MINDBRIDGE_CACHE/zenohd/bin/zenohd
mb_setup_zenohd() {
    if [ -x "$MINDBRIDGE_ZENOHD" ] && "$MINDBRIDGE_ZENOHD" --version 2>/dev/null | grep -q '1\.10\.2'; then
        return 0
    fi
    mb_log "building zenohd 1.10.2 into $MINDBRIDGE_CACHE/zenohd (once; about 15 minutes on 2 cores) ..."
    cargo install zenohd --version 1.10.2 --locked --quiet \
        --root "$MINDBRIDGE_CACHE/zenohd" --target-dir "$MINDBRIDGE_CACHE/zenohd-target"
}

# A real Prometheus for the scrape test (issue 10): Debian's package (prometheus and promtool).
mb_setup_prometheus() {
    command -v prometheus >/dev/null && command -v promtool >/dev/null && return 0
    mb_log "installing Debian's prometheus (the scrape test runs it; about 20 MB) ..."
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq prometheus >/dev/null
}

# The multi-host test (tests/tests/cluster.rs) makes network namespaces: ip and ss (iproute2), and curl to
# scrape metrics inside them; make-test-ca needs openssl.
mb_setup_netns() {
    command -v ip >/dev/null && command -v ss >/dev/null && command -v curl >/dev/null &&
        command -v openssl >/dev/null && return 0
    mb_log "installing iproute2, curl and openssl (the network-namespace and TLS tests use them) ..."
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iproute2 curl openssl >/dev/null
}

# The learner's charts read their font at run time (charts/src/font.rs); without it they have no text.
MB_FONT=/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf
mb_setup_font() {
    [ -f "$MB_FONT" ] && return 0
    mb_log "installing fonts-dejavu-core (the charts' font, $MB_FONT) ..."
    { apt-get update -qq && apt-get install -y -qq fonts-dejavu-core >/dev/null; } ||
        mb_log "could not install fonts-dejavu-core: charts will be drawn without text"
}

# Phase 1 with scripts/experiment --quick's sizes into DIR, once (scripts/chaos and scripts/soak run
# the main job's frozen protocol on it): the release `models` binary in $CARGO_TARGET_DIR/release.
mb_quick_pretrained() {
    local dir=$1 log=$1.log
    [ -f "$dir/report.md" ] && return 0
    mb_log "phase 1 (quick sizes) into $dir, once (about 1.5 minutes) ..."
    mkdir -p "$(dirname "$dir")"
    rm -rf "$dir.partial"
    "$CARGO_TARGET_DIR/release/models" pretrain --device cpu --threads 2 --out "$dir.partial" \
        --tuples 4000 --held-out 600 --wm-steps 1200 --batch 64 --bridge-steps 150 > "$log" 2>&1 ||
        { tail -n 20 "$log" >&2; mb_log "phase 1 failed; see $log"; return 1; }
    mv "$dir.partial" "$dir"
}

# cargo-machete (unused dependencies fail scripts/test), pinned, built once into the cache.
mb_setup_machete() {
    local want=0.9.1 root=$MINDBRIDGE_CACHE/cargo-machete
    export PATH=$root/bin:$PATH
    if [ "$(cargo-machete --version 2>/dev/null)" = "$want" ]; then
        return 0
    fi
    mb_log "building cargo-machete $want into $root (once) ..."
    cargo install --quiet --locked --root "$root" --version "$want" cargo-machete
}

mb_setup() {
    command -v cargo >/dev/null || { mb_log "cargo is missing: install the Rust toolchain (rustup) first"; return 1; }
    mb_setup_python
    mb_setup_cargo
    mb_setup_font
}
