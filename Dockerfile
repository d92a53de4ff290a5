# One image for every railvbi service role: router, interface, bridge, vehicle.
#
#   docker build -t railvbi .
#   docker run --rm railvbi service --help
#
# docker-compose.yml runs a whole distributed run from this image.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore \
    MPLCONFIGDIR=/tmp/matplotlib

WORKDIR /app

# Layer 1: the dependencies listed in pyproject.toml. This layer is built again only when
# pyproject.toml changes, not on every source edit.
COPY pyproject.toml /tmp/build/
RUN python -c "import subprocess, sys, tomllib; \
deps = tomllib.load(open('/tmp/build/pyproject.toml', 'rb'))['project']['dependencies']; \
subprocess.check_call([sys.executable, '-m', 'pip', 'install', '--no-cache-dir', *deps])"

# Layer 2: the project itself. Its dependencies are already satisfied by layer 1.
COPY README.md /tmp/build/
COPY src/ /tmp/build/src/
COPY services/ /tmp/build/services/
RUN pip install --no-cache-dir /tmp/build && rm -rf /tmp/build

# Run data. docker-compose.yml also mounts ./scenarios over /app/scenarios, so edited or new
# scenarios need no rebuild there.
COPY scenarios/ /app/scenarios/
COPY deploy/zenoh-client.json5 /app/deploy/

# Non-root. The interface writes to /out, which is a bind mount of ./out in compose.
RUN useradd --create-home --uid 1000 --user-group railvbi \
    && mkdir -p /out \
    && chown railvbi:railvbi /out
USER 1000:1000

# The Zenoh router listens here (railvbi service router --listen tcp/0.0.0.0:7447).
EXPOSE 7447
ENTRYPOINT ["railvbi"]
CMD ["--help"]
