# The project image: `mdssb serve`, `mdssb worker` and `mdssb migrate` all run from it
# (docker-compose.yml). EXTRAS=service,postgres,dask gives the image of the Dask profile.
FROM python:3.11-slim

ARG EXTRAS=service,postgres

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MDSSB_DATA_DIR=/data \
    MPLCONFIGDIR=/tmp/matplotlib

WORKDIR /app

# The dependencies first, in a layer of their own, so that a change to the code does
# not reinstall numpy, scipy and matplotlib.
COPY pyproject.toml README.md ./
RUN mkdir mdssb service \
 && touch mdssb/__init__.py service/__init__.py \
 && pip install ".[${EXTRAS}]" \
 && pip uninstall -y mdssb \
 && rm -rf mdssb service build *.egg-info

COPY migrations ./migrations
COPY mdssb ./mdssb
COPY service ./service
# The wheel carries the Alembic scripts (migrations/) beside `service`, so a plain
# install can migrate (tests/test_packaging.py).
RUN pip install --no-deps . \
 && rm -rf build *.egg-info \
 && useradd --system --uid 10001 --home-dir /app --no-create-home mdssb \
 && mkdir -p /data && chown mdssb /data

USER mdssb
VOLUME ["/data"]
EXPOSE 8000 7447

# Inside a container the service has to listen beyond loopback, which it only does
# with MDSSB_TOKENS set (service/settings.py refuses otherwise).
ENV MDSSB_HOST=0.0.0.0 \
    MDSSB_ZENOH_LISTEN=tcp/0.0.0.0:7447

CMD ["mdssb", "serve"]
