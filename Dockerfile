# Reproducible image: a Debian base, set up through the same script as `make test`/`make demo`.
FROM debian:bookworm
RUN apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends make ca-certificates \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/multiscale
COPY . .
RUN bash tools/setup.sh && rm -rf /var/lib/apt/lists/*
ENV PATH=/opt/multiscale/.venv/bin:$PATH \
    OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
CMD ["make", "demo"]
