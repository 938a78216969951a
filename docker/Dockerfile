# One image for every obik service (sim, tracker, structure, api) and the Python Zenoh router used where the
# eclipse/zenoh image cannot be pulled. The command picks the service.
#
# BASE_IMAGE: python:3.11-slim-bookworm (the default, for machines with a registry), or a local base made by
# docker/make-base-image (Debian bookworm with Python 3.11 and EGL) where no registry is reachable. When
# docker/wheelhouse holds wheels (docker/download-wheels) pip installs from them offline, else from the index.
# TRACKER_BACKEND: klt (the default: no torch in the image) or cotracker3, which adds the cotracker extra (torch)
# for a tracker image of its own (compose.cotracker.yaml).
ARG BASE_IMAGE=python:3.11-slim-bookworm

FROM ${BASE_IMAGE} AS base
ENV MUJOCO_GL=egl PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1 PATH=/opt/obik/bin:$PATH
# EGL/GL for MuJoCo's offscreen rendering: already in the local base, installed from Debian on the python image
COPY scripts/system-deps /tmp/system-deps
RUN /tmp/system-deps && rm -rf /tmp/system-deps /var/lib/apt/lists/*

FROM base AS build
ARG TRACKER_BACKEND=klt
RUN python3 -m venv /opt/obik
COPY docker/wheelhouse/ /wheels/
COPY pyproject.toml docker/requirements.py /tmp/obik/
# the dependencies first: this layer is rebuilt only when pyproject.toml or the wheels change
RUN set -eu; offline=""; if ls /wheels/*.whl >/dev/null 2>&1; then offline="--no-index --find-links /wheels"; fi; \
    extras="sim api"; if [ "$TRACKER_BACKEND" = cotracker3 ]; then extras="$extras cotracker"; fi; \
    python3 /tmp/obik/requirements.py /tmp/obik/pyproject.toml $extras > /tmp/obik/requirements.txt; \
    pip install --no-cache-dir --disable-pip-version-check $offline -r /tmp/obik/requirements.txt
COPY pyproject.toml README.md /src/
COPY shared /src/shared
COPY services /src/services
RUN pip install --no-cache-dir --disable-pip-version-check --no-deps --no-build-isolation /src

FROM base AS runtime
RUN useradd --create-home --uid 1000 obik && mkdir -p /data/models /data/datasets /data/bus && chown -R obik:obik /data
COPY --from=build /opt/obik /opt/obik
USER obik
WORKDIR /data
CMD ["obik", "--help"]
