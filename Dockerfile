# syntax=docker/dockerfile:1
# graspdb service image: `docker build -t graspdb . && docker run -p 8000:8000 -v graspdb-data:/data graspdb`
# The container runs the README's server command, `graspdb serve`, with its SQLite database in the
# /data volume; it migrates and seeds itself on first start.

# ---- build: dependencies first (cached while only the code changes), then the project ----------
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /app
# Only the metadata: install every dependency of the project (and the postgres and workers extras) against
# empty placeholder packages, then remove the placeholder itself.
COPY pyproject.toml README.md ./
RUN mkdir graspcore service \
 && touch graspcore/__init__.py service/__init__.py \
 && pip install ".[postgres,workers]" \
 && pip uninstall -y graspdb \
 && rm -rf graspcore service build ./*.egg-info
# The code, installed without touching the dependencies.
COPY graspcore/ graspcore/
COPY service/ service/
COPY migrations/ migrations/
COPY seed_data/ seed_data/
COPY alembic.ini ./
RUN pip install --no-deps -e . && python -m compileall -q graspcore service migrations

# ---- runtime: the virtualenv and the code, run as a non-root user --------------------------------
FROM python:3.11-slim AS runtime
RUN groupadd --system --gid 10001 graspdb \
 && useradd --system --uid 10001 --gid graspdb --create-home --home-dir /home/graspdb graspdb \
 && mkdir /data && chown graspdb:graspdb /data
COPY --from=build /opt/venv /opt/venv
COPY --from=build /app /app
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    MPLCONFIGDIR=/tmp/matplotlib \
    GRASPDB_DATA_DIR=/data \
    GRASPDB_HOST=0.0.0.0 \
    GRASPDB_PORT=8000
WORKDIR /app
USER graspdb
VOLUME ["/data"]
EXPOSE 8000
# First start seeds the demo library (a few minutes on a small machine): hence the start period.
HEALTHCHECK --interval=30s --timeout=5s --start-period=600s --retries=3 \
  CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ.get('GRASPDB_PORT', '8000') + '/livez', timeout=4)"]
CMD ["graspdb", "serve"]
