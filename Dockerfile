# roadgrade service image: the API (uvicorn), the Celery worker and beat all run from it.
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# GDAL/GEOS/PROJ come inside the rasterio/shapely/pyproj wheels; libexpat for pyosmium.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libexpat1 curl \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /srv/roadgrade
COPY pyproject.toml README.md alembic.ini ./
COPY app ./app
COPY workers ./workers
COPY migrations ./migrations
RUN pip install '.[service]'

RUN useradd --create-home --uid 10001 roadgrade && mkdir -p /data && chown roadgrade /data
USER roadgrade
ENV ROADGRADE_DATA_DIR=/data
EXPOSE 8000

CMD ["uvicorn", "--factory", "app.api.main:create_app", "--host", "0.0.0.0", "--port", "8000", \
     "--proxy-headers", "--forwarded-allow-ips", "*"]
