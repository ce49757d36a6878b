# One image for every wavehil role: the command picks it.
#   docker run --rm --network host wavehil router --listen tcp/127.0.0.1:7447
#   docker run --rm --network host -e WAVEHIL_ROUTER=tcp/127.0.0.1:7447 wavehil vehicle
# See docs/containers.md.  The base is made locally (no registry pulls):
#   docker/build-base-image.sh            -> wavehil-base:bookworm (debootstrap + docker import)
#   docker/build-wheelhouse.sh            -> docker/wheels/ (optional: offline pip install)
#   DOCKER_BUILDKIT=0 docker build --build-arg BASE_IMAGE=wavehil-base:bookworm -t wavehil .
ARG BASE_IMAGE=wavehil-base:bookworm
FROM ${BASE_IMAGE}

ENV VIRTUAL_ENV=/opt/wavehil \
    PATH=/opt/wavehil/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    LANG=C.UTF-8

RUN python3 -m venv /opt/wavehil

# 1. dependencies (their own layer: a change to the sources does not reinstall numpy & co.).
#    With a wheelhouse in docker/wheels/ (docker/build-wheelhouse.sh) nothing is downloaded;
#    without one pip asks the package index.
COPY docker/wheels/ /tmp/wheels/
RUN set -e; \
    if ls /tmp/wheels/*.whl >/dev/null 2>&1; then \
        echo "installing dependencies from the wheelhouse ($(ls /tmp/wheels/*.whl | wc -l) wheels)"; \
        pip install --no-index /tmp/wheels/*.whl; \
    else \
        echo "no wheelhouse: dependencies come from the package index"; \
    fi

# 2. the project, from the build context
COPY pyproject.toml README.md /src/
COPY wavehil/ /src/wavehil/
COPY shared/ /src/shared/
COPY vehicle/ /src/vehicle/
COPY groundstation/ /src/groundstation/
COPY netem/ /src/netem/
RUN set -e; \
    if ls /tmp/wheels/*.whl >/dev/null 2>&1; then \
        pip install --no-index --find-links /tmp/wheels /src; \
    else \
        pip install /src; \
    fi; \
    rm -rf /tmp/wheels /src; \
    wavehil --help >/dev/null; \
    wavehil compile --optional

# 2b. `wavehil compile` above: the flight kernels ahead of time, next to the installed sources (gcc and
#     python3-dev come with the base image, docker/build-base-image.sh); a host whose CPU differs from
#     the build machine's ignores them and runs the JIT, whose cache the next step warms.
# 3. container glue, scenarios, and a warm numba cache (else every vehicle start compiles ~10 s)
COPY docker/entrypoint.py docker/healthcheck.py docker/verdict.py /usr/local/lib/wavehil-docker/
COPY scenarios/ /opt/wavehil-scenarios/
RUN set -e; \
    chmod 755 /usr/local/lib/wavehil-docker/*.py; \
    ln -s /usr/local/lib/wavehil-docker/entrypoint.py /usr/local/bin/wavehil-entrypoint; \
    ln -s /usr/local/lib/wavehil-docker/healthcheck.py /usr/local/bin/wavehil-healthcheck; \
    ln -s /usr/local/lib/wavehil-docker/verdict.py /usr/local/bin/wavehil-verdict; \
    WAVEHIL_AOT=0 wavehil sim --duration 2 --quiet; \
    mkdir -p /run/wavehil /config

WORKDIR /work
STOPSIGNAL SIGINT
ENTRYPOINT ["wavehil-entrypoint"]
CMD ["--help"]
