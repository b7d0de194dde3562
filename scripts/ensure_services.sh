#!/usr/bin/env bash
# Make sure the servers the test suite talks to are installed, running and usable:
# PostgreSQL with the PostGIS extension, and Redis. Idempotent; run as root on a CI machine.
# Exits non-zero (with a message) when a service cannot be brought up.
set -euo pipefail

PG_HOST=${PG_HOST:-127.0.0.1}
PG_PORT=${PG_PORT:-5432}
PG_USER=${PG_USER:-postgres}
REDIS_HOST=${REDIS_HOST:-127.0.0.1}
REDIS_PORT=${REDIS_PORT:-6379}

log() { printf '[services] %s\n' "$*" >&2; }
die() { log "ERROR: $*"; exit 1; }

wait_for() {  # wait_for DESCRIPTION SECONDS COMMAND...
    local what=$1 secs=$2; shift 2
    for _ in $(seq 1 "$secs"); do
        if "$@" >/dev/null 2>&1; then return 0; fi
        sleep 1
    done
    return 1
}

pg_version() {
    # The installed cluster's major version (e.g. 15); PostGIS must match it.
    ls /etc/postgresql 2>/dev/null | sort -V | tail -n 1
}

ensure_postgres() {
    command -v pg_isready >/dev/null || die "PostgreSQL client tools are not installed"
    if ! pg_isready -h "$PG_HOST" -p "$PG_PORT" -q; then
        local ver; ver=$(pg_version)
        [ -n "$ver" ] || die "no PostgreSQL cluster under /etc/postgresql"
        log "starting PostgreSQL $ver"
        pg_ctlcluster --skip-systemctl-redirect "$ver" main start || true
    fi
    wait_for "PostgreSQL" 60 pg_isready -h "$PG_HOST" -p "$PG_PORT" -q \
        || die "PostgreSQL does not answer on $PG_HOST:$PG_PORT"
    log "PostgreSQL is up on $PG_HOST:$PG_PORT"
}

ensure_postgis() {
    local ver; ver=$(pg_version)
    if [ ! -f "/usr/share/postgresql/$ver/extension/postgis.control" ]; then
        log "installing PostGIS for PostgreSQL $ver"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq
        apt-get install -y -qq "postgresql-$ver-postgis-3" >/dev/null
    fi
    # Prove that the extension can be created (in a throw-away database).
    local db="roadgrade_ci_postgis_check_$$"
    psql -h "$PG_HOST" -p "$PG_PORT" -U "$PG_USER" -d postgres -qtA -v ON_ERROR_STOP=1 \
        -c "CREATE DATABASE $db" >/dev/null
    local version
    if ! version=$(psql -h "$PG_HOST" -p "$PG_PORT" -U "$PG_USER" -d "$db" -qtA \
        -v ON_ERROR_STOP=1 -c "CREATE EXTENSION IF NOT EXISTS postgis" \
        -c "SELECT postgis_lib_version()"); then
        psql -h "$PG_HOST" -p "$PG_PORT" -U "$PG_USER" -d postgres -qc "DROP DATABASE $db" || true
        die "CREATE EXTENSION postgis failed"
    fi
    psql -h "$PG_HOST" -p "$PG_PORT" -U "$PG_USER" -d postgres -qc "DROP DATABASE $db"
    log "PostGIS $version works"
}

ensure_redis() {
    if ! redis-cli -h "$REDIS_HOST" -p "$REDIS_PORT" ping >/dev/null 2>&1; then
        command -v redis-server >/dev/null || die "redis-server is not installed"
        log "starting Redis"
        mkdir -p /var/lib/redis /var/log/redis
        redis-server --daemonize yes --bind 127.0.0.1 -::1 --port "$REDIS_PORT" --save "" \
            --appendonly no --dir /var/lib/redis --logfile /var/log/redis/ci.log
    fi
    wait_for "Redis" 30 redis-cli -h "$REDIS_HOST" -p "$REDIS_PORT" ping \
        || die "Redis does not answer on $REDIS_HOST:$REDIS_PORT"
    log "Redis is up on $REDIS_HOST:$REDIS_PORT"
}

ensure_postgres
ensure_postgis
ensure_redis
