# A Ray node image with rigidflow and rigidflow-ray, for a Ray cluster that processes a
# fleet's logs (docs/many-logs.md): KubeRay's head and worker pods, or `ray up`'s
# docker image. Every node runs `rigidflow` from its PATH.
#
#   docker build -t rigidflow-ray .
#
# The Ray in the image must be the same version as the driver's (python/pyproject.toml
# allows any Ray >= 2.10; this image pins the one the tests use).

# Build: the release binary. Debian's clang is for bindgen (iceoryx2), cmake and g++ for
# the C/C++ parts of some dependencies; .git is in the context so that build.rs records
# the commit in every output's provenance.
FROM rust:1.95-bookworm AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends clang libclang-dev cmake \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin rigidflow \
 && install -m 0755 target/release/rigidflow /usr/local/bin/rigidflow \
 && rigidflow --version

# Runtime: the same Debian release (the binary's glibc), Python with Ray and the
# package. wget is what KubeRay's health probes run.
FROM python:3.11-slim-bookworm
ARG RAY_VERSION=2.61.0
RUN apt-get update \
 && apt-get install -y --no-install-recommends wget ca-certificates \
 && rm -rf /var/lib/apt/lists/*
COPY --from=build /usr/local/bin/rigidflow /usr/local/bin/rigidflow
COPY python /opt/rigidflow-ray
RUN pip install --no-cache-dir "ray[default]==${RAY_VERSION}" "/opt/rigidflow-ray[s3]" \
 && rigidflow --version && rigidflow-ray --version
# KubeRay's pods run as uid 1000 by convention; scratch space goes to /tmp (an emptyDir
# or a local disk mounted there is what a node's downloads and outputs in progress use).
RUN useradd --create-home --uid 1000 ray
USER ray
WORKDIR /home/ray
ENV RIGIDFLOW_RAY_SCRATCH=/tmp
