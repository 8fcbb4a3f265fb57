# mindbridge's runtime image: learner, actor and the Zenoh router zenohd 1.10.2 on Debian 12, CPU only.
#
#   deploy/make-image            # what to run: base images, host build, this context, docker build
#
# deploy/make-image stages the build context ($MINDBRIDGE_CACHE/deploy-context) and runs
#   docker build -f deploy/Dockerfile -t mindbridge:local "$MINDBRIDGE_CACHE/deploy-context"
# The context holds:
#   bin/learner, bin/actor   release builds made on the host with the host's rustc 1.95 and Cargo.lock
#                            (no Rust toolchain can be fetched into a container here: DECISIONS 70)
#   bin/zenohd               zenohd 1.10.2, built by scripts/env.sh (mb_setup_zenohd)
#   bin/zenohd-metrics       runs zenohd and counts what it refuses on /metrics (node's binary, release)
#   wheel/                   libtorch from the torch==2.13.0 wheel (tch 0.26 needs exactly it): the wheel's
#                            torch/lib/ and the CUDA runtime libraries that libtorch_cpu.so itself links
#                            (libcudart, libcupti, from the wheel's nvidia-* dependencies), each file's sha256
#                            checked against its wheel's RECORD (wheel/PROVENANCE lists them)
#   broker-config/, entrypoint   the repository's Zenoh configs and deploy/entrypoint
# The base images come from deploy/make-base-image (debootstrap + docker import: no registry is reachable).
# Written for the classic builder of Debian's docker.io 20.10 as well as BuildKit.

ARG BASE=mindbridge-base:bookworm
ARG BUILD_BASE=mindbridge-build:bookworm

# Stage 1, bundle: the binaries with the shared libraries they load, and nothing else of the wheel.
FROM ${BUILD_BASE} AS bundle
ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
COPY wheel/ /wheel/
COPY bin/ /opt/mindbridge/bin/
# models/build.rs links libtorch.so (--no-as-needed), which in this CUDA wheel links libtorch_cuda.so and
# through it ~2 GB of CUDA libraries; nothing the binaries call is defined in libtorch.so itself (the image
# stage below runs both, and Rust binaries bind every symbol at load: -z now), so the CPU image drops that
# dependency. The rpath moves from the host's venv to the image's lib/ beside bin/.
RUN set -eu; cd /opt/mindbridge/bin; \
    patchelf --remove-needed libtorch.so learner actor; \
    patchelf --set-rpath '$ORIGIN/../lib' learner actor; \
    LD_LIBRARY_PATH=/wheel/torch/lib:/wheel/nvidia/cu13/lib ldd learner actor zenohd zenohd-metrics > /tmp/ldd.txt; \
    cat /tmp/ldd.txt; \
    if grep 'not found' /tmp/ldd.txt; then echo 'unresolved libraries (above)' >&2; exit 1; fi; \
    mkdir -p ../lib; \
    awk '$3 ~ "^/wheel/" { print $3 }' /tmp/ldd.txt | sort -u | xargs -r cp -t ../lib; \
    ls -l ../lib

# Stage 2, runtime: Debian minbase, the four binaries, their libraries from the wheel, the charts' font.
FROM ${BASE} AS runtime
ENV PATH=/opt/mindbridge/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    OMP_NUM_THREADS=1
COPY --from=bundle /opt/mindbridge/ /opt/mindbridge/
COPY --from=bundle /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf /usr/share/fonts/truetype/dejavu/
COPY broker-config/ /opt/mindbridge/broker-config/
COPY entrypoint /opt/mindbridge/bin/mb-entrypoint
# The processes run as mindbridge (uid 10001); the entrypoint starts as root only to copy the secrets
# into a private tmpfs. /var/lib/mindbridge holds the learner's run directory (a volume in compose/k8s) and an
# actor's sequence ledger and outbox (actor/, a volume per actor: what it sent unacknowledged survives a restart).
RUN set -eu; \
    useradd --system --uid 10001 --user-group --home-dir /var/lib/mindbridge --shell /usr/sbin/nologin mindbridge; \
    mkdir -p /var/lib/mindbridge/run /var/lib/mindbridge/actor /run/mindbridge; \
    chown mindbridge:mindbridge /var/lib/mindbridge /var/lib/mindbridge/run /var/lib/mindbridge/actor; \
    learner --help >/dev/null; actor --help >/dev/null; zenohd --version; zenohd-metrics --version
WORKDIR /var/lib/mindbridge
EXPOSE 7447 9463 9464 9465
ENTRYPOINT ["/opt/mindbridge/bin/mb-entrypoint"]
CMD ["help"]
