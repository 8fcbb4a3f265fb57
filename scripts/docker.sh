# Sourced after scripts/env.sh by the deploy scripts (deploy/make-image, scripts/test-deploy): a container
# engine, installed and started by the project itself (no engine is preinstalled on a fresh machine; a bare
# `docker` client may be, which is not enough).
#
#   mb_setup_docker   Debian's docker.io (dockerd, overlay2), docker-compose (v1, 1.29) and debootstrap;
#                     starts dockerd in the background when its socket does not answer. Idempotent.
#
# MB_DOCKER is the client the scripts use: Debian's own /usr/bin/docker, the same version as its dockerd,
# rather than whatever `docker` comes first on PATH.

MB_DOCKER=/usr/bin/docker
MB_DOCKERD_LOG=$MINDBRIDGE_CACHE/dockerd.log

mb_docker() { "$MB_DOCKER" "$@"; }

mb_setup_docker() {
    local pkgs=()
    [ -x /usr/sbin/dockerd ] && [ -x "$MB_DOCKER" ] || pkgs+=(docker.io)
    command -v docker-compose >/dev/null || pkgs+=(docker-compose)
    command -v debootstrap >/dev/null || pkgs+=(debootstrap)
    if [ ${#pkgs[@]} -gt 0 ]; then
        mb_log "installing Debian's ${pkgs[*]} (the deploy image and its compose test) ..."
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${pkgs[@]}" >/dev/null
    fi
    "$MB_DOCKER" info >/dev/null 2>&1 && return 0
    mb_log "starting dockerd (log: $MB_DOCKERD_LOG) ..."
    mkdir -p "$MINDBRIDGE_CACHE"
    # Not through systemd: a sandbox or CI machine may have no init system. setsid detaches it from the
    # calling script, so it outlives the script and later calls find it running.
    setsid nohup /usr/sbin/dockerd --storage-driver overlay2 >>"$MB_DOCKERD_LOG" 2>&1 < /dev/null &
    local i
    for i in $(seq 60); do
        "$MB_DOCKER" info >/dev/null 2>&1 && return 0
        sleep 1
    done
    mb_log "dockerd did not answer within 60 s; its log's end:"
    tail -20 "$MB_DOCKERD_LOG" >&2
    return 1
}
