# One image for every railvbi service role: router, interface, bridge, vehicle.
#
# With a registry (the base image is pulled, the dependencies come from PyPI):
#
#   docker build -t railvbi:latest .
#
# Without one (a base image made locally from Debian packages, the dependencies from a wheelhouse
# built on the host, and a build with no network at all):
#
#   python3 deploy/build_image.py          # as root (debootstrap); see its --help
#
# Both paths build this file; build_image.py passes BASE and RAILVBI_PIP_OPTS and runs
# `docker build --network none`. Any base with python3 (>= 3.11) and the venv module works.
#
#   docker run --rm railvbi:latest service --help
#
# docker-compose.yml runs a whole distributed run from this image.
ARG BASE=python:3.11-slim

# ---------------------------------------------------------------------------------------------
# Stage 1: the dependencies listed in pyproject.toml, in a virtual environment. This stage is
# built again only when pyproject.toml or the wheelhouse changes, not on source edits, and the
# wheels never reach the final image (only the installed environment is copied). The test suites
# that numpy and scipy ship (56 MB) are removed.
FROM ${BASE} AS deps
# "" : from the package index; "--no-index --find-links /tmp/wheels" : only from the wheelhouse
ARG RAILVBI_PIP_OPTS=""
# the time of every .pyc's source check: pip compiles hash-based .pyc files (no build time in them)
ARG SOURCE_DATE_EPOCH=1704067200
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_ROOT_USER_ACTION=ignore PYTHONDONTWRITEBYTECODE=1 \
    SOURCE_DATE_EPOCH=${SOURCE_DATE_EPOCH}
COPY wheelhouse/ /tmp/wheels/
# exactly the pinned wheels, each checked against its hash (deploy/build_image.py --update-lock)
COPY deploy/requirements.lock /tmp/build/
RUN python3 -m venv /opt/railvbi \
    && /opt/railvbi/bin/python -m pip install --no-cache-dir $RAILVBI_PIP_OPTS --no-deps \
       --require-hashes -r /tmp/build/requirements.lock \
    && find /opt/railvbi/lib -depth -type d -name tests -path '*/site-packages/*' -exec rm -rf {} +

# ---------------------------------------------------------------------------------------------
# Stage 2: the image: the environment of stage 1, then the project itself (no dependencies to
# fetch: they are all installed already, and the build backend too).
FROM ${BASE}
ARG SOURCE_DATE_EPOCH=1704067200
ENV PATH=/opt/railvbi/bin:$PATH \
    LANG=C.UTF-8 \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore \
    MPLCONFIGDIR=/tmp/matplotlib
WORKDIR /app
COPY --from=deps /opt/railvbi /opt/railvbi

COPY README.md pyproject.toml /tmp/build/
COPY src/ /tmp/build/src/
RUN pip install --no-cache-dir --no-index --no-deps --no-build-isolation /tmp/build \
    && rm -rf /tmp/build \
    && railvbi --version

# Run data. docker-compose.yml mounts a scenarios folder over /app/scenarios, so edited or new
# scenarios need no rebuild there.
COPY scenarios/ /app/scenarios/
COPY deploy/zenoh-client.json5 deploy/zenoh-router.json5 /app/deploy/
COPY deploy/entrypoint.sh /usr/local/bin/railvbi-entrypoint

# The image runs as the unprivileged user railvbi (uid 1000, USER below). Started as root
# anyway (`docker run --user 0`), the entrypoint still switches to that user, or, when
# RAILVBI_RUN_AS_OWNER_OF names a folder, to that folder's owner.
RUN useradd --no-log-init --create-home --uid 1000 --user-group railvbi \
    && mkdir -p /out \
    && chown railvbi:railvbi /out \
    && chmod 0755 /usr/local/bin/railvbi-entrypoint

# Not root: the unprivileged user railvbi (uid 1000). docker-compose.yml runs every container
# as the owner of ./out instead (user: RUN_UID:RUN_GID), with no capabilities and a read-only
# root file system; `docker run --user UID:GID` does the same by hand.
USER 1000:1000

# The Zenoh router listens here (railvbi service router --listen tcp/0.0.0.0:7447).
EXPOSE 7447
ENTRYPOINT ["/usr/local/bin/railvbi-entrypoint"]
CMD ["--help"]
